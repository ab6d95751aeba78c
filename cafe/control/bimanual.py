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
from cafe.control.solve_worker import SolveWorker, restore_sigint


class BimanualController:
    """One `ArmController` per arm plus the arm–arm obstacles between them."""

    def __init__(
        self, models: dict[str, pin.Model], cfg: CafeConfig, parallel: bool | None = None
    ) -> None:
        self.arms = {s: ArmController(models[s], cfg, s) for s in ARMS}
        if parallel is None:
            parallel = cfg.control.parallel_solve
        self.worker = SolveWorker() if parallel else None
        """Runs the first arm's OSQP iterations beside the second arm's build and solve
        (`cafe.control.solve_worker`); None: one after the other on the calling thread."""
        self.other = {"left": "right", "right": "left"}
        self._static = Obstacles.static(cfg)
        # One obstacle set per arm (the other arm's capsules, then the static ones),
        # allocated once; the moving part is refreshed in place every tick.
        self._obstacles = {
            s: Obstacles.join(self.arms[self.other[s]].capsules, self._static) for s in ARMS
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
        if self.worker is not None:
            return self._compute_parallel(states, targets, taus, twists, observed)
        out = {}
        for s, c in self.arms.items():
            obstacles = self._obstacles[s]
            caps = self.arms[self.other[s]].capsules
            n = caps.n
            obstacles.a[:n] = caps.ends[:n]
            obstacles.b[:n] = caps.ends[n:]
            obstacles.va[:n] = caps.ends_vel[:n]
            obstacles.vb[:n] = caps.ends_vel[n:]
            out[s] = c.compute(
                states[s].q,
                states[s].qd,
                targets[s],
                taus[s],
                twist_world_target=None if twists is None else twists.get(s),
                obstacles=obstacles,
                observed=observed[s],
            )
        return out

    def _set_obstacles(self, side: str) -> Obstacles:
        """`side`'s obstacle set with the other arm's capsules as just observed."""
        obstacles = self._obstacles[side]
        caps = self.arms[self.other[side]].capsules
        n = caps.n
        obstacles.a[:n] = caps.ends[:n]
        obstacles.b[:n] = caps.ends[n:]
        obstacles.va[:n] = caps.ends_vel[:n]
        obstacles.vb[:n] = caps.ends_vel[n:]
        return obstacles

    def _compute_parallel(self, states, targets, taus, twists, observed):
        """`compute` with the first arm's iterations on the worker thread."""
        worker = self.worker
        solving = {}
        first = True
        for s, c in self.arms.items():
            solving[s] = c.begin(
                states[s].q,
                states[s].qd,
                targets[s],
                None if twists is None else twists.get(s),
                self._set_obstacles(s),
                observed[s],
            )
            if solving[s]:
                if first:
                    worker.submit(c.solver)
                else:
                    c.solver.run()
            first = False
        first_side = next(iter(self.arms))
        if solving[first_side]:
            worker.wait()
            restore_sigint()
        return {s: c.finish(taus[s]) for s, c in self.arms.items()}

    def close(self) -> None:
        """Stop the solve worker, if any (idempotent)."""
        if self.worker is not None:
            self.worker.close()
            self.worker = None

    def held_back(self, side: str) -> bool:
        """Whether `side`'s collision rows bind this tick (it is held back)."""
        return self.arms[side].held_back

    def min_distance(self) -> float:
        """Smallest surface distance between the arms' capsules this tick [m]."""
        return min(c.distances.min_distance for c in self.arms.values())
