"""End-to-end loop benchmark: the full service on the simulated robot, under operator traffic.

The service runs in this process (uvloop, real MuJoCo, real OSQP). A second process plays
the operator over real sockets — the demo script as Xsens MVN datagrams at 60 Hz and
controller JSON at 50 Hz — and subscribes to the ZeroMQ `anchors` topic to time its
arrivals. Reported:

- control tick lateness p50/p99/max [µs], missed ticks, achieved rate;
- controller compute per tick (both arms) p50/p99 [µs], OSQP update+solve per arm p50/p99;
- whole tick (state, controllers, command; the physics too with `--physics tick`, else
  only the ticks that had to wait for the physics worker: `physics_waits`, of which
  `physics_stolen` found it not yet awake and ran the steps themselves) p50/p99 [µs];
  with `robot.sim.background: auto` (default) also the ticks whose steps ran inside the
  tick, the changes of placement and the last cycle's loop time per tick of each;
- pose-datagram arrival → first torque command computed from it p50/p99 [µs];
- anchors period mean and jitter (std, p99 |error|) as seen by the subscriber [ms];
- CPU use of the service process and of the operator process [% of one core];
- the publisher's jobs (summary, one per topic): how many ran, how many ticks they were
  deferred for want of slack, how many ran without room (`slack_jobs`);
- every tick more than 100 µs late, by cause (`late_ticks`, `cafe.service.late_ticks`):
  the machine (a late wake-up, preempted), another thread (blocked), the loop's own work
  (the previous tick overran, a job or decode ran over the deadline, by name).

`--load N` runs N competitor processes (`python -c "while True: pass"`) beside the service
from before the warm-up until the end of the measured time, so numbers under load are
reproducible; their CPU share is reported. `--realtime` turns `service.realtime` on (the
outcome, applied to the loop thread as `cafe serve` does, is reported).

    python bench/loop.py --duration 60 --json bench/results/loop.json
    python bench/loop.py --duration 60 --load 1 --realtime
    python bench/loop.py --duration 60 --rate-hz 1000     # the 1 kHz mode
    python bench/loop.py --physics tick                   # physics inside the tick (A/B)
    python bench/loop.py --physics python                 # the GIL-taking worker (A/B)
"""

from __future__ import annotations

import argparse
import asyncio
import multiprocessing as mp
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import _host  # bench/ is the script's folder
import numpy as np
from _serve_harness import machine, percentiles, write_report


# ----------------------------------------------------------------------------- operator
def operator_main(host, pose_port, ctrl_port, endpoint, duration, conn) -> None:
    """The operator process: demo datagrams out, anchor arrival times in."""
    import zmq

    from cafe.service.demo import DemoOperator

    async def run():
        ctx = zmq.asyncio.Context()
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.SUBSCRIBE, b"anchors ")
        sub.setsockopt(zmq.LINGER, 0)
        sub.connect(endpoint)
        arrivals: list[float] = []

        async def listen():
            while True:
                await sub.recv()
                arrivals.append(time.perf_counter())

        op = DemoOperator(host, pose_port, ctrl_port)
        tasks = [asyncio.ensure_future(op.run(time.perf_counter)), asyncio.ensure_future(listen())]
        await asyncio.sleep(duration)
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        sub.close()
        ctx.term()
        return arrivals, op.sent_poses, op.sent_controller

    import uvloop
    import zmq.asyncio

    cpu0 = time.process_time()
    arrivals, poses, ctrls = uvloop.run(run())
    conn.send(
        {
            "anchor_arrivals": arrivals,
            "sent_poses": poses,
            "sent_controller": ctrls,
            "cpu_s": time.process_time() - cpu0,
        }
    )
    conn.close()


# ----------------------------------------------------------------------------- load
class Load:
    """N CPU-burning competitor processes (plain Python loops), started on `__enter__`
    and killed on `__exit__`, whatever happens in between."""

    BURN = "while True: pass"

    def __init__(self, n: int) -> None:
        self.n = n
        self.procs: list[subprocess.Popen] = []
        self._t0 = 0.0

    def __enter__(self) -> Load:
        for _ in range(self.n):
            self.procs.append(subprocess.Popen([sys.executable, "-c", self.BURN]))
        self._t0 = time.perf_counter()
        return self

    def cpu_percent(self) -> list[float]:
        """CPU use of each competitor since it started [% of one core] (Linux /proc)."""
        elapsed = max(time.perf_counter() - self._t0, 1e-9)
        out = []
        for proc in self.procs:
            try:
                fields = Path(f"/proc/{proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
                ticks = int(fields[11]) + int(fields[12])  # utime + stime
                out.append(100.0 * ticks / os.sysconf("SC_CLK_TCK") / elapsed)
            except (OSError, ValueError, IndexError):
                out.append(float("nan"))
        return out

    def __exit__(self, *exc) -> None:
        for proc in self.procs:
            proc.kill()
        for proc in self.procs:
            proc.wait()


# ----------------------------------------------------------------------------- service
async def run_service(cfg, duration: float, warmup: float, load: Load | None = None) -> dict:
    from cafe import ARMS
    from cafe.service.realtime import RtStatus, apply_realtime
    from cafe.service.service import Service

    service = Service(cfg, print_status=False)
    await service.startup()
    # As `cafe serve` does: on the loop thread, after start-up.
    rt = apply_realtime(cfg.service.realtime, cfg.service.rt_priority, cfg.service.cpu)
    tick_wait = service.choose_tick_wait(rt.scheduler.status is RtStatus.APPLIED)
    parent, child = mp.get_context("spawn").Pipe()
    proc = mp.get_context("spawn").Process(
        target=operator_main,
        args=(
            cfg.network.host,
            service.pose_port,
            service.controller_port,
            service.publisher.endpoint,
            duration + warmup,
            child,
        ),
        daemon=True,
    )
    proc.start()

    stats = service.stats
    samples: dict[str, list[float]] = {
        k: []
        for k in ("lateness", "compute", "tick", "pose_to_command", "solve_left", "solve_right")
    }
    # Collect every sample of the rolling buffers after the warm-up (each buffer holds
    # 5000 ticks = 10 s; we drain it every second).
    seen = {"lateness": 0, "compute": 0, "tick": 0, "pose_to_command": 0, "solve": 0}

    def drain(reset: bool = False) -> None:
        for key, buf in (
            ("lateness", stats.lateness_us),
            ("compute", stats.compute_us),
            ("tick", stats.tick_us),
            ("pose_to_command", stats.pose_to_command_us),
        ):
            new = buf.total - seen[key]
            if not reset and new > 0:
                samples[key].extend(_last(buf, new))
            seen[key] = buf.total
        new = stats.solve_us["left"].total - seen["solve"]
        for side in ARMS:
            if not reset and new > 0:
                samples[f"solve_{side}"].extend(_last(stats.solve_us[side], new))
        seen["solve"] = stats.solve_us["left"].total

    main = asyncio.get_running_loop().create_task(service.main_loop())
    await asyncio.sleep(warmup)
    drain(reset=True)
    stats.late.reset()
    missed0, ticks0, fallbacks0 = stats.missed_ticks, stats.ticks, service.qp_fallbacks()
    waits0 = getattr(service.hal, "waits", 0)
    stolen0 = getattr(service.hal, "stolen", 0)
    inline0 = getattr(service.hal, "inline_ticks", 0)
    switches0 = getattr(getattr(service.hal, "chooser", None), "switches", 0)
    gate = service.slack_gate
    gate0 = (gate.runs, gate.deferred, gate.forced)
    counters0 = service.counters.as_dict()
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    host0 = _host.cpu_times()
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < duration:
        await asyncio.sleep(1.0)
        drain()
    elapsed = time.perf_counter() - t0
    host = _host.host_share(host0, _host.cpu_times())
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    load_cpu = load.cpu_percent() if load is not None else []
    missed, ticks = stats.missed_ticks - missed0, stats.ticks - ticks0
    fallbacks = service.qp_fallbacks() - fallbacks0
    physics_waits = getattr(service.hal, "waits", 0) - waits0
    physics_stolen = getattr(service.hal, "stolen", 0) - stolen0
    physics_inline = getattr(service.hal, "inline_ticks", 0) - inline0
    chooser = getattr(service.hal, "chooser", None)
    physics_switches = (0 if chooser is None else chooser.switches) - switches0
    physics_means_us = (
        {} if chooser is None else {p.value: m * 1e6 for p, m in chooser.last_means.items()}
    )
    slack_jobs = {
        k: v - v0
        for k, v, v0 in zip(
            ("runs", "deferred", "forced"),
            (gate.runs, gate.deferred, gate.forced),
            gate0,
            strict=True,
        )
    }
    counters = {k: v - counters0[k] for k, v in service.counters.as_dict().items()}
    late_ticks = stats.late.as_dict()
    service.request_stop()
    await main
    op = parent.recv() if parent.poll(30) else {}
    proc.join(5)

    arrivals = np.asarray(op.get("anchor_arrivals", []))
    arrivals = arrivals[arrivals >= arrivals[0] + warmup] if arrivals.size else arrivals
    periods_ms = np.diff(arrivals) * 1e3
    nominal_ms = 1e3 / cfg.vis.rate_hz
    cpu_service = (cpu1.ru_utime + cpu1.ru_stime - cpu0.ru_utime - cpu0.ru_stime) / elapsed
    return {
        "duration_s": elapsed,
        "ticks": ticks,
        "rate_hz": ticks / elapsed,
        "missed_ticks": missed,
        "missed_fraction": missed / max(1, missed + ticks),
        "qp_fallbacks": fallbacks,
        "lateness_us": percentiles(samples["lateness"]),
        "compute_both_arms_us": percentiles(samples["compute"]),
        "tick_us": percentiles(samples["tick"]),
        "solve_us": {side: percentiles(samples[f"solve_{side}"]) for side in ARMS},
        "pose_to_command_us": percentiles(samples["pose_to_command"]),
        "anchors": {
            "n": int(periods_ms.size),
            "period_mean_ms": float(periods_ms.mean()) if periods_ms.size else float("nan"),
            "rate_hz": float(1e3 / periods_ms.mean()) if periods_ms.size else float("nan"),
            "period_std_ms": float(periods_ms.std()) if periods_ms.size else float("nan"),
            "period_p99_abs_err_ms": float(np.percentile(np.abs(periods_ms - nominal_ms), 99))
            if periods_ms.size
            else float("nan"),
        },
        "cpu_percent": {
            "service": 100.0 * cpu_service,
            "operator": 100.0 * op.get("cpu_s", float("nan")) / (duration + warmup),
        },
        "counters": counters,
        "sent": {"poses": op.get("sent_poses"), "controller": op.get("sent_controller")},
        "load": {"processes": len(load_cpu), "cpu_percent_each": load_cpu},
        "realtime": {"line": rt.line(), **rt.as_dict()},
        "tick_wait": tick_wait,
        "physics": service.hal.describe() if hasattr(service.hal, "describe") else "in the tick",
        "qp_solver": service.core.control.solver_line(),
        "physics_waits": physics_waits,
        "physics_stolen": physics_stolen,
        "physics_inline": physics_inline,
        "physics_switches": physics_switches,
        "physics_loop_us_per_tick": physics_means_us,
        "slack_jobs": slack_jobs,
        "late_ticks": late_ticks,
        "host": host,
    }


def _last(buf, n: int) -> list[float]:
    v = buf.values()
    n = min(n, len(v))
    if len(v) < buf._buf.shape[0]:  # not wrapped yet
        return v[len(v) - n :].tolist()
    i = buf._i  # next write position: the newest sample is at i-1
    idx = (np.arange(i - n, i)) % v.shape[0]
    return v[idx].tolist()


def print_table(r: dict) -> None:
    def row(name, d, unit="us"):
        print(f"  {name:<34} {d['p50']:9.1f} {d['p99']:9.1f} {d['max']:9.1f}  {unit}")

    print(f"\ncafe loop benchmark — {r['machine']['cpu']} ({r['machine']['cores']} cores)")
    print(
        f"  duration {r['duration_s']:.1f} s, ticks {r['ticks']}, rate {r['rate_hz']:.1f} Hz, "
        f"missed {r['missed_ticks']} ({100 * r['missed_fraction']:.3f} %), "
        f"QP fallbacks {r['qp_fallbacks']}"
    )
    if "host" in r:
        print(f"  {_host.describe(r['host'])}")
    load = r.get("load", {"processes": 0})
    if load["processes"]:
        each = ", ".join(f"{c:.0f}" for c in load["cpu_percent_each"])
        print(f"  LOAD ON: {load['processes']} competitor process(es), {each} % of a core each")
    else:
        print("  load: none (no competitor processes)")
    if "realtime" in r:
        print(f"  realtime: {r['realtime']['line']}")
    if "tick_wait" in r:
        print(f"  tick wait: {r['tick_wait']}")
    if "qp_solver" in r:
        print(f"  QP solver: {r['qp_solver']}")
    if "physics" in r:
        print(
            f"  physics: {r['physics']} ({r['physics_waits']} ticks waited for it, "
            f"{r.get('physics_stolen', 0)} of them ran the steps themselves)"
        )
        if r.get("physics_inline") or r.get("physics_switches"):
            means = ", ".join(
                f"{k} {v:.0f} us" for k, v in r.get("physics_loop_us_per_tick", {}).items()
            )
            print(
                f"  physics inside the tick: {r['physics_inline']} ticks, "
                f"{r['physics_switches']} changes of placement; loop time per tick in the "
                f"last cycle: {means}"
            )
    if "slack_jobs" in r:
        j = r["slack_jobs"]
        print(
            f"  publisher jobs: {j['runs']} run in a tick's slack, {j['deferred']} ticks "
            f"deferred, {j['forced']} forced (no room within their patience)"
        )
    if "late_ticks" in r:
        from cafe.service.late_ticks import describe

        print(f"  late ticks: {describe(r['late_ticks'])}")
    print(f"  {'':<34} {'p50':>9} {'p99':>9} {'max':>9}")
    row("tick lateness", r["lateness_us"])
    row("control compute, both arms", r["compute_both_arms_us"])
    row("whole tick", r["tick_us"])
    row("OSQP update+solve, left arm", r["solve_us"]["left"])
    row("OSQP update+solve, right arm", r["solve_us"]["right"])
    row("pose datagram -> torque command", r["pose_to_command_us"])
    a = r["anchors"]
    print(
        f"  anchors: {a['rate_hz']:.2f} Hz (period {a['period_mean_ms']:.2f} ms, "
        f"std {a['period_std_ms']:.2f} ms, p99 |err| {a['period_p99_abs_err_ms']:.2f} ms)"
    )
    c = r["cpu_percent"]
    print(f"  CPU: service {c['service']:.0f} %, operator {c['operator']:.0f} % of one core")
    print(f"  datagrams: {r['counters']}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--duration", type=float, default=60.0, help="measured time [s]")
    parser.add_argument("--warmup", type=float, default=3.0, help="ignored start [s]")
    parser.add_argument("--config", default=None)
    parser.add_argument(
        "--rescale",
        action="store_true",
        help="control.osqp_hold_scaling: false (OSQP redoes its equilibration every tick)",
    )
    parser.add_argument("--json", default=None, help="write the results here")
    parser.add_argument(
        "--load",
        type=int,
        default=0,
        metavar="N",
        help="run N CPU-burning competitor processes beside the service (default 0)",
    )
    parser.add_argument(
        "--rate-hz", type=float, default=None, help="control.rate_hz (e.g. 1000: the 1 kHz mode)"
    )
    parser.add_argument(
        "--realtime", action="store_true", help="service.realtime: true (SCHED_FIFO, mlockall)"
    )
    parser.add_argument(
        "--physics",
        choices=("auto", "worker", "native", "python", "tick"),
        default=None,
        help="robot.sim.background/.worker: MuJoCo steps on a worker thread (native or "
        "Python; worker: whichever runs here), inside the tick, or auto: whichever "
        "measures cheaper while it runs",
    )
    args = parser.parse_args(argv)
    if args.load < 0:
        parser.error(f"--load: expected a number of processes >= 0, got {args.load}")

    from cafe.config import config_from_dict, load_config

    cfg = load_config(args.config)
    data = cfg.model_dump(mode="json")
    # Free ports, so the benchmark can run beside a live server.
    data["network"].update(pose_port=0, controller_port=0, zmq_pub="tcp://127.0.0.1:*")
    if args.realtime:
        data["service"]["realtime"] = True
    if args.rate_hz is not None:
        data["control"]["rate_hz"] = args.rate_hz
    if args.rescale:
        data["control"]["osqp_hold_scaling"] = False
    if args.physics is not None:
        data["robot"]["sim"]["background"] = (
            "auto" if args.physics == "auto" else args.physics != "tick"
        )
        if args.physics in ("native", "python"):
            data["robot"]["sim"]["worker"] = args.physics
    cfg = config_from_dict(data, "bench")

    import uvloop

    with Load(args.load) as load:
        result = uvloop.run(run_service(cfg, args.duration, args.warmup, load))
    result["machine"] = machine()
    result["command"] = "python bench/loop.py " + " ".join(argv or sys.argv[1:])
    print_table(result)
    write_report(result, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
