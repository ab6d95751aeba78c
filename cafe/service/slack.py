"""Work that shares the control thread runs only where it fits before the next deadline.

The publisher's jobs (each topic's message: build, JSON encode, send; then the loop
summary) cost 2–150 µs hot and up to ~1.3 ms at a cold cache on the 2-core AMD VM, all on
the control task's thread. Run right after a tick they still overran the next deadline
whenever that tick was long (500 Hz), and at 1 kHz on every publish (~3 % of ticks = 30 Hz
/ 1 kHz: the missed ticks measured there). So each job runs only while the slack — the
time to the next deadline, less the control task's final busy-wait — is at least its
expected cost, else it waits for the next tick; after `patience` [s] it runs right after a
tick anyway, so that a machine with no slack still publishes, only late.

`CostEstimate` is the expected cost: the largest recent duration, decaying by `decay` per
sample (a cold-cache spike raises it at once and is forgotten over ~1 s at 30 Hz).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable


class CostEstimate:
    """Decaying maximum of a job's durations [s]."""

    __slots__ = ("decay", "value", "samples")

    def __init__(self, decay: float = 0.97) -> None:
        self.decay = float(decay)
        self.value = 0.0
        """Expected duration of the next run [s] (0 before the first sample)."""
        self.samples = 0

    def add(self, duration: float) -> None:
        self.value = max(float(duration), self.value * self.decay)
        self.samples += 1


class SlackGate:
    """Lets a job run only where the slack before the next control tick fits its cost.

    `ticked`: the control task's event, set after every tick (and when it stops);
    `slack(now)` [s]: how long a callback starting at `now` may run without delaying the
    next tick (`ControlTask.slack`); `running()`: whether the control task runs (if not,
    jobs run at once). Consecutive jobs run back to back while the slack lasts, so one
    round of the publisher usually fits after a single tick, in warm caches.
    Counters: `runs`, `deferred` (ticks waited for because the slack was too short),
    `forced` (runs without room, after `patience`).
    """

    def __init__(
        self,
        ticked: asyncio.Event,
        slack: Callable[[float], float],
        running: Callable[[], bool],
        *,
        clock: Callable[[], float] = time.perf_counter,
        activity: Callable[[str, float, float], None] | None = None,
    ) -> None:
        self.ticked = ticked
        self.slack = slack
        self.running = running
        self.clock = clock
        self.activity = activity
        """Told `(name, start, end)` of every job (`LateTickLog.activity`: which job made a
        tick late)."""
        self.runs = 0
        self.deferred = 0
        self.forced = 0

    async def wait(self, cost: CostEstimate, patience: float) -> None:
        """Return once the slack is at least `cost.value` (at once if it already is), or
        right after the first tick past `patience` [s] (counted in `forced`), or at once
        while the control task does not run."""
        give_up = self.clock() + patience
        ticked = False
        while self.running():
            now = self.clock()
            if self.slack(now) >= cost.value:
                break
            if ticked and now >= give_up:
                self.forced += 1
                break
            if ticked:
                self.deferred += 1
            self.ticked.clear()
            await self.ticked.wait()
            ticked = True
        self.runs += 1

    async def run(
        self, job: Callable[[], object], cost: CostEstimate, patience: float, name: str = "job"
    ):
        """`wait`, then run `job()` and record its duration in `cost`; returns its result."""
        await self.wait(cost, patience)
        t0 = self.clock()
        try:
            return job()
        finally:
            t1 = self.clock()
            cost.add(t1 - t0)
            if self.activity is not None:
                self.activity(name, t0, t1)
