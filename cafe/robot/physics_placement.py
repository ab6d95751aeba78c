"""`PlacementChooser`: run the simulation's steps on the worker or inside the tick, whichever
costs the control loop less, measured while it runs (`robot.sim.background: auto`).

Which placement is cheaper depends on the machine, and on a VM even on the minute: with real
cores the worker costs the loop a few µs per tick instead of the steps' 60-150 µs, but on
a VM whose two vCPUs the host time-shares, waking the worker's vCPU deschedules the loop's
and the steps inside the tick were 3-8x better in missed ticks (docs/robot.md). So the
chooser measures both, the way a researcher would run the A/B by hand: every cycle it
takes the mean loop time per tick (`BackgroundPhysics`: from the state read to the end of
`advance()`, i.e. waiting for the worker, the controllers, the command and either the
hand-over or the steps themselves) over the last `probe` ticks of the current placement,
then `probe` ticks of the other one, and keeps the other only if it was cheaper by more
than `margin`; then it holds that choice for `hold` ticks. The first tick after each
switch is not counted (it pays for the change: a read that waits for the worker's last
steps, or one that does not). Samples are clipped at `clip` (a 30 ms stall of the host
counts as `clip`, so one stall does not decide a cycle). The physics is the same either
way, step for step.
"""

from __future__ import annotations

import enum


class Placement(enum.Enum):
    WORKER = "worker"
    """The steps on the worker thread, beside the loop."""
    TICK = "tick"
    """The steps inside the tick, on the loop thread, right after the command."""


class PlacementChooser:
    """Decides, tick by tick, where the next tick's steps run; see the module docstring.

    `observe(loop_s)` once per tick with the loop time of the tick just finished [s];
    `placement` is where the next one's steps go.
    """

    def __init__(
        self,
        probe: int,
        hold: int,
        clip_s: float,
        margin: float = 0.05,
        start: Placement = Placement.WORKER,
    ) -> None:
        if probe < 2 or hold < 1:
            raise ValueError(f"probe >= 2 and hold >= 1 ticks expected, got {probe}, {hold}")
        self.probe = int(probe)
        self.hold = int(hold)
        self.clip_s = float(clip_s)
        self.margin = float(margin)
        self.placement = start
        self.switches = 0
        """Changes of placement that were kept after a probe."""
        self.cycles = 0
        """Completed probe cycles."""
        self.last_means: dict[Placement, float] = {}
        """Mean loop time per tick [s] of each placement in the last completed cycle."""
        self._incumbent = start
        self._left = self.probe  # the first cycle starts at once
        self._probing_other = False
        self._skip = 0
        self._sum = 0.0
        self._n = 0

    def observe(self, loop_s: float) -> Placement:
        """Count one tick's loop time [s]; returns the placement for the next tick."""
        if self._skip:
            self._skip -= 1
        elif self._left <= self.probe:  # the measured window: the last `probe` ticks
            self._sum += min(loop_s, self.clip_s)
            self._n += 1
        self._left -= 1
        if self._left > 0:
            return self.placement
        mean = self._sum / self._n if self._n else float("inf")
        self._sum, self._n = 0.0, 0
        if not self._probing_other:
            self.last_means = {self._incumbent: mean}
            self.placement = _other(self._incumbent)
            self._probing_other = True
            self._left = self.probe
            self._skip = 1
            return self.placement
        self.last_means[self.placement] = mean
        self.cycles += 1
        self._probing_other = False
        best = self._incumbent
        if mean < self.last_means[self._incumbent] * (1.0 - self.margin):
            best = self.placement
            self.switches += 1
        if best is not self.placement:
            self._skip = 1  # switching back: the first tick pays for it
        self.placement = best
        self._incumbent = best
        self._left = self.hold + self.probe  # hold, then measure its last `probe` ticks
        return self.placement


def _other(p: Placement) -> Placement:
    return Placement.TICK if p is Placement.WORKER else Placement.WORKER
