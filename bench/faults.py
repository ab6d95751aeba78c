"""Fault benchmark: floods, a process stall, and what the service does about them.

A real `cafe serve` (subprocess, shipped config, free loopback ports) is driven only
through its wire protocols, as a misbehaving rig would drive it:

- the operator: the demo script (MVN 60 Hz + controller 50 Hz) from one UDP socket — the
  locked sender — for the whole run;
- `flood_avatars`: 20 000 valid MVN datagrams/s of other characters (1–7) *from the
  operator's own address and port* (MVN streaming many avatars);
- `flood_duplicates`: 20 000/s valid character-0 datagrams repeating the operator's
  current sample, from the operator's address and port (a stuck retransmitter);
- `flood_garbage`: 20 000/s random bytes from a second, foreign port;
- `stall`: the service is stopped with SIGSTOP for 0.5 s and continued (the operator keeps
  sending meanwhile).

A flood phase is the flood's own span (its process reports the times of its first and
last datagram); the ~1 s its process takes to start (Python, numpy and cafe imported, on
a core the service shares) is the phase `start_<flood>` before it, and the phase after
it starts when the flood ends. Per phase it reports missed ticks (of the ticks due),
whether an arm went to `hold`, the operator's datagrams accepted (Δpose_ok / pose
datagrams sent over the same span: the send count is read as each `state` message is
received), the worst input age, and over the whole run the largest target step per
control tick relative to the speed limit (`max_linear_speed · period`,
`max_angular_speed · period`), measured between consecutive `state` messages as |Δp| /
(v_max · T · ticks executed in between). The service's own account ends the report: its
`realtime` line and its late ticks by cause over the whole run (`preempted`: another
process took the loop's CPU, here the bench's own; `loop_work`: the intake itself).
`--realtime` runs it with `service.realtime: true`.
Targets (issue #16): ≤ 0.1 % missed, no hold, ≥ 95 % accepted, step ratio ≤ 1.

    python bench/faults.py --json bench/results/faults.json
    python bench/faults.py --realtime           # SCHED_FIFO, where permitted
"""

from __future__ import annotations

import argparse
import asyncio
import math
import multiprocessing as mp
import os
import signal
import socket
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import _host  # noqa: E402
from _serve_harness import (  # noqa: E402
    Server,
    StateSubscriber,
    free_udp_port,
    machine,
    parse_serve,
    write_report,
)

FLOOD_RATE = 20_000.0
"""Datagrams per second of each flood."""
BURST = 100
"""Datagrams per burst (every BURST / FLOOD_RATE seconds)."""


def _reuse_socket(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    s.bind(("127.0.0.1", port))
    s.setblocking(False)
    return s


# ----------------------------------------------------------------------------- operator
def operator_main(src_port: int, pose_port: int, ctrl_port: int, t0, sent, stop) -> None:
    """The demo operator from a fixed source port (shared with the locked-sender floods)."""
    import uvloop

    from cafe.service.demo import DemoOperator

    async def run() -> None:
        op = DemoOperator("127.0.0.1", pose_port, ctrl_port)
        op.sock.close()
        op.sock = _reuse_socket(src_port)
        t0.value = time.perf_counter()  # the script's time origin, for the duplicates flood
        task = asyncio.ensure_future(op.run(time.perf_counter))
        while not stop.is_set():
            sent.value = op.sent_poses
            await asyncio.sleep(0.005)
        sent.value = op.sent_poses
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)

    uvloop.run(run())


# ----------------------------------------------------------------------------- floods
def flood_main(kind: str, pose_port: int, src_port: int, t0: float, duration: float, span) -> None:
    """Floods the pose port for `duration` [s]; writes into `span` (2 shared doubles) the
    `time.perf_counter()` of its first and last datagram, so that the bench measures the
    flood itself and not the ~1 s this process takes to start (perf_counter is
    CLOCK_MONOTONIC, the same in every process)."""
    from cafe.io.mvn import encode_mvn_pose
    from cafe.service.demo import mvn_segments

    target = ("127.0.0.1", pose_port)
    rng = np.random.default_rng(16)
    if kind == "flood_garbage":
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # a foreign port
        sock.setblocking(False)
        pool = [rng.bytes(int(n)) for n in rng.integers(1, 1200, 256)]
    else:
        sock = _reuse_socket(src_port)
        pool = []
        if kind == "flood_avatars":
            segs = mvn_segments(5.0)
            for character in range(1, 8):
                pool += encode_mvn_pose(1000 + character, 5000, segs, character_id=character)
    period = BURST / FLOOD_RATE
    span[0] = time.perf_counter()
    t_end = span[0] + duration
    k = 0
    next_burst = time.perf_counter()
    while time.perf_counter() < t_end:
        if kind == "flood_duplicates":
            # The operator's current sample, again and again (same counter: DemoOperator
            # sends counter k at script time (k - 1) / 60).
            t = time.perf_counter() - t0
            pool = encode_mvn_pose(int(t * 60.0) + 1, int(t * 1000), mvn_segments(t))
        for _ in range(BURST):
            try:
                sock.sendto(pool[k % len(pool)], target)
            except (BlockingIOError, OSError):
                pass
            k += 1
        next_burst += period
        delay = next_burst - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    span[1] = time.perf_counter()
    sock.close()


# ----------------------------------------------------------------------------- analysis
def _angle(q1, q2) -> float:
    d = abs(float(np.dot(q1, q2)))
    return 2.0 * math.acos(min(1.0, d))


def step_ratios(msgs, period: float, v_lin: float, v_ang: float) -> tuple[float, float]:
    """Largest |Δtarget| / (v_max · T · ticks executed) between consecutive state messages
    (`msgs`: tuples that end with one, as `records`; intervals with a watchdog hold excluded
    where the service reports them: a hold puts the target on the measured pose, which
    commands no motion)."""
    worst_lin = worst_ang = 0.0
    for (*_, a), (*_, b) in zip(msgs, msgs[1:], strict=False):
        holds_a, holds_b = a["loop"].get("watchdog_holds"), b["loop"].get("watchdog_holds")
        if holds_a is not None and holds_b != holds_a:
            continue  # a watchdog hold put the target on the measured pose (no motion)
        if "ticks" in a["loop"] and "ticks" in b["loop"]:
            # The ticks the service executed in between (catch-up ticks run back to back,
            # so the wall-clock gap between two messages can hide several).
            ticks = max(1, int(b["loop"]["ticks"]) - int(a["loop"]["ticks"]))
        else:
            dt = float(b["t"]) - float(a["t"])
            missed = int(b["loop"]["missed_ticks"]) - int(a["loop"]["missed_ticks"])
            ticks = max(1, round(dt / period) - missed)
        for side in ("left", "right"):
            ta, tb = a["arms"][side]["target_world"], b["arms"][side]["target_world"]
            dp = float(np.linalg.norm(np.subtract(tb["p"], ta["p"])))
            da = _angle(np.asarray(ta["q"]), np.asarray(tb["q"]))
            worst_lin = max(worst_lin, dp / (v_lin * period * ticks))
            worst_ang = max(worst_ang, da / (v_ang * period * ticks))
    return worst_lin, worst_ang


def in_window(records: list, t0: float, t1: float) -> list:
    """The records `(receive time [s], operator datagrams sent by then, state message)`
    received in [t0, t1]."""
    return [r for r in records if t0 <= r[0] <= t1]


def phase_summary(name, records, period) -> dict:
    """One phase from its records (`in_window`): the loop's and the intake's counters
    between its first and last state message, and the operator's pose datagrams sent over
    the same span (the send count read at each message's receipt), so that `accepted` is
    the share of what was sent meanwhile (≈ 100 % when nothing is lost)."""
    if len(records) < 2:
        return {"phase": name, "messages": len(records)}
    sent0, sent1 = records[0][1], records[-1][1]
    msgs = [m for *_, m in records]
    a, b = msgs[0], msgs[-1]
    dt = float(b["t"]) - float(a["t"])
    due = max(1, round(dt / period))
    missed = int(b["loop"]["missed_ticks"]) - int(a["loop"]["missed_ticks"])
    counters = {k: int(b["counters"][k]) - int(a["counters"].get(k, 0)) for k in b["counters"]}
    sent = max(1, sent1 - sent0)
    modes = {m["arms"][s]["mode"] for m in msgs for s in ("left", "right")}
    ages = [float(m["arms"][s]["input_age_ms"]) for m in msgs for s in ("left", "right")]
    return {
        "phase": name,
        "seconds": dt,
        "messages": len(msgs),
        "ticks_due": due,
        "missed_ticks": missed,
        "missed_percent": 100.0 * missed / due,
        "hold_seen": "hold" in modes,
        "modes": sorted(modes),
        "operator_sent": sent1 - sent0,
        "operator_accepted_percent": 100.0 * counters.get("pose_ok", 0) / sent,
        "input_age_max_ms": max(ages),
        "counters": counters,
        "state_rate_hz": (len(msgs) - 1) / dt if dt > 0 else float("nan"),
    }


def _serve_account(text: str) -> dict:
    """The service's own account (`parse_serve`: its `realtime` line, the late ticks by
    cause over the whole run), or the reason there is none."""
    try:
        return parse_serve(text)
    except ValueError as exc:
        return {"error": str(exc)}


# ----------------------------------------------------------------------------- main
def run(args) -> dict:
    overrides = {"service": {"realtime": True}} if args.realtime else None
    server = Server(
        demo=False, config=args.config, config_overrides=overrides, extra_args=args.serve_arg
    )
    sub = StateSubscriber(server.zmq_pub)
    ctx = mp.get_context("spawn")
    stop = ctx.Event()
    sent = ctx.Value("q", 0)
    procs = []
    try:
        server.wait_ready(sub)
        cfg = server.cfg_data
        period = 1.0 / float(cfg["control"]["rate_hz"])
        v_lin = float(cfg["retarget"]["max_linear_speed"])
        v_ang = float(cfg["retarget"]["max_angular_speed"])
        src_port = free_udp_port()
        t0_shared = ctx.Value("d", 0.0)
        op = ctx.Process(
            target=operator_main,
            args=(src_port, server.pose_port, server.controller_port, t0_shared, sent, stop),
            daemon=True,
        )
        op.start()
        procs.append(op)
        records: list = []  # (receive time, operator datagrams sent, state message)

        def poll() -> None:
            n = sent.value  # the send count as these messages are received (one poll)
            records.extend((t, n, m) for t, m in sub.drain())

        def collect(seconds: float, done=None) -> tuple[float, float]:
            """Poll for `seconds`, or until `done()` is true; the span polled (perf_counter
            [s])."""
            t_start = time.perf_counter()
            while time.perf_counter() < t_start + seconds and not (done and done()):
                time.sleep(0.02)
                poll()
            return t_start, time.perf_counter()

        collect(args.warmup)  # engage (1.5 s) and converge
        host0 = _host.cpu_times()
        t0 = t0_shared.value
        phases = []
        phases.append(phase_summary("baseline", in_window(records, *collect(args.settle)), period))
        for kind in ("flood_avatars", "flood_duplicates", "flood_garbage"):
            span = ctx.Array("d", [math.nan, math.nan])
            flood = ctx.Process(
                target=flood_main,
                args=(kind, server.pose_port, src_port, t0, args.seconds, span),
                daemon=True,
            )
            t_spawn = time.perf_counter()
            flood.start()
            procs.append(flood)
            collect(args.seconds + 60.0, done=lambda f=flood: f.exitcode is not None)
            if flood.exitcode != 0 or not math.isfinite(span[1]):
                raise RuntimeError(f"{kind}: the flood process failed (exit {flood.exitcode})")
            # The flood's own span; its process's start-up (~1 s of a core: Python, numpy
            # and cafe imported) is reported apart, as what this bench costs the machine.
            start = in_window(records, t_spawn, span[0])
            phases.append(phase_summary(f"start_{kind}", start, period))
            phases.append(phase_summary(kind, in_window(records, span[0], span[1]), period))
            t_end = collect(args.settle)[1]
            after = in_window(records, span[1], t_end)
            phases.append(phase_summary(f"after_{kind}", after, period))

        # The stall: SIGSTOP the service for 0.5 s while the operator goes on.
        t_start = collect(0.3)[0]
        os.kill(server.pid, signal.SIGSTOP)
        collect(args.stall)
        os.kill(server.pid, signal.SIGCONT)
        t_end = collect(args.settle + 1.0)[1]
        stall_records = in_window(records, t_start, t_end)
        stall = phase_summary("stall", stall_records, period)
        stall["stall_s"] = args.stall
        stall["step_ratio_linear"], stall["step_ratio_angular"] = step_ratios(
            stall_records, period, v_lin, v_ang
        )
        phases.append(stall)
        lin, ang = step_ratios(records, period, v_lin, v_ang)
        host = _host.host_share(host0, _host.cpu_times())
    finally:
        stop.set()
        for p in procs:
            p.join(5)
            if p.is_alive():
                p.kill()
        rc = server.stop()
        sub.close()
    return {
        "phases": phases,
        "step_ratio_linear": lin,
        "step_ratio_angular": ang,
        "flood_rate_per_s": FLOOD_RATE,
        "service_exit_code": rc,
        "serve": _serve_account(server.log()),
        "host": host,
        "serve_command": " ".join(server.cmd),
    }


def print_table(r: dict) -> None:
    m = r["machine"]
    print(f"\ncafe fault benchmark — {m['cpu']} ({m['cores']} cores)")
    print(
        f"  {'phase':<24} {'missed %':>9} {'hold':>5} {'accepted %':>11} "
        f"{'age max ms':>11} {'state Hz':>9}"
    )
    for p in r["phases"]:
        if "missed_percent" not in p:
            print(f"  {p['phase']:<24} (too few state messages: {p['messages']})")
            continue
        print(
            f"  {p['phase']:<24} {p['missed_percent']:9.3f} {str(p['hold_seen']):>5} "
            f"{p['operator_accepted_percent']:11.1f} {p['input_age_max_ms']:11.1f} "
            f"{p['state_rate_hz']:9.1f}"
        )
    print(
        f"  largest target step per tick / limit: linear {r['step_ratio_linear']:.3f}, "
        f"angular {r['step_ratio_angular']:.3f} (whole run; ≤ 1 keeps the limit)"
    )
    for p in r["phases"]:
        if p["phase"] == "stall" and "step_ratio_linear" in p:
            print(
                f"  after the {p['stall_s']:.1f} s stall: linear {p['step_ratio_linear']:.3f}, "
                f"angular {p['step_ratio_angular']:.3f}"
            )
    print(f"  {_host.describe(r['host'])}")
    serve = r.get("serve", {})
    if "error" in serve:
        print(f"  the service's account: none ({serve['error']})")
    elif serve:
        print(f"  realtime: {serve['realtime']}")
        print(f"  the service, whole run: {serve['late_line']}")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seconds", type=float, default=3.0, help="length of each flood [s]")
    parser.add_argument("--settle", type=float, default=2.0, help="quiet time between [s]")
    parser.add_argument("--stall", type=float, default=0.5, help="SIGSTOP length [s]")
    parser.add_argument("--warmup", type=float, default=6.0, help="engage and converge [s]")
    parser.add_argument("--config", default=None)
    parser.add_argument(
        "--realtime", action="store_true", help="service.realtime: true (SCHED_FIFO, mlockall)"
    )
    parser.add_argument(
        "--serve-arg", action="append", default=[], help="extra `cafe serve` argument"
    )
    parser.add_argument("--json", default=None, help="write the results here")
    args = parser.parse_args(argv)
    result = run(args)
    result["machine"] = machine()
    result["command"] = "python bench/faults.py " + " ".join(argv or sys.argv[1:])
    print_table(result)
    write_report(result, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
