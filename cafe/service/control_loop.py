"""The 500 Hz control task: absolute deadlines, a bounded spin, counted missed ticks.

Timing model. Tick k is due at `t0 + k·T`. The task sleeps on the event loop until
`spin_window` before it on asyncio's timers (libuv timers have millisecond resolution:
the task then spends up to 1.5 ms of every period spinning, i.e. a whole core), or, with
`precise_timer` (`service.tick_wait: sleep`), until `timer_lead` (0.8 ms) before it on a
Linux timerfd (`deadline_timer`, µs precision: ~80 % of a core; woken only 150 µs early,
a tick often started on a vCPU that had just been idle, later and slower), then yields
with `asyncio.sleep(0)` until `hard_spin` (200 µs) before it — the event loop keeps
serving datagrams and the publisher while it waits, so the spin never starves the other
tasks — and busy-waits the last 200 µs, so that no callback starting just before the
deadline can delay the tick (lateness p99 276 → 54 µs in bench/loop.py; a datagram that
arrives in those 200 µs is handled right after the tick). A tick that
starts more than one period late is not run: its deadline is counted in `missed_ticks`
and the schedule jumps forward, so the loop never drifts and never silently absorbs a
stall (the simulation then lags the wall clock by the missed periods). A task that is
behind schedule still yields once per tick, so a machine too slow for the rate never
starves the intake (poses would go stale and the watchdog would hold).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from cafe import ARMS
from cafe.service.deadline_timer import DeadlineTimer
from cafe.service.late_ticks import LateTickLog
from cafe.service.stats import RateMeter, RollingStats


@dataclass
class LoopStats:
    """Loop statistics reported in the `state` message and the status line."""

    lateness_us: RollingStats = field(default_factory=lambda: RollingStats(5000))
    """Start of each tick after its deadline [µs]."""
    compute_us: RollingStats = field(default_factory=lambda: RollingStats(5000))
    """Controller compute for both arms per tick [µs]."""
    tick_us: RollingStats = field(default_factory=lambda: RollingStats(5000))
    """Whole tick: state read, controllers, command [µs]; the physics too where it runs in
    the tick (`robot.sim.background: false`), else only a wait for the physics worker."""
    pose_to_command_us: RollingStats = field(default_factory=lambda: RollingStats(2000))
    """Pose-datagram arrival → first torque command computed from it [µs]."""
    solve_us: dict[str, RollingStats] = field(
        default_factory=lambda: {side: RollingStats(5000) for side in ARMS}
    )
    """OSQP update (values, refactorisation) + solve per arm per tick [µs]."""
    rate: RateMeter = field(default_factory=lambda: RateMeter(1000))
    late: LateTickLog = field(default_factory=LateTickLog)
    """Ticks more than 100 µs late, each attributed to a cause (`cafe.service.late_ticks`)."""
    ticks: int = 0
    missed_ticks: int = 0

    def summary(self) -> dict[str, float]:
        """Percentiles over the rolling windows (~100 µs: call at a few Hz, in a tick's
        slack, not per tick)."""
        late50, late99 = self.lateness_us.percentiles((50, 99))
        compute50, compute99 = self.compute_us.percentiles((50, 99))
        return {
            "rate_hz": self.rate.rate(),
            "lateness_p50_us": late50,
            "lateness_p99_us": late99,
            "compute_p50_us": compute50,
            "compute_p99_us": compute99,
            "tick_p99_us": self.tick_us.percentile(99),
            "pose_to_command_p99_us": self.pose_to_command_us.percentile(99),
        }


class ControlTask:
    """Runs `tick()` at `rate_hz` on absolute deadlines until `stop()`.

    `tick` is synchronous or a coroutine function returning None; it is timed here.
    """

    def __init__(
        self,
        tick: Callable[[], object],
        rate_hz: float,
        stats: LoopStats,
        *,
        spin_window: float = 0.0015,
        hard_spin: float = 0.0002,
        timer_lead: float | None = None,
        precise_timer: bool = False,
        clock: Callable[[], float] = time.perf_counter,
        after_tick: Callable[[], None] | None = None,
    ) -> None:
        self._tick = tick
        self._after_tick = after_tick
        """Called right after every tick, in its slack (the intake refills its budget)."""
        self._is_coro = asyncio.iscoroutinefunction(tick)
        self.period = 1.0 / rate_hz
        self.stats = stats
        self.spin_window = spin_window
        self.hard_spin = hard_spin
        stats.late.hard_spin = hard_spin
        stats.late.period = self.period
        self.timer_lead = min(0.0008, 0.4 * self.period) if timer_lead is None else timer_lead
        """How long before a deadline the timerfd wakes the task [s]: the wake-up latency
        of an idle (virtual) CPU and the loop's other callbacks fit in it, and the task then
        yields and spins on a CPU that is running again. Default min(0.8 ms, 0.4 period):
        bench/loop.py, idle 2-core Xeon, `tick_wait: sleep`: lateness p99 1.3 ms at a
        150 µs lead, 0.5 ms at 400 µs, 44-83 µs at 600 µs, 28-229 µs at 800 µs (runs vary)."""
        self.precise_timer = precise_timer
        """Wait on a timerfd (`service.tick_wait: sleep`); read when `run()` starts."""
        self.timer_kind = "asyncio"
        """Which wake-up `run()` uses: "timerfd" (Linux, µs) or "asyncio" (ms)."""
        self._clock = clock
        self._running = False
        self.ticked = asyncio.Event()
        """Set after every tick: work that may wait a few ms (publishing) waits for it, so
        it runs in the slack right after a tick instead of delaying the next one."""
        self.next_deadline = math.inf
        """Deadline of the next tick [s, `clock`] (inf until the first tick)."""

    def stop(self) -> None:
        self._running = False
        self.ticked.set()  # release what waits for a tick

    @property
    def running(self) -> bool:
        """Between the start of `run()` and `stop()` (or its end)."""
        return self._running

    def slack(self, now: float) -> float:
        """How long [s] a callback starting at `now` may run before it delays the next tick:
        up to its deadline less the final busy-wait (`hard_spin`); inf before the first tick."""
        return self.next_deadline - self.hard_spin - now

    async def run(self) -> None:
        clock = self._clock
        period = self.period
        stats = self.stats
        self._running = True
        want = self.precise_timer and self._clock is time.perf_counter
        timer = DeadlineTimer.open() if want else None
        self.timer_kind = "asyncio" if timer is None else "timerfd"
        try:
            await self._run(timer, clock, period, stats)
        finally:
            self._running = False
            self.ticked.set()
            if timer is not None:
                timer.close()

    async def _run(self, timer: DeadlineTimer | None, clock, period: float, stats) -> None:
        t0 = clock()
        k = 0
        lead = self.spin_window if timer is None else self.timer_lead
        late_log = stats.late
        while self._running:
            deadline = t0 + k * period
            remaining = deadline - clock()
            yielded = False
            if remaining > lead:
                if timer is None:
                    await asyncio.sleep(remaining - lead)
                else:
                    await timer.sleep_until(deadline - lead)
                late_log.woke(clock())
                yielded = True
            # Bounded spin: at most spin_window, yielding to the event loop each turn, except
            # for the last `hard_spin` before the deadline: a callback that starts there
            # (a datagram, a publish) would make the tick late by its whole duration.
            yield_until = deadline - self.hard_spin
            while clock() < yield_until:
                await asyncio.sleep(0)
                yielded = True
            if not yielded:
                # Behind schedule (ticks longer than the period on a loaded machine): still
                # give the loop one turn per tick, so intake and publisher never starve.
                await asyncio.sleep(0)
            late_log.spinning(clock())
            while clock() < deadline:
                pass
            if not self._running:
                break
            start = clock()
            late = start - deadline
            skipped = 0
            if late > period:
                # More than a period late: skip the overdue deadlines, count them.
                skipped = int(late / period)
                stats.missed_ticks += skipped
                k += skipped
            late_log.tick_start(deadline, start, skipped)  # if late, why (before the tick)
            late -= skipped * period
            stats.lateness_us.add(late * 1e6)
            stats.rate.tick(start)
            if self._is_coro:
                await self._tick()
            else:
                self._tick()
            end = clock()
            late_log.tick_end(end)
            stats.tick_us.add((end - start) * 1e6)
            stats.ticks += 1
            k += 1
            self.next_deadline = t0 + k * period
            self.ticked.set()
            if self._after_tick is not None:
                self._after_tick()
