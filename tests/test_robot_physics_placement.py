"""`PlacementChooser` (robot.sim.background: auto): the steps go where the loop's time per
tick was lower, measured in turn; `BackgroundPhysics` keeps the physics exact meanwhile."""

import pytest

from cafe.robot.background_physics import BackgroundPhysics
from cafe.robot.mujoco_backend import MujocoRobot
from cafe.robot.physics_placement import Placement, PlacementChooser
from tests.robot_helpers import assert_same_physics

W, T = Placement.WORKER, Placement.TICK


def drive(chooser, cost, ticks):
    """Feed `ticks` ticks whose loop time is `cost[placement]` [s]; the placements used."""
    used = []
    for _ in range(ticks):
        p = chooser.placement
        used.append(p)
        chooser.observe(cost[p])
    return used


@pytest.mark.parametrize(
    ("name", "cost", "kept"),
    [
        ("tick_cheaper", {W: 1.4e-3, T: 1.0e-3}, T),
        ("worker_cheaper", {W: 0.9e-3, T: 1.1e-3}, W),
        ("within_margin_stays", {W: 1.00e-3, T: 0.97e-3}, W),
    ],
)
def test_first_cycle_keeps_the_cheaper(name, cost, kept):
    """One cycle: `probe` ticks of the worker, `probe` inside the tick, then the cheaper
    one (the other only if cheaper by more than the 5 % margin), held for `hold` ticks."""
    c = PlacementChooser(probe=10, hold=50, clip_s=4e-3)
    used = drive(c, cost, 20)
    assert used == [W] * 10 + [T] * 10
    assert c.cycles == 1 and c.placement is kept
    assert c.switches == (kept is T)
    assert drive(c, cost, 50) == [kept] * 50
    assert c.last_means[W] == pytest.approx(cost[W]) and c.last_means[T] == pytest.approx(cost[T])


def test_follows_the_machine_when_it_changes():
    """Inside the tick wins; later the worker becomes cheaper: the next cycle's probe finds
    it and switches back. Each cycle spends only `probe` ticks on the other placement."""
    c = PlacementChooser(probe=10, hold=100, clip_s=4e-3)
    drive(c, {W: 2e-3, T: 1e-3}, 20)
    assert c.placement is T
    used = drive(c, {W: 0.5e-3, T: 1e-3}, 120)
    assert used[:110] == [T] * 110 and used[110:] == [W] * 10
    assert c.placement is W and c.switches == 2 and c.cycles == 2


def test_first_tick_after_a_switch_and_stalls_do_not_decide():
    """The tick right after a switch pays for it (a read that waits for the worker's last
    steps) and is not counted; a single 30 ms stall counts as `clip_s` only."""
    c = PlacementChooser(probe=10, hold=100, clip_s=4e-3)
    drive(c, {W: 1.0e-3, T: 1.0e-3}, 10)  # the worker's window
    c.observe(50e-3)  # first tick inside the tick: ignored
    drive(c, {W: 1.0e-3, T: 0.8e-3}, 9)
    assert c.placement is T and c.last_means[T] == pytest.approx(0.8e-3)
    # Over the next cycle a stall of 30 ms inside the tick is clipped to 4 ms: mean
    # (9 x 0.8 + 4) / 10 = 1.12 ms > the worker's 1.0 ms → the worker; unclipped it would
    # weigh 3.7 ms.
    drive(c, {W: 1.0e-3, T: 0.8e-3}, 100)  # hold, minus its last window
    c.observe(30e-3)
    drive(c, {W: 1.0e-3, T: 0.8e-3}, 19)
    assert c.last_means[T] == pytest.approx((9 * 0.8e-3 + 4e-3) / 10)
    assert c.placement is W


def test_rejects_empty_windows():
    with pytest.raises(ValueError, match="probe >= 2"):
        PlacementChooser(probe=1, hold=5, clip_s=1e-3)


class _Clock:
    """A clock that makes the loop look cheaper while the steps run inside the tick."""

    def __init__(self, bg):
        self.bg, self.t = bg, 0.0

    def __call__(self):
        inline = self.bg.chooser is not None and self.bg.chooser.placement is Placement.TICK
        self.t += 0.5e-3 if inline else 1.0e-3
        return self.t


def test_adaptive_background_keeps_the_physics_exact(cfg):
    """Auto placement over 300 ticks of seeded random torques, windows of 10 / 40 ticks:
    the steps move between the worker and the tick, and every state read equals the
    synchronous backend's bit for bit."""
    sync = MujocoRobot(cfg)
    bg = BackgroundPhysics(MujocoRobot(cfg), adaptive=True, probe_s=0.02, hold_s=0.08)
    bg._clock = _Clock(bg)
    sync.start()
    bg.start()
    try:
        assert_same_physics(sync, bg, ticks=300, seed=11, grip_period=120)
    finally:
        bg.stop()
        sync.stop()
    assert bg.chooser is not None and bg.chooser.cycles >= 2
    assert bg.inline_ticks > 150 and bg.worker_ticks >= 10
    assert bg.inline_ticks + bg.worker_ticks == 300
    assert "whichever costs the loop less" in bg.describe()
    line = bg.summary_line()
    assert line.startswith(f"physics: {bg.worker_ticks} ticks on the {bg.kind} worker")
    assert f"{bg.inline_ticks} inside the tick" in line and "tick 500 us" in line
