"""Both arms' controllers in one tick, each keeping away from the other.

    bi = BimanualController({"left": model_l, "right": model_r}, cfg)
    statuses = bi.compute(states, targets, taus, twists=None)

`states[side]` has `.q`, `.qd` (e.g. `RobotState.arms`), `targets[side]` is the TCP target
`pin.SE3` (world), `taus[side]` the output array [Nm] (total torque). Order within the tick:
both arms are observed first (pinocchio terms and capsules at the measured state), then
each arm's QP is built with the other arm's capsules as obstacles moving with their
current velocity (plus the static ones: the torso), so neither arm sees a stale picture
of the other. `held_back(side)` says whether that arm's collision rows bind this tick.
An arm whose state is not finite does not move the other's obstacles (its last observed
capsules stay in use).
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from cafe import ARMS
from cafe.config.models import CafeConfig
from cafe.control.collision import Obstacles
from cafe.control.controller import ArmController, ControlStatus


class BimanualController:
    """One `ArmController` per arm plus the arm–arm obstacles between them."""

    def __init__(self, models: dict[str, pin.Model], cfg: CafeConfig) -> None:
        self.arms = {s: ArmController(models[s], cfg, s) for s in ARMS}
        self.other = {"left": "right", "right": "left"}
        self._static = Obstacles.static(cfg)
        # One obstacle set per arm (the other arm's capsules, then the static ones),
        # allocated once; the moving part is refreshed in place every tick.
        self._obstacles = {
            s: Obstacles.join(self.arms[self.other[s]].capsules, self._static) for s in ARMS
        }
        # Per arm: (where the other arm's capsules go in its obstacles, where they come
        # from): a, b, va, vb in one copy (the same layout on both sides).
        self._moving = {
            s: (
                self._obstacles[s].packed[:, : self.arms[self.other[s]].capsules.n],
                self.arms[self.other[s]].capsules.ends_ab,
            )
            for s in ARMS
        }

    def __getitem__(self, side: str) -> ArmController:
        return self.arms[side]

    def reset(self, q: dict[str, np.ndarray]) -> None:
        for s, c in self.arms.items():
            c.reset(q[s])

    def observe(self, states) -> dict[str, bool]:
        """Model terms and capsules of both arms at the measured `states` (one pinocchio
        pass per arm per tick); per arm, whether its state was finite (else nothing was
        updated). After it, `tcp(side)` is that arm's measured TCP pose."""
        return {s: c.observe(states[s].q, states[s].qd) for s, c in self.arms.items()}

    def tcp(self, side: str) -> tuple[np.ndarray, np.ndarray]:
        """(p [m], R) of `side`'s TCP in the world frame at the last observed state (the
        controller's own arrays: read, do not keep)."""
        t = self.arms[side].terms
        return t.p_world_ee, t.R_world_ee

    def compute(
        self,
        states,
        targets: dict[str, pin.SE3],
        taus: dict[str, np.ndarray],
        twists: dict[str, np.ndarray | None] | None = None,
        observed: dict[str, bool] | None = None,
    ) -> dict[str, ControlStatus]:
        """One tick of both arms; writes `taus[side]` [Nm], returns the statuses.
        `observed`: what `observe(states)` returned, if the caller ran it this tick on
        these very states (else it runs here)."""
        if observed is None:
            observed = self.observe(states)
        out = {}
        for s, c in self.arms.items():
            moving, caps_now = self._moving[s]
            moving[...] = caps_now  # the other arm's a, b, va, vb
            out[s] = c.compute(
                states[s].q,
                states[s].qd,
                targets[s],
                taus[s],
                twist_world_target=None if twists is None else twists.get(s),
                obstacles=self._obstacles[s],
                observed=observed[s],
            )
        return out

    def solver_line(self) -> str:
        """How OSQP runs, one line (for `cafe serve`): its interface and whether the
        scaling is held from set-up (control.osqp_hold_scaling) or redone every tick."""
        solvers = [c.solver for c in self.arms.values()]
        s = solvers[0]
        how = "C API" if s.interface == "c_api" else "Python wrapper"
        if all(x.scaling_held for x in solvers):
            scaling = "Ruiz scaling held from set-up"
        else:
            notes = sorted({x.scaling_note for x in solvers if not x.scaling_held})
            scaling = f"Ruiz scaling redone every tick ({'; '.join(notes)})"
        return f"OSQP through its {how}, {scaling}"

    def held_back(self, side: str) -> bool:
        """Whether `side`'s collision rows bind this tick (it is held back)."""
        return self.arms[side].held_back

    def min_distance(self) -> float:
        """Smallest surface distance between the arms' capsules this tick [m]."""
        return min(c.distances.min_distance for c in self.arms.values())
