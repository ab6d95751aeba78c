"""Late ticks attributed to a cause (`cafe.service.late_ticks`).

The attribution is driven with numbers (a fake thread-CPU clock and switch counter): one
named case per cause. Then the real control task on the real event loop, where the only
thing the tests rely on is CPU time a callback burns itself or a sleep inside a tick —
never how fast the machine is.
"""

from __future__ import annotations

import asyncio
import time

import pytest

from cafe.service.control_loop import ControlTask, LoopStats
from cafe.service.late_ticks import LateCause, LateTickLog, describe
from cafe.service.slack import CostEstimate, SlackGate
from tests.service_helpers import run_for


class Thread:
    """The loop thread's CPU time [s] and (voluntary, involuntary) switches, set by hand."""

    def __init__(self) -> None:
        self.cpu = 0.0
        self.vol = 0
        self.invol = 0

    def log(self) -> LateTickLog:
        return LateTickLog(
            100e-6, hard_spin=200e-6, cpu_clock=lambda: self.cpu, switches=self.switches
        )

    def switches(self) -> tuple[int, int]:
        return (self.vol, self.invol)


D = 10.0  # the deadline [s]
MS = 1e-3


def run_case(case: dict) -> tuple[LateTickLog, object]:
    """One interval: the previous tick ends, the sleep returns (or not), the busy-wait
    starts, the tick starts. `case` gives the times relative to D [ms], the thread's CPU
    time spent in each phase [ms], the switches after the wake-up and the named work."""
    th = Thread()
    log = th.log()
    # The previous tick: due 2 ms before D, on time, with its own CPU time and switches.
    assert log.tick_start(D - 2 * MS, D - 2 * MS, 0) is None
    th.cpu += case.get("tick_cpu", 0.1) * MS
    th.vol += case.get("tick_vol", 0)
    th.invol += case.get("tick_invol", 0)
    log.tick_end(D + case["end"] * MS)
    for name, a, b in case.get("work", ()):
        log.activity(name, D + a * MS, D + b * MS)
    if "woke" in case:
        th.cpu += case.get("cpu_asleep", 0.0) * MS
        th.vol += 1  # the sleep itself
        log.woke(D + case["woke"] * MS)
    th.cpu += case["cpu_yield"] * MS
    th.vol += case.get("vol", 0)
    th.invol += case.get("invol", 0)
    log.spinning(D + case["spun"] * MS)
    th.cpu += max(0.0, case["start"] - case["spun"]) * MS - case.get("spin_off", 0.0) * MS
    rec = log.tick_start(D, D + case["start"] * MS, case.get("missed", 0))
    return log, rec


CASES = {
    # The previous tick (2.4 ms, 2.3 of them on the CPU) ended 0.4 ms after this deadline.
    "previous tick overran": (
        dict(tick_cpu=2.3, end=0.4, spun=0.45, cpu_yield=0.05, start=0.5),
        LateCause.OVERRUN,
        "previous tick",
    ),
    # The same tick with 0.6 ms of CPU time: off the CPU 1.8 ms, without a switch.
    "previous tick stolen": (
        dict(tick_cpu=0.6, end=0.4, spun=0.45, cpu_yield=0.05, start=0.5),
        LateCause.STOLEN,
        "previous tick",
    ),
    # ... with a voluntary switch: it waited for the physics worker.
    "previous tick waited": (
        dict(tick_cpu=0.6, tick_vol=1, end=0.4, spun=0.45, cpu_yield=0.05, start=0.5),
        LateCause.BLOCKED,
        "previous tick",
    ),
    # Asleep until 0.8 ms past the deadline, nothing of ours ran.
    "late wake-up": (
        dict(end=-1.9, woke=0.8, cpu_yield=0.0, spun=0.8, start=0.8),
        LateCause.WAKEUP,
        "",
    ),
    # Woke in time, then 2.6 of 2.7 ms off the CPU, switched out by the OS.
    "preempted while yielding": (
        dict(end=-1.9, woke=-1.5, cpu_yield=0.1, invol=1, spun=1.2, start=1.25),
        LateCause.PREEMPTED,
        "",
    ),
    # The same, but by a voluntary switch (waiting for the GIL), none involuntary.
    "blocked while yielding": (
        dict(end=-1.9, woke=-1.5, cpu_yield=0.1, vol=3, spun=1.2, start=1.25),
        LateCause.BLOCKED,
        "",
    ),
    # Off the CPU without any switch: the hypervisor ran another guest.
    "stolen while yielding": (
        dict(end=-1.9, woke=-1.5, cpu_yield=0.1, spun=1.2, start=1.25),
        LateCause.STOLEN,
        "",
    ),
    # The busy-wait started in time and the tick 1.5 ms after the deadline.
    "preempted in the busy-wait": (
        dict(end=-1.9, woke=-1.5, cpu_yield=1.3, invol=1, spun=-0.2, start=1.5, spin_off=1.5),
        LateCause.PREEMPTED,
        "",
    ),
    # On the CPU all the time after the wake-up: the `state` job ran over the deadline.
    "a job ran over the deadline": (
        dict(
            end=-1.9,
            woke=-1.5,
            cpu_yield=2.5,
            spun=1.0,
            start=1.0,
            work=[("pose datagrams", -1.8, -1.7), ("state", -0.3, 1.0)],
        ),
        LateCause.LOOP_WORK,
        "state",
    ),
    "an unnamed callback ran over the deadline": (
        dict(end=-1.9, woke=-1.5, cpu_yield=2.5, spun=1.0, start=1.0),
        LateCause.LOOP_WORK,
        "unnamed",
    ),
    # The wake-up came late because a decode ran then (on the CPU): the decode's fault.
    "a decode delayed the wake-up": (
        dict(
            end=-1.9,
            woke=1.0,
            cpu_asleep=2.0,
            cpu_yield=0.0,
            spun=1.0,
            start=1.0,
            work=[("pose datagrams", -1.0, 0.95)],
        ),
        LateCause.LOOP_WORK,
        "pose datagrams",
    ),
    # Behind schedule, no sleep: from the end of the previous tick, on the CPU.
    "no sleep, a job ran over": (
        dict(end=-0.1, cpu_yield=0.6, spun=0.5, start=0.5, work=[("status", -0.05, 0.5)]),
        LateCause.LOOP_WORK,
        "status",
    ),
}


@pytest.mark.parametrize("name", list(CASES))
def test_each_cause(name):
    case, cause, culprit = CASES[name]
    log, rec = run_case(case)
    assert rec is not None
    assert (rec.cause, rec.culprit) == (cause, culprit)
    assert rec.lateness == pytest.approx(case["start"] * MS)
    assert rec.asleep + rec.off_cpu + rec.on_cpu <= rec.lateness + 1e-12  # shares of it
    assert log.late[cause] == 1 and log.total() == 1
    assert list(log.records) == [rec]
    assert sum(log.in_tick.values()) == (culprit == "previous tick")


def test_a_tick_within_the_threshold_or_before_any_tick_is_not_attributed():
    th = Thread()
    log = th.log()
    assert log.tick_start(D - 2 * MS, D + 1.0, 0) is None  # no previous tick to go by
    log.tick_end(D - 1.9 * MS)
    log.woke(D - 1.5 * MS)
    log.spinning(D - 0.2 * MS)
    assert log.tick_start(D, D + 90e-6, 0) is None  # 90 µs: under the 100 µs threshold
    assert log.total() == 0 and not log.records


def test_counts_missed_deadlines_and_culprits_and_reports_them():
    th = Thread()
    log = th.log()
    k = 0
    for late_ms, missed, job in ((0.3, 0, "state"), (4.5, 2, "state"), (0.2, 0, "anchors")):
        t = D + k * 10 * MS
        log.tick_start(t - 2 * MS, t - 2 * MS, 0)
        log.tick_end(t - 1.9 * MS)
        log.activity(job, t - 0.3 * MS, t + late_ms * MS)
        log.woke(t - 1.5 * MS)
        th.cpu += (1.5 + late_ms) * MS  # on the CPU throughout: the job's fault
        log.spinning(t + late_ms * MS)
        assert log.tick_start(t, t + late_ms * MS, missed).cause is LateCause.LOOP_WORK
        k += 1
    assert log.late[LateCause.LOOP_WORK] == 3 and log.missed[LateCause.LOOP_WORK] == 2
    assert dict(log.culprits) == {"state": 2, "anchors": 1}
    line = log.line()
    assert line == (
        "3 ticks more than 100 us late, 2 missed — loop_work 3 (2 missed): state 2, anchors 1"
    )
    assert describe(log.as_dict()) == line
    log.reset()
    assert log.total() == 0 and log.line() == "0 ticks more than 100 us late"


def test_deadlines_missed_before_the_first_tick_are_counted_apart():
    """Nothing ran before the first tick to blame, but its missed deadlines still count: the
    exit line accounts for every missed tick the status line shows."""
    th = Thread()
    log = th.log()
    assert log.tick_start(D, D + 7 * MS, 3) is None  # the first tick, 3 periods late
    log.tick_end(D + 7.2 * MS)
    assert log.missed_at_start == 3 and log.total() == 0
    assert log.line() == "0 ticks more than 100 us late, 3 missed — 3 missed before the first tick"
    assert describe(log.as_dict()) == log.line()
    log.reset()
    assert log.missed_at_start == 0


@pytest.mark.parametrize(
    ("tick_ms", "cause", "carried"),
    [(1.5, LateCause.LOOP_WORK, True), (2.5, LateCause.OVERRUN, False)],
    ids=["a normal tick carries the lateness on", "a tick longer than a period overran"],
)
def test_lateness_carried_over_by_a_tick_keeps_its_cause(tick_ms, cause, carried):
    """The `demo pose` job makes the tick due at D − 2 ms start 0.8 ms late; that tick
    then takes `tick_ms` [ms] of CPU and ends past D."""
    th = Thread()
    log = th.log()
    d1 = D - 2 * MS
    log.tick_start(d1 - 2 * MS, d1 - 2 * MS, 0)
    log.tick_end(d1 - 1.9 * MS)
    log.activity("demo pose", d1 - 0.5 * MS, d1 + 0.8 * MS)
    log.woke(d1 - 1.5 * MS)
    th.cpu += 2.3 * MS  # on the CPU throughout
    log.spinning(d1 + 0.8 * MS)
    first = log.tick_start(d1, d1 + 0.8 * MS, 0)
    assert (first.cause, first.culprit, first.carried) == (LateCause.LOOP_WORK, "demo pose", False)
    th.cpu += tick_ms * MS
    log.tick_end(d1 + (0.8 + tick_ms) * MS)
    th.cpu += 0.05 * MS
    log.spinning(d1 + (0.85 + tick_ms) * MS)
    rec = log.tick_start(D, d1 + (0.9 + tick_ms) * MS, 0)
    assert (rec.cause, rec.carried) == (cause, carried)
    assert rec.culprit == ("demo pose" if carried else "previous tick")
    assert log.carried[cause] == carried
    assert ("carried over" in log.line()) == carried


def test_work_is_kept_only_between_ticks():
    th = Thread()
    log = th.log()
    log.activity("before any tick", D - 5 * MS, D + 5 * MS)  # not kept: no interval yet
    log.tick_start(D - 2 * MS, D - 2 * MS, 0)
    log.tick_end(D - 1.9 * MS)
    log.activity("state", D - 1.8 * MS, D - 1.7 * MS)
    log.tick_end(D - 1.6 * MS)  # a new interval: forgets it
    log.woke(D - 1.5 * MS)
    th.cpu += 2.0 * MS
    log.spinning(D + 0.5 * MS)
    assert log.tick_start(D, D + 0.5 * MS, 0).culprit == "unnamed"


# ------------------------------------------------------------------ the real loop
@pytest.mark.parametrize(
    ("stall", "cause"),
    [("sleep", LateCause.BLOCKED), ("burn", LateCause.OVERRUN)],
    ids=["tick waits 10.5 ms", "tick burns 10.5 ms of CPU"],
)
async def test_a_long_tick_is_its_own_fault_and_every_missed_tick_is_attributed(stall, cause):
    """Tick 10 blocks the loop for more than 5 periods: sleeping (a voluntary switch, like
    a wait for the physics worker) or computing. The next tick is late because of it."""
    stats = LoopStats()

    def tick():
        if stats.ticks == 10:
            if stall == "sleep":
                time.sleep(0.0105)
            else:
                c0 = time.thread_time()
                while time.thread_time() - c0 < 0.0105:
                    pass

    task = ControlTask(tick, 500.0, stats)
    await run_for(task, 30)
    late = stats.late
    blamed = [r for r in late.records if r.culprit == "previous tick" and r.missed >= 4]
    assert blamed, list(late.records)
    rec = blamed[0]
    if stall == "sleep" and rec.involuntary:
        # On a busy machine the woken thread can also be preempted inside that tick; an
        # involuntary switch then names it (`_off_cause`: the counters cannot tell which
        # switch took the time). Seen once in a full run beside another test process.
        assert rec.voluntary >= 1 and rec.cause is LateCause.PREEMPTED, rec
    else:
        assert rec.cause is cause, rec
    # Every missed deadline belongs to a late tick that was attributed, or came before the
    # first tick (a busy machine can take the task's first periods).
    assert sum(late.missed.values()) + late.missed_at_start == stats.missed_ticks


BURN_S = 0.02
"""How long the burning callback below runs on the CPU [s]: ten periods, so that the host
would have to steal more than that within ~25 ms to outweigh it."""


async def burn_across_a_deadline() -> tuple[LoopStats, dict[str, float]]:
    """One run of the control task in which a callback scheduled right after tick 20 burns
    `BURN_S` of its own CPU time."""
    stats = LoopStats()
    burn: dict[str, float] = {}
    loop = asyncio.get_running_loop()

    def burner():
        t0, c0 = time.perf_counter(), time.thread_time()
        while time.thread_time() - c0 < BURN_S:
            pass
        burn["t0"], burn["t1"] = t0, time.perf_counter()
        stats.late.activity("burner", t0, burn["t1"])

    def after_tick():
        if stats.ticks == 20:
            loop.call_soon(burner)

    task = ControlTask(lambda: None, 500.0, stats, after_tick=after_tick)
    await run_for(task, 40)
    return stats, burn


async def test_a_callback_burning_cpu_across_a_deadline_is_named():
    """A callback that burns 20 ms of its own CPU time across a deadline: the first
    deadline inside it is late by at least the burn less a period, and its cause is that
    callback. The largest share of a lateness names its cause by design, so a run in which
    the host took more of it than the callback (steal time on a VM: seen once in a
    fresh-clone run, 5.3 ms stolen during a 6 ms burn) is no verdict on the naming; such a
    run is shown in the failure message and the burn is repeated, three runs at most."""
    seen = []
    for _ in range(3):
        stats, burn = await burn_across_a_deadline()
        hit = [r for r in stats.late.records if burn["t0"] < r.deadline < burn["t1"]]
        assert hit, list(stats.late.records)
        first = min(hit, key=lambda r: r.deadline)
        assert first.lateness >= BURN_S - 0.002 - 1e-9, first
        assert first.on_cpu > 0.0, first  # the burn is measured on the CPU, whoever wins
        if first.on_cpu < max(first.off_cpu, first.asleep):
            seen.append(first)  # the host's share was larger: judged on another run
            continue
        assert (first.cause, first.culprit) == (LateCause.LOOP_WORK, "burner"), first
        assert stats.late.culprits["burner"] >= 1
        return
    raise AssertionError(f"the host outweighed a {BURN_S * 1e3:.0f} ms burn in 3 runs: {seen}")


async def test_slack_jobs_are_reported_by_name():
    """The service's gate tells the log each job's name and times (`Service.run_in_slack`)."""
    seen = []
    ticked = asyncio.Event()
    gate = SlackGate(ticked, lambda now: 1.0, lambda: True, activity=lambda *a: seen.append(a))
    assert await gate.run(lambda: 7, CostEstimate(), 0.01, "state") == 7
    ((name, t0, t1),) = seen
    assert name == "state" and t0 <= t1
