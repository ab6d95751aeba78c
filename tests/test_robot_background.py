"""`BackgroundPhysics`: the simulation's steps on a worker thread, never read half-done."""

import os
import subprocess
import sys

import numpy as np
import pytest

from cafe import ARMS
from cafe.robot import native_physics
from cafe.robot.background_physics import SWITCH_INTERVAL_S, BackgroundPhysics, choose_worker
from cafe.robot.hal import RobotCommand
from cafe.robot.mujoco_backend import BackendError, MujocoRobot
from cafe.robot.scene import SceneSource
from tests.robot_helpers import DT, assert_same_physics

NATIVE = native_physics.unavailable()
WORKERS = [
    pytest.param("python", id="python"),
    pytest.param(
        "native",
        id="native",
        marks=pytest.mark.skipif(NATIVE is not None, reason=f"native worker: {NATIVE}"),
    ),
]


@pytest.fixture(params=WORKERS)
def worker(request):
    return request.param


@pytest.fixture
def pair(cfg, worker):
    """A synchronous robot and a background one (each worker kind), both started at home."""
    sync, bg = MujocoRobot(cfg), BackgroundPhysics(MujocoRobot(cfg), worker)
    assert bg.kind == worker
    sync.start()
    bg.start()
    yield sync, bg
    bg.stop()
    sync.stop()


def test_same_physics_step_for_step(pair):
    """Seeded random torques around gravity-free zero, 300 ticks: every state read through
    the worker equals the synchronous backend's bit for bit."""
    sync, bg = pair
    assert_same_physics(sync, bg, ticks=300, seed=7, grip_period=100)
    assert bg.read_state().t == pytest.approx(300 * DT)


class _Asleep:
    """A wake-up that does not reach the worker (an idle vCPU that is slow to wake): the
    stepper's submit without its wake-up call. The native worker is stopped first: one
    that merely is not woken may still be starting, or re-reading its word, and take the
    job (a race seen once in a fresh clone's suite); a stopped one cannot."""

    def __init__(self, stepper):
        self.stepper = stepper

    def __call__(self, n):
        st = self.stepper
        if st.kind == "python":
            st._n = n
            st._done.clear()
            with st._claim:
                st._pending = True
        else:
            st.stop()
            st._st[1] = n
            st._st[0] = native_physics.PENDING  # no worker to take it


def test_steps_the_worker_has_not_started_run_in_the_read(pair):
    """If the worker is not awake when the next tick reads the state, the read runs the
    steps itself (`stolen`), with the same physics; a wake-up that comes later finds
    nothing to do, so no step ever runs twice."""
    sync, bg = pair
    stepper = bg._stepper
    cmd = RobotCommand()
    for s in ARMS:
        cmd.arms[s].tau[:] = 1.0
    for robot in (sync, bg):
        robot.read_state()
        robot.write_command(cmd)
    real_submit = stepper.submit
    stepper.submit = _Asleep(stepper)
    bg.advance(DT)
    sync.advance(DT)
    st = bg.read_state()
    assert bg.stolen == 1 and bg.waits == 1
    np.testing.assert_array_equal(st.arms["left"].q, sync.read_state().arms["left"].q)
    stepper.submit = real_submit
    if stepper.kind == "python":
        stepper._go.release()  # the late wake-up of the first advance: nothing is pending
    else:
        stepper.start()  # the worker wakes at last and finds nothing pending
    bg.advance(DT)  # a normal one: exactly one more step, by the worker or the read
    sync.advance(DT)
    assert bg.read_state().t == pytest.approx(2 * DT)
    np.testing.assert_array_equal(bg.data.qpos, sync.data.qpos)


def test_scene_message_waits_for_the_steps(pair):
    """A scene message right after a long advance (500 steps) shows the state after all of
    them: the source settles the worker before it reads `qpos`."""
    sync, bg = pair
    source = SceneSource.from_hal(bg)
    bg.advance(0.5)
    msg = source.message(0, 0.0)
    sync.advance(0.5)
    assert msg["sim_t"] == pytest.approx(0.5)
    np.testing.assert_array_equal(msg["qpos"], sync.data.qpos)


def test_an_error_in_the_worker_reaches_the_loop(cfg):
    robot = MujocoRobot(cfg)
    bg = BackgroundPhysics(robot, "python")
    bg.start()
    try:

        def broken(n):
            raise FloatingPointError("simulation diverged")

        robot.integrate = broken
        bg.advance(DT)
        with pytest.raises(FloatingPointError, match="diverged"):
            bg.read_state()
        bg.read_state()  # raised once, then the backend is usable again
    finally:
        bg.stop()


def test_stop_ends_the_worker_and_restores_the_switch_interval(cfg, worker):
    """The Python worker lowers the switch interval while it runs (it needs the GIL to
    report); the native one leaves it alone. Both end their thread at stop()."""
    before = sys.getswitchinterval()
    bg = BackgroundPhysics(MujocoRobot(cfg), worker)
    bg.start()
    lowered = min(before, SWITCH_INTERVAL_S) if worker == "python" else before
    assert sys.getswitchinterval() == pytest.approx(lowered)
    thread = bg._stepper._thread
    assert thread is not None and thread.is_alive()
    bg.advance(DT)
    bg.stop()
    assert not thread.is_alive()
    assert sys.getswitchinterval() == pytest.approx(before)
    t = bg.read_state().t
    bg.advance(DT)  # stopped: time no longer advances, as for the plain backend
    assert bg.read_state().t == t


def test_worker_choice(monkeypatch):
    """auto: native where it can run, else Python with the reason; an explicit native
    that cannot run, or an unknown name, is a one-line error naming the key."""
    assert choose_worker("python") == ("python", None)
    assert choose_worker("auto") == (("native", None) if NATIVE is None else ("python", NATIVE))
    monkeypatch.setattr(
        "cafe.robot.background_physics.native_unavailable", lambda: "numba is not installed"
    )
    assert choose_worker("auto") == ("python", "numba is not installed")
    with pytest.raises(BackendError, match=r"robot\.sim\.worker: native cannot run here"):
        choose_worker("native")
    with pytest.raises(BackendError, match=r"expected one of \['auto', 'native', 'python'\]"):
        choose_worker("fast")


@pytest.mark.skipif(NATIVE is not None, reason=f"native worker: {NATIVE}")
def test_native_stepper_matches_mj_step_under_reclaims(cfg):
    """The native worker's steps equal `mujoco.mj_step(model, data, n)` bit for bit over
    seeded random controls, while every third job is taken back by the caller (reclaim)
    whenever the worker has not started it: each step runs exactly once."""
    import mujoco

    a, b = MujocoRobot(cfg), MujocoRobot(cfg)
    stepper = native_physics.NativeStepper(a.model, a.data)
    stepper.start()
    rng = np.random.default_rng(3)
    reclaimed = 0
    try:
        for k in range(300):
            u = rng.normal(0.0, 1.0, a.model.nu)
            a.data.ctrl[:] = u
            b.data.ctrl[:] = u
            n = 1 + k % 3
            stepper.submit(n)
            mujoco.mj_step(b.model, b.data, n)
            if k % 3 == 0:
                m = stepper.reclaim()
                assert m in (0, n)
                if m:
                    reclaimed += 1
                    mujoco.mj_step(a.model, a.data, m)
            stepper.wait()
            assert not stepper.busy()
            np.testing.assert_array_equal(a.data.qpos, b.data.qpos)
            np.testing.assert_array_equal(a.data.qvel, b.data.qvel)
    finally:
        stepper.stop()
    assert stepper.jobs_done + reclaimed == 300
    with pytest.raises(RuntimeError, match="while a job is in progress"):
        stepper._st[0] = native_physics.RUNNING
        stepper.submit(1)


FIFO_PROBE = """
import os, sys
from cafe.config import load_config
from cafe.robot.background_physics import BackgroundPhysics
from cafe.robot.mujoco_backend import MujocoRobot
bg = BackgroundPhysics(MujocoRobot(load_config(None)), sys.argv[1])
bg.start()
try:
    os.sched_setscheduler(0, os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(30))
except PermissionError:
    print("not-permitted"); sys.exit(0)
bg.advance(0.002)  # reads the loop's policy and gives it to the worker
bg.settle()  # may run the steps itself if the worker is not awake yet (`stolen`)
tid = bg.worker_native_id
# advance() has set the worker's policy already; the loop only guards against a policy
# that lands later (a bound against hanging, not a speed limit: never applied fails).
import time
give_up = time.monotonic() + 60.0
while (os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK) != os.SCHED_FIFO:
    if time.monotonic() > give_up:
        break
    time.sleep(0.001)
os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
print(os.sched_getscheduler(tid) & ~os.SCHED_RESET_ON_FORK, os.sched_getparam(tid).sched_priority)
bg.stop()
"""


@pytest.mark.skipif(not hasattr(os, "SCHED_FIFO"), reason="Linux scheduling policies")
def test_worker_follows_a_realtime_loop_one_priority_below(worker):
    out = subprocess.run(
        [sys.executable, "-c", FIFO_PROBE, worker], capture_output=True, text=True, check=True
    ).stdout.split()
    if out == ["not-permitted"]:
        pytest.skip("SCHED_FIFO not permitted here")
    assert [int(v) for v in out] == [os.SCHED_FIFO, 29]
