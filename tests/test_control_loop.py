"""The 500 Hz control task: deadlines, missed-tick accounting, no starvation.

Only lower bounds that hold on any machine are asserted (a stall of at least X ms must be
counted as at least N missed ticks); nothing depends on how fast the machine is.
"""

import asyncio
import time

import pytest

from cafe.service.control_loop import ControlTask, LoopStats
from cafe.service.deadline_timer import DeadlineTimer
from tests.service_helpers import run_for


async def test_a_stall_is_counted_as_missed_ticks_and_the_schedule_does_not_drift():
    stats = LoopStats()
    starts = []

    def tick():
        starts.append(time.perf_counter())
        if len(starts) == 10:
            time.sleep(0.0105)  # blocks the loop for more than 5 periods of 2 ms

    task = ControlTask(tick, 500.0, stats)
    await run_for(task, 30)
    assert stats.missed_ticks >= 4  # ≥ 10.5 ms stall at 2 ms: at least 4 deadlines passed
    # Absolute deadlines, nothing absorbed: every deadline k = 0 .. K-1 was either run or
    # counted as missed, the last tick ran at or after deadline K-1 and less than a period
    # after it, the first less than a period after t0. So K-1 is the elapsed time in
    # periods, within one (an uncounted 10 ms stall would be 5 off).
    last_deadline = stats.ticks + stats.missed_ticks - 1
    elapsed = (starts[-1] - starts[0]) / task.period
    assert abs(last_deadline - elapsed) < 1.5, (last_deadline, elapsed)  # (+ OS noise)
    assert stats.lateness_us.total == stats.ticks


async def test_other_tasks_run_while_the_control_task_waits():
    stats = LoopStats()
    served = {"n": 0}

    async def other():
        while True:
            served["n"] += 1
            await asyncio.sleep(0)

    def tick():
        if stats.ticks + 1 >= 50:  # stops itself: ends even if the spin never yields
            task.stop()

    # spin_window = the whole period: the task never sleeps, so the bystander runs only
    # if the spin itself yields to the event loop.
    task = ControlTask(tick, 500.0, stats, spin_window=1.0 / 500.0)
    bystander = asyncio.ensure_future(other())
    await asyncio.sleep(0)  # let the bystander start
    served["n"] = 0
    await task.run()
    bystander.cancel()
    # The spin yields: the other task ran, many times.
    assert served["n"] > 50


async def test_coroutine_ticks_and_the_ticked_event():
    stats = LoopStats()
    seen = []

    async def tick():
        seen.append(stats.ticks)
        await asyncio.sleep(0)

    task = ControlTask(tick, 500.0, stats)
    waiter = asyncio.ensure_future(task.ticked.wait())
    await run_for(task, 5)
    assert waiter.done()
    assert seen[:5] == [0, 1, 2, 3, 4]


async def test_the_deadline_timer_never_wakes_early_and_lets_the_loop_run():
    """timerfd wake-ups (Linux): never before the requested time; meanwhile the event
    loop serves other tasks (it is a watched file descriptor, not a spin)."""
    timer = DeadlineTimer.open()
    if timer is None:
        pytest.skip("no timerfd on this system")
    served = {"n": 0}

    async def other():
        while True:
            served["n"] += 1
            await asyncio.sleep(0)

    bystander = asyncio.ensure_future(other())
    try:
        for _ in range(20):
            t = time.perf_counter() + 0.003
            await timer.sleep_until(t)
            assert time.perf_counter() >= t
        await timer.sleep_until(time.perf_counter() - 1.0)  # past: returns at once
    finally:
        bystander.cancel()
        timer.close()
    assert served["n"] > 20


async def test_the_control_task_uses_the_precise_timer_when_asked():
    stats = LoopStats()
    task = ControlTask(lambda: None, 500.0, stats, precise_timer=True)
    await run_for(task, 20)
    expected = "timerfd" if DeadlineTimer.open_possible() else "asyncio"
    assert task.timer_kind == expected
    spin = ControlTask(lambda: None, 500.0, LoopStats())  # the default: spin
    await run_for(spin, 5)
    assert spin.timer_kind == "asyncio"
    # Deadlines still hold: a tick never starts before its deadline.
    assert stats.lateness_us.percentile(0) >= 0.0
