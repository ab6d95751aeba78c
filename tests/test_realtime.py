"""Real-time isolation (`cafe/service/realtime.py`): each measure takes effect or says why
not, never raises. Everything that changes the scheduler, the memory lock or the affinity
runs in a child process, so the test process never runs at real-time priority."""

from __future__ import annotations

import ctypes
import json
import os
import resource
import subprocess
import sys

import pytest
import yaml

from cafe.config import DEFAULT_CONFIG
from cafe.errors import ConfigError
from cafe.robot import native_physics
from cafe.service.kernel_work import conntrack_buckets, kernel_work_line
from cafe.service.realtime import (
    CAP_IPC_LOCK,
    CAP_SYS_NICE,
    RtStatus,
    apply_realtime,
    pin_cpu,
    validate_cpu,
)

PR_CAPBSET_DROP = 24

# The child applies the measures, then reports what the kernel says about itself and about
# a thread it starts afterwards (SCHED_RESET_ON_FORK: that thread must be normal).
CHILD = r"""
import json, os, sys, threading
from cafe.service.realtime import apply_realtime

def status(key):
    for line in open("/proc/self/status"):
        if line.startswith(key + ":"):
            return line.split()[1]

cpu = json.loads(sys.argv[1])
report = apply_realtime(True, 40, cpu)
later = {}
t = threading.Thread(target=lambda: later.update(policy=os.sched_getscheduler(0)))
t.start(); t.join()
print(json.dumps({
    "report": report.as_dict(),
    "line": report.line(),
    "policy": os.sched_getscheduler(0) & ~getattr(os, "SCHED_RESET_ON_FORK", 0),
    "priority": os.sched_getparam(0).sched_priority,
    "affinity": sorted(os.sched_getaffinity(0)),
    "locked_kib": int(status("VmLck")),
    "cap_eff": int(status("CapEff"), 16),
    "later_thread_policy": later["policy"],
}))
"""


def _run_child(code: str, *args: str, preexec=None) -> dict:
    """Run `code` in a fresh interpreter (`preexec` before its exec); its JSON answer."""
    res = subprocess.run(
        [sys.executable, "-c", code, *args],
        capture_output=True,
        text=True,
        timeout=120,
        preexec_fn=preexec,
    )
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


def _child(cpu, preexec=None) -> dict:
    return _run_child(CHILD, json.dumps(cpu), preexec=preexec)


def _check_consistent(out: dict, cpu: int) -> None:
    """Whatever was reported applied is in effect; whatever was not, is not."""
    rep = out["report"]
    for key in ("scheduler", "memory_lock", "cpu_pin"):
        assert rep[key]["status"] in ("APPLIED", "NOT_PERMITTED", "UNSUPPORTED"), rep
        if rep[key]["status"] != "APPLIED":
            assert rep[key]["detail"], rep  # says why
    if rep["scheduler"]["status"] == "APPLIED":
        assert (out["policy"], out["priority"]) == (os.SCHED_FIFO, 40)
        assert out["later_thread_policy"] == os.SCHED_OTHER  # reset on fork/clone
    else:
        assert out["policy"] == os.SCHED_OTHER
    if rep["memory_lock"]["status"] == "APPLIED":
        assert out["locked_kib"] > 0
    else:
        assert out["locked_kib"] == 0
    if rep["cpu_pin"]["status"] == "APPLIED":
        assert out["affinity"] == [cpu]


def test_applies_or_reports_why_not():
    cpu = min(os.sched_getaffinity(0))
    out = _child(cpu)
    _check_consistent(out, cpu)
    # Pinning to an allowed CPU is always permitted.
    assert out["report"]["cpu_pin"]["status"] == "APPLIED"
    assert "SCHED_FIFO" in out["line"] and "\n" not in out["line"]


def _unprivileged() -> None:
    """In the child before exec: no rtprio, 64 KiB lock limit, and (as root) no
    CAP_SYS_NICE / CAP_IPC_LOCK after the exec."""
    resource.setrlimit(resource.RLIMIT_RTPRIO, (0, 0))
    resource.setrlimit(resource.RLIMIT_MEMLOCK, (65536, 65536))
    if os.geteuid() == 0:
        libc = ctypes.CDLL(None, use_errno=True)
        for cap in (CAP_SYS_NICE, CAP_IPC_LOCK):
            libc.prctl(PR_CAPBSET_DROP, cap, 0, 0, 0)


def test_not_permitted_says_so_and_runs_normally():
    cpu = min(os.sched_getaffinity(0))
    out = _child(cpu, preexec=_unprivileged)
    if out["cap_eff"] >> CAP_SYS_NICE & 1 or out["cap_eff"] >> CAP_IPC_LOCK & 1:
        pytest.skip("cannot drop CAP_SYS_NICE / CAP_IPC_LOCK here")
    _check_consistent(out, cpu)
    rep = out["report"]
    assert rep["scheduler"]["status"] == "NOT_PERMITTED"
    assert "rtprio" in rep["scheduler"]["detail"]
    assert rep["memory_lock"]["status"] == "NOT_PERMITTED"
    assert "memlock" in rep["memory_lock"]["detail"]
    assert "running normally" in out["line"]


def test_off_changes_nothing():
    before = (os.sched_getscheduler(0), os.sched_getaffinity(0))
    report = apply_realtime(False, 40, None)
    assert (os.sched_getscheduler(0), os.sched_getaffinity(0)) == before
    assert report.applied == []
    assert report.line().startswith("off")


# The child asks `fifo_permitted` first (without trying), then the off-line, then tries.
ASK_THEN_TRY = r"""
import json
from cafe.service.realtime import apply_realtime, fifo_permitted, set_fifo
asked = fifo_permitted(40)
line = apply_realtime(False, 40, None).line()
print(json.dumps({"asked": asked, "line": line, "tried": set_fifo(40).status.name}))
"""


@pytest.mark.parametrize(
    "preexec", [pytest.param(None, id="as-started"), pytest.param(_unprivileged, id="unprivileged")]
)
def test_off_line_says_whether_sched_fifo_would_be_granted(preexec):
    out = _run_child(ASK_THEN_TRY, preexec=preexec)
    assert out["asked"] == (out["tried"] == "APPLIED"), out  # the answer matches the kernel's
    assert out["line"].startswith("off (service.realtime: false") and "\n" not in out["line"]
    assert ("service.realtime: true keeps" in out["line"]) == out["asked"], out


def test_cpu_outside_affinity():
    bad = max(os.sched_getaffinity(0)) + 1000
    with pytest.raises(ConfigError, match=rf"service.cpu: .* got {bad}"):
        validate_cpu(bad)
    assert pin_cpu(bad).status is RtStatus.FAILED  # reported, not raised
    validate_cpu(None)
    validate_cpu(min(os.sched_getaffinity(0)))


def test_cafe_serve_prints_what_took_effect(tmp_path):
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data["network"].update(pose_port=0, controller_port=0, zmq_pub="tcp://127.0.0.1:*")
    data["service"].update(realtime=True, cpu=min(os.sched_getaffinity(0)))
    path = tmp_path / "rt.yaml"
    path.write_text(yaml.safe_dump(data))
    res = subprocess.run(
        [sys.executable, "-m", "cafe", "serve", "--config", str(path), "--demo", "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stderr
    lines = [ln for ln in res.stdout.splitlines() if ln.strip().startswith("realtime")]
    assert len(lines) == 1, res.stdout
    assert "SCHED_FIFO" in lines[0] and "memory lock" in lines[0] and "CPU pin on" in lines[0]
    # Under SCHED_FIFO the conntrack collector cannot delay the loop, so it is not named;
    # where SCHED_FIFO was refused it is, if this machine's table is larger than advised.
    kernel = [ln.strip() for ln in res.stdout.splitlines() if ln.strip().startswith("kernel work")]
    named = kernel_work_line(
        conntrack_buckets(), "SCHED_FIFO on" in lines[0], data["control"]["rate_hz"]
    )
    assert kernel == ([] if named is None else [f"kernel work     {named}"]), res.stdout
    physics = [ln for ln in res.stdout.splitlines() if ln.strip().startswith("physics")]
    worker = (
        "native worker thread (no GIL)"
        if native_physics.unavailable() is None
        else f"Python worker thread (native: {native_physics.unavailable()})"
    )
    where = f"on a {worker} or inside the tick, whichever costs the loop less"
    assert physics == [
        f"  physics         MuJoCo steps {where} (both measured every 10 s)  [robot.sim]"
    ], res.stdout
    summary = [ln for ln in res.stdout.splitlines() if ln.startswith("cafe: physics: ")]
    assert len(summary) == 1 and "inside the tick" in summary[0], res.stdout
