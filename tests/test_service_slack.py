"""Work beside the control loop runs only in a tick's slack (`cafe.service.slack`), and
the loop statistics it computes there (`RollingStats.percentiles`).

The gate is driven by a real `asyncio.Event` set by hand and a fake clock/slack: nothing
here depends on how fast the machine is.
"""

import asyncio
import time

import numpy as np
import pytest

from cafe.service.control_loop import ControlTask, LoopStats
from cafe.service.slack import CostEstimate, SlackGate
from cafe.service.stats import RollingStats


class Ticks:
    """A fake control task: each `tick(slack)` advances the fake clock by one 2 ms period
    and sets the event, leaving `slack` [s] until the next deadline (less its busy-wait)."""

    def __init__(self) -> None:
        self.event = asyncio.Event()
        self.now = 0.0
        self.room_until = 0.0
        self.running = True

    def clock(self) -> float:
        return self.now

    def slack(self, now: float) -> float:
        return self.room_until - now

    def gate(self) -> SlackGate:
        return SlackGate(self.event, self.slack, lambda: self.running, clock=self.clock)

    async def tick(self, slack: float) -> None:
        self.now += 0.002
        self.room_until = self.now + slack
        self.event.set()
        for _ in range(5):  # let the waiting job see it
            await asyncio.sleep(0)


async def test_a_job_waits_for_a_tick_with_enough_slack():
    ticks = Ticks()
    gate = ticks.gate()
    cost = CostEstimate()
    cost.add(0.0005)  # the job took 500 µs last time
    ran = []
    job = asyncio.ensure_future(gate.run(lambda: ran.append(ticks.now), cost, patience=1.0))
    await asyncio.sleep(0)
    for slack in (0.0001, 0.0003, 0.0004):  # too short: deferred
        await ticks.tick(slack)
        assert not ran
    await ticks.tick(0.0012)
    await job
    assert ran == [pytest.approx(0.008)]  # after the 4th tick, the first with room
    assert (gate.deferred, gate.forced, gate.runs) == (3, 0, 1)


async def test_without_room_a_job_runs_after_its_patience():
    ticks = Ticks()
    gate = ticks.gate()
    cost = CostEstimate()
    cost.add(0.003)  # longer than any period's slack
    ran = []
    job = asyncio.ensure_future(gate.run(lambda: ran.append(ticks.now), cost, patience=0.005))
    await asyncio.sleep(0)
    n = 0
    while not ran:
        await ticks.tick(0.0001)
        n += 1
        assert n < 10
    await job
    assert ran[0] >= 0.005  # not before its patience ran out
    assert gate.forced == 1 and gate.deferred == n - 1


async def test_jobs_run_back_to_back_while_the_slack_lasts():
    """Two 300 µs jobs fit in one tick's 1 ms of slack; a third of 500 µs no longer does
    and waits for the next tick."""
    ticks = Ticks()
    gate = ticks.gate()
    costs = [CostEstimate() for _ in range(3)]
    for c, d in zip(costs, (0.0003, 0.0003, 0.0005), strict=True):
        c.add(d)
    ran = []

    def job(i):
        ran.append((i, ticks.now))
        ticks.now += costs[i].value  # it takes as long as expected

    async def round_():
        for i in range(3):
            await gate.run(lambda i=i: job(i), costs[i], patience=1.0)

    r = asyncio.ensure_future(round_())
    await asyncio.sleep(0)
    await ticks.tick(0.001)
    assert [i for i, _ in ran] == [0, 1]
    assert ran[1][1] == pytest.approx(0.0023)  # right after the first, same slack
    await ticks.tick(0.001)
    await r
    # after the second tick (the fake clock moved one period on from the end of job 1)
    assert [i for i, _ in ran] == [0, 1, 2] and ran[2][1] == pytest.approx(0.0026 + 0.002)
    assert gate.deferred == 0 and gate.forced == 0


async def test_while_the_control_task_does_not_run_a_job_runs_at_once():
    ticks = Ticks()
    ticks.running = False
    gate = ticks.gate()
    cost = CostEstimate()
    cost.add(1.0)  # would never fit
    assert await gate.run(lambda: 42, cost, patience=10.0) == 42
    assert gate.runs == 1 and gate.forced == 0 and gate.deferred == 0


async def test_stopping_the_control_task_releases_a_waiting_job():
    stats = LoopStats()
    task = ControlTask(lambda: None, 500.0, stats)
    gate = SlackGate(task.ticked, lambda _now: -1.0, lambda: task.running)  # never room
    runner = asyncio.ensure_future(task.run())
    while stats.ticks < 3:
        await asyncio.sleep(0.001)
    job = asyncio.ensure_future(gate.run(lambda: "ran", CostEstimate(), patience=1e9))
    await asyncio.sleep(0.01)
    assert not job.done()  # no room, endless patience: it waits
    task.stop()
    assert await asyncio.wait_for(job, timeout=60) == "ran"
    await runner


async def test_a_job_that_raises_still_records_its_cost():
    ticks = Ticks()
    gate = ticks.gate()
    cost = CostEstimate()

    def job():
        ticks.now += 0.001
        raise ValueError("boom")

    run = asyncio.ensure_future(gate.run(job, cost, patience=1.0))
    await asyncio.sleep(0)
    await ticks.tick(1.0)
    with pytest.raises(ValueError):
        await run
    assert cost.value == pytest.approx(0.001)


def test_cost_estimate_is_a_decaying_maximum():
    c = CostEstimate(decay=0.5)
    c.add(0.004)
    c.add(0.001)
    assert c.value == pytest.approx(0.002)  # the spike, halved once
    c.add(0.003)
    assert c.value == pytest.approx(0.003)  # a new maximum at once
    assert c.samples == 3


async def test_control_task_reports_the_slack_to_its_next_deadline():
    stats = LoopStats()
    seen = []
    task = ControlTask(lambda: None, 500.0, stats)
    assert task.slack(0.0) == float("inf")  # before the first tick

    async def watch():
        while len(seen) < 5:
            task.ticked.clear()
            await task.ticked.wait()
            now = time.perf_counter()  # the task's default clock
            seen.append((task.slack(now), task.next_deadline - now))

    watcher = asyncio.ensure_future(watch())
    runner = asyncio.ensure_future(task.run())
    await watcher
    task.stop()
    await runner
    for slack, to_deadline in seen:
        assert slack == pytest.approx(to_deadline - task.hard_spin, abs=1e-3)
        assert to_deadline <= task.period + 1e-9  # the next deadline, not a later one


@pytest.mark.parametrize("n", [1, 2, 7, 100, 250, 613])
def test_rolling_percentiles_match_numpy(n):
    """`RollingStats.percentiles` equals `np.percentile` (linear) over the window, before
    and after the ring wraps, and leaves the window's order alone."""
    rng = np.random.default_rng(n)
    r = RollingStats(250)
    data = rng.standard_normal(n) * 100.0
    for x in data:
        r.add(float(x))
    window = data[-250:]
    before = r.values().copy()
    ps = (0, 1, 50, 90, 99, 99.9, 100)
    got = r.percentiles(ps)
    np.testing.assert_allclose(got, np.percentile(window, ps), rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(r.values(), before)
    assert r.percentile(99) == pytest.approx(float(np.percentile(window, 99)), abs=1e-12)


def test_rolling_percentiles_of_an_empty_window_are_zero():
    assert RollingStats(10).percentiles((50, 99)) == (0.0, 0.0)
