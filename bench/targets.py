"""Issue 12's targets in one command: the issue's runs one after another, each judged.

    python bench/targets.py                                   # ~17 min on the 2-core VM
    python bench/targets.py --json bench/results/targets.json
    python bench/targets.py --runs loop,khz                   # some of the runs
    python bench/targets.py --duration 20 --demo-duration 60  # shorter: a smoke run only
    python bench/targets.py --probe-ticks 0                   # without the speed probes
    python bench/targets.py --runs demo,demo_rt               # the demo without and with SCHED_FIFO

The runs (each in its own process, in this order; nothing else should run meanwhile):

    loop     bench/loop.py --duration 60                   compute both arms p99 ≤ 400 µs,
                                                           whole tick p99 ≤ 600 µs,
                                                           lateness p99 ≤ 50 µs,
                                                           pose → command p99 ≤ 2.5 ms
    demo     cafe serve --demo --duration 600              0 missed ticks
    load_rt  bench/loop.py --duration 60 --load 1 --realtime   missed ≤ 0.1 %
    load     bench/loop.py --duration 60 --load 1          reported (realtime off)
    khz      bench/loop.py --duration 60 --rate-hz 1000    missed ≤ 0.1 %, lateness p99 ≤ 50 µs

and, only when asked for (`--runs`, 10 more minutes; not one of the issue's targets):

    demo_rt  cafe serve --demo --duration 600 with the     reported
             shipped config's service.realtime: true

One row per target: the measured value, the limit, met or NOT met, and the host's steal
over that run (`bench/_host.py`: on a VM, the share of the run's time the hypervisor gave
to another guest; compare runs only at similar steal; for the loop runs that of
`bench/loop.py`'s measured window, for the demo that of the whole process). The targets
are the issue's; they are judged here, in a benchmark, never in a test. Shorter runs than
the issue's are labelled as such in the table: they are no verdict.

Steal does not tell the whole state of a VM's host: the 2-core Zen 5 VM ran the same code
2.5× slower for a quarter of an hour at 0.0 % steal (docs/benchmarks.md, "twelfth pass").
So before the first run, between runs and after the last, a speed probe runs the
controllers alone (`bench/solver.py --ticks 1000 --no-gil`, ~5 s: both arms' compute
p50 [µs], lock-step, no loop, no sockets); each row carries the probes on either side of
its run (`probe` column: before→after), and a run whose two probes differ by more than
`PROBE_CHANGE`× is named under the table: the host changed speed during it, and its
verdict says as much about the host as about the code. Compare verdicts across sessions
at similar probes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import asdict, dataclass
from pathlib import Path

import _host  # bench/ is the script's folder
import yaml
from _serve_harness import machine, parse_serve, write_report

ROOT = Path(__file__).resolve().parents[1]

LOOP_S = 60.0
"""The issue's measured time for every `bench/loop.py` run [s]."""
DEMO_S = 600.0
"""The issue's `cafe serve --demo` run [s]."""

RUNS = ("loop", "demo", "load_rt", "load", "khz")
"""The issue's runs: the default `--runs`."""
EXTRA_RUNS = ("demo_rt",)
"""Runs made only when `--runs` names them."""

PROBE_TICKS = 1000
"""Measured ticks of each speed probe (`bench/solver.py --ticks`)."""
PROBE_CHANGE = 1.5
"""A run whose probes before and after differ by more than this factor is named."""


@dataclass
class Row:
    """One target of one run."""

    run: str
    target: str
    measured: float | None
    """In `unit`; None where the run did not report it."""
    limit: float | None
    """None: reported only (no target)."""
    unit: str
    steal: float | None
    """Host steal over the run [% of the vCPU time], None where unknown."""
    full_length: bool
    """The run was as long as the issue's; a shorter one is no verdict."""
    probe_before_us: float | None = None
    """The speed probe right before the run: both arms' compute p50 [µs]; None: none ran."""
    probe_after_us: float | None = None
    """The speed probe right after the run [µs] (the next run's `probe_before_us`)."""

    def probe_text(self) -> str:
        """'131→296' ([µs], before→after); '-' for a probe that did not run."""
        b, a = self.probe_before_us, self.probe_after_us
        return f"{'-' if b is None else f'{b:.0f}'}→{'-' if a is None else f'{a:.0f}'}"

    @property
    def met(self) -> bool | None:
        if self.limit is None or self.measured is None:
            return None
        return self.measured <= self.limit

    def verdict(self) -> str:
        met = self.met
        if met is None:
            return "reported" if self.limit is None else "no value"
        word = "met" if met else "NOT met"
        return word if self.full_length else f"({word}: short run)"


def loop_args(name: str, duration: float) -> list[str]:
    """`bench/loop.py` arguments of a loop run."""
    extra = {
        "loop": [],
        "load_rt": ["--load", "1", "--realtime"],
        "load": ["--load", "1"],
        "khz": ["--rate-hz", "1000"],
    }[name]
    return ["--duration", f"{duration:g}", *extra]


def _p99(result: dict, key: str, scale: float = 1.0) -> float | None:
    block = result.get(key) or {}
    value = block.get("p99")
    return None if value is None else float(value) * scale


def judge_loop(name: str, result: dict, full_length: bool) -> list[Row]:
    """The issue's targets for one `bench/loop.py --json` result."""
    steal = ((result.get("host") or {}).get("all") or {}).get("steal")
    missed = result.get("missed_fraction")
    missed_pct = None if missed is None else 100.0 * float(missed)

    def row(target, measured, limit, unit):
        return Row(name, target, measured, limit, unit, steal, full_length)

    if name == "loop":
        return [
            row("control compute, both arms, p99", _p99(result, "compute_both_arms_us"), 400, "us"),
            row("whole tick p99", _p99(result, "tick_us"), 600, "us"),
            row("tick lateness p99", _p99(result, "lateness_us"), 50, "us"),
            row("pose -> command p99", _p99(result, "pose_to_command_us", 1e-3), 2.5, "ms"),
            row("missed ticks", missed_pct, None, "%"),
        ]
    if name == "load_rt":
        return [row("missed ticks, --load 1, realtime", missed_pct, 0.1, "%")]
    if name == "load":
        return [row("missed ticks, --load 1, realtime off", missed_pct, None, "%")]
    if name == "khz":
        return [
            row("missed ticks at 1 kHz", missed_pct, 0.1, "%"),
            row("tick lateness p99 at 1 kHz", _p99(result, "lateness_us"), 50, "us"),
        ]
    raise ValueError(f"not a loop run: {name!r}; expected one of {RUNS}")


def judge_demo(
    result: dict, steal: float | None, full_length: bool, name: str = "demo"
) -> list[Row]:
    """The demo's target (`demo`: 0 missed ticks), or the realtime demo's count (`demo_rt`:
    reported only, the issue sets no target for it)."""
    missed = result.get("missed_ticks")
    measured = None if missed is None else float(missed)
    if name == "demo_rt":
        target, limit = "missed ticks, cafe serve --demo, realtime", None
    else:
        target, limit = "missed ticks, cafe serve --demo", 0
    return [Row(name, target, measured, limit, "ticks", steal, full_length)]


def realtime_config(folder: Path) -> Path:
    """The shipped config with `service.realtime: true`, written into `folder` (the shipped
    file names no relative path, so it loads the same from there)."""
    from cafe.config import DEFAULT_CONFIG

    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    data.setdefault("service", {})["realtime"] = True
    path = folder / "realtime.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _run(cmd: list[str], timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=timeout, check=False
    )


def _run_json(script: list[str], timeout: float) -> dict:
    """Run a bench script (`script`: its path and arguments) with `--json` into a temporary
    file and return that document; RuntimeError (the command, its exit code and the last
    lines it printed) where it failed or wrote none."""
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "result.json"
        cmd = [sys.executable, *script, "--json", str(out)]
        proc = _run(cmd, timeout=timeout)
        if proc.returncode != 0 or not out.is_file():
            tail = (proc.stdout + proc.stderr).strip().splitlines()[-5:]
            raise RuntimeError(f"{' '.join(cmd[1:])} failed (rc {proc.returncode}): {tail}")
        return json.loads(out.read_text())


def run_loop(name: str, duration: float) -> dict:
    # bench/loop.py reports its own steal
    return _run_json(["bench/loop.py", *loop_args(name, duration)], timeout=duration + 240)


def run_demo(duration: float, realtime: bool = False) -> tuple[dict, float | None]:
    cmd = [sys.executable, "-m", "cafe", "serve", "--demo", "--duration", f"{duration:g}"]
    with tempfile.TemporaryDirectory() as tmp:
        if realtime:
            cmd += ["--config", str(realtime_config(Path(tmp)))]
        before = _host.cpu_times()
        proc = _run(cmd, timeout=duration + 240)
        share = _host.host_share(before, _host.cpu_times())
    result = parse_serve(proc.stdout)
    result["returncode"] = proc.returncode
    steal = None if share is None else share["all"]["steal"]
    return result, steal


def probe_result(doc: dict) -> dict:
    """What a speed probe's `bench/solver.py --json` document says of the host: both arms'
    compute p50 (wall clock and thread CPU time) [µs] and the steal over it [%]."""
    both = doc.get("both_arms") or {}
    steal = ((doc.get("host") or {}).get("all") or {}).get("steal")
    return {
        "both_arms_p50_us": (both.get("compute_us") or {}).get("p50"),
        "both_arms_cpu_p50_us": (both.get("compute_cpu_us") or {}).get("p50"),
        "steal": steal,
    }


def run_probe(ticks: int, warmup: int = 200) -> dict:
    """One speed probe (`bench/solver.py --ticks N --warmup W --no-gil`); on a failure the
    result says why (`error`) and has no value."""
    script = ["bench/solver.py", "--ticks", str(ticks), "--warmup", str(warmup), "--no-gil"]
    try:
        return probe_result(_run_json(script, timeout=120 + ticks * 0.01))
    except (RuntimeError, subprocess.TimeoutExpired) as exc:
        return {"both_arms_p50_us": None, "error": str(exc)}


def speed_changes(rows: list[Row], factor: float = PROBE_CHANGE) -> list[str]:
    """The runs (once each, in order) whose probes before and after differ by more than
    `factor`, as "run (before→after µs)"."""
    named: dict[str, str] = {}
    for r in rows:
        b, a = r.probe_before_us, r.probe_after_us
        if b and a and max(a / b, b / a) > factor:
            named.setdefault(r.run, f"{r.run} ({r.probe_text()} us)")
    return list(named.values())


def _number(v: float) -> str:
    """1336.6 → '1337', 2.62 → '2.62', 0.0005 → '0.0005' (no exponents in the table)."""
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}" if abs(v) >= 1e-3 else f"{v:.2g}"


def table(rows: list[Row]) -> str:
    lines = [
        f"{'run':8s} {'target':40s} {'measured':>10s} {'limit':>8s} {'unit':5s} "
        f"{'steal':>6s} {'probe':>9s}  verdict",
        "-" * 106,
    ]
    for r in rows:
        measured = "-" if r.measured is None else _number(r.measured)
        limit = "-" if r.limit is None else f"{r.limit:g}"
        steal = "?" if r.steal is None else f"{r.steal:.1f}%"
        lines.append(
            f"{r.run:8s} {r.target:40s} {measured:>10s} {limit:>8s} {r.unit:5s} "
            f"{steal:>6s} {r.probe_text():>9s}  {r.verdict()}"
        )
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", default=",".join(RUNS), help=f"comma-separated, of {RUNS}")
    ap.add_argument("--duration", type=float, default=LOOP_S, help="each loop run [s]")
    ap.add_argument("--demo-duration", type=float, default=DEMO_S, help="the demo run [s]")
    ap.add_argument(
        "--probe-ticks",
        type=int,
        default=PROBE_TICKS,
        help="ticks of each host speed probe (bench/solver.py) around the runs; 0: none",
    )
    ap.add_argument("--json", default=None, help="also write the results here")
    args = ap.parse_args()
    runs = [r.strip() for r in args.runs.split(",") if r.strip()]
    unknown = [r for r in runs if r not in RUNS + EXTRA_RUNS]
    if unknown:
        ap.error(f"--runs: unknown {unknown}; expected some of {', '.join(RUNS + EXTRA_RUNS)}")

    m = machine()
    print(
        f"cafe targets (issue 12) — {m['cpu']} ({m['cores']} cores; Linux {m['kernel']}, "
        f"conntrack buckets {m['conntrack_buckets']}); runs: {', '.join(runs)}"
    )
    rows: list[Row] = []
    results: dict[str, dict] = {}
    probes: list[dict] = []

    def probe() -> float | None:
        if args.probe_ticks <= 0:
            return None
        result = run_probe(args.probe_ticks)
        probes.append(result)
        value = result.get("both_arms_p50_us")
        said = "failed: " + result.get("error", "?") if value is None else f"{value:.0f} us"
        print(f"  probe: bench/solver.py --ticks {args.probe_ticks}, both arms p50 {said}")
        return value

    before = probe()
    for name in runs:
        first = len(rows)
        # A run that fails is reported ("no value") and the others still run.
        if name in ("demo", "demo_rt"):
            rt = name == "demo_rt"
            print(f"  {name}: cafe serve --demo --duration {args.demo_duration:g}"
                  f"{' (service.realtime: true)' if rt else ''} ...", flush=True)  # fmt: skip
            try:
                result, steal = run_demo(args.demo_duration, realtime=rt)
            except (ValueError, subprocess.TimeoutExpired) as exc:
                print(f"  {name}: no result: {exc}")
                result, steal = {"error": str(exc)}, None
            results[name] = {**result, "steal": steal}
            rows += judge_demo(result, steal, args.demo_duration >= DEMO_S, name)
        else:
            print(f"  {name}: bench/loop.py {' '.join(loop_args(name, args.duration))} ...",
                  flush=True)  # fmt: skip
            try:
                result = run_loop(name, args.duration)
            except (RuntimeError, subprocess.TimeoutExpired) as exc:
                print(f"  {name}: no result: {exc}")
                result = {"error": str(exc)}
            results[name] = result
            rows += judge_loop(name, result, args.duration >= LOOP_S)
        after = probe()
        results[name]["probe_us"] = [before, after]
        for r in rows[first:]:
            r.probe_before_us, r.probe_after_us = before, after
        before = after
    print()
    print(table(rows))
    if probes:
        print(
            "probe: bench/solver.py both arms' compute p50 [us] before→after each run "
            "(the host's speed; lower is faster)"
        )
    changed = speed_changes(rows)
    if changed:
        print(
            f"the host's speed changed by more than {PROBE_CHANGE:g}x during: "
            f"{', '.join(changed)}; those verdicts are the host's as much as the code's"
        )
    if args.json:
        write_report(
            {
                "machine": m,
                "command": "python bench/targets.py " + " ".join(sys.argv[1:]),
                "targets": [{**asdict(r), "met": r.met, "verdict": r.verdict()} for r in rows],
                "runs": results,
                "probes": probes,
                "speed_changed_during": changed,
            },
            args.json,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
