"""bench/_host.py: the steal time the benchmarks print beside every number (named cases)."""

import pytest

from tests.bench_helpers import load_bench

host = load_bench("_host", "bench_host")

# user nice system idle iowait irq softirq steal guest guest_nice
BEFORE = """cpu  1000 10 200 5000 50 0 40 100 0 0
cpu0 500 5 100 2500 25 0 20 50 0 0
cpu1 500 5 100 2500 25 0 20 50 0 0
intr 18078232 0 0
ctxt 26161762
"""
# 1 s on two vCPUs: cpu0 gave 40 of its 100 jiffies to another guest, cpu1 none.
AFTER = """cpu  1055 10 220 5080 50 0 45 140 0 0
cpu0 530 5 110 2515 25 0 25 90 0 0
cpu1 525 5 110 2565 25 0 20 50 0 0
intr 18078999 0 0
"""


def test_steal_busy_and_idle_per_vcpu():
    share = host.host_share(host.cpu_times(BEFORE), host.cpu_times(AFTER))
    assert share["cpu0"] == pytest.approx({"steal": 40.0, "busy": 45.0, "idle": 15.0})
    assert share["cpu1"] == pytest.approx({"steal": 0.0, "busy": 35.0, "idle": 65.0})
    assert share["all"] == pytest.approx({"steal": 20.0, "busy": 40.0, "idle": 40.0})
    line = host.describe(share)
    assert "host steal 20.0 %" in line and "cpu0 40.0 %" in line and "cpu1 0.0 %" in line


@pytest.mark.parametrize(
    "before, after",
    [
        pytest.param(None, BEFORE, id="no-proc-stat-before"),
        pytest.param(BEFORE, None, id="no-proc-stat-after"),
        pytest.param(BEFORE, BEFORE, id="no-time-passed"),
        pytest.param(BEFORE, BEFORE.replace("cpu1 ", "cpu7 "), id="other-vcpus"),
        pytest.param(BEFORE, AFTER.replace("25 0 25 90", "25 0 15 100"), id="counter-went-back"),
    ],
)
def test_snapshots_that_do_not_make_a_window(before, after):
    b = None if before is None else host.cpu_times(before)
    a = None if after is None else host.cpu_times(after)
    assert host.host_share(b, a) is None
    assert host.describe(None) == "host steal: unknown (no /proc/stat)"


@pytest.mark.parametrize(
    "text",
    [
        pytest.param("", id="empty"),
        pytest.param("cpu  1 2 3\n", id="short-line"),
        pytest.param("cpu  1 2 3 x 5 6 7 8\n", id="not-a-number"),
    ],
)
def test_unreadable_stat_is_none(text):
    assert host.cpu_times(text) is None


def test_this_machine_reads():
    """Where /proc/stat exists (Linux CI), a real snapshot has the total and every vCPU."""
    snap = host.cpu_times()
    if snap is None:
        pytest.skip("no /proc/stat here")
    assert "cpu" in snap and "cpu0" in snap
    assert all(len(v) == 8 for v in snap.values())


def _cpuinfo(vendor: str, family: int, model: int, name: str, flags: str = "fpu sse2") -> str:
    block = (
        f"processor\t: 0\nvendor_id\t: {vendor}\ncpu family\t: {family}\nmodel\t\t: {model}\n"
        f"model name\t: {name}\nstepping\t: 1\nflags\t\t: {flags}\n"
    )
    # A second processor that disagrees: only the first block is read.
    return block + "\n" + block.replace(f"model name\t: {name}", "model name\t: other")


@pytest.mark.parametrize(
    "text, expected",
    [
        pytest.param(
            _cpuinfo("AuthenticAMD", 26, 2, "AMD EPYC", "fpu avx512f hypervisor"),
            "AMD EPYC (family 26 model 2 stepping 1, Zen 5; VM)",
            id="zen5-vm",
        ),
        pytest.param(
            _cpuinfo("AuthenticAMD", 25, 1, "AMD EPYC 7B13", "fpu hypervisor"),
            "AMD EPYC 7B13 (family 25 model 1 stepping 1, Zen 3; VM)",
            id="zen3-vm",
        ),
        pytest.param(
            _cpuinfo("AuthenticAMD", 25, 17, "AMD EPYC 9R14"),
            "AMD EPYC 9R14 (family 25 model 17 stepping 1, Zen 4)",
            id="zen4-bare-metal",
        ),
        pytest.param(
            _cpuinfo("AuthenticAMD", 23, 49, "AMD EPYC 7R32", "hypervisor"),
            "AMD EPYC 7R32 (family 23 model 49 stepping 1, Zen 2; VM)",
            id="zen2-vm",
        ),
        pytest.param(
            _cpuinfo("GenuineIntel", 6, 143, "Intel(R) Xeon(R) Platinum 8488C", "hypervisor"),
            "Intel(R) Xeon(R) Platinum 8488C (family 6 model 143 stepping 1, VM)",
            id="intel-vm",
        ),
        pytest.param("processor\t: 0\nmodel name\t: Some CPU\n", "Some CPU", id="no-family-fields"),
    ],
)
def test_cpu_name_says_family_generation_and_vm(text, expected):
    assert host.cpu_name(text) == expected


@pytest.mark.parametrize(
    "processor, machine, expected",
    [
        pytest.param("x86_64", "x86_64", "x86_64", id="processor"),
        pytest.param("", "aarch64", "aarch64", id="machine"),
        pytest.param("", "", "unknown", id="nothing"),
    ],
)
def test_cpu_name_without_cpuinfo_falls_back_to_platform(monkeypatch, processor, machine, expected):
    monkeypatch.setattr(host.platform, "processor", lambda: processor)
    monkeypatch.setattr(host.platform, "machine", lambda: machine)
    assert host.cpu_name("") == expected
