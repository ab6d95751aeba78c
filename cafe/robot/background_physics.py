"""`BackgroundPhysics`: a simulated robot whose physics runs beside the control loop.

On a real Franka the arm moves on its own while the control PC waits for the next tick;
in the simulation the two MuJoCo steps of a 500 Hz tick (100-200 µs on the 2-core AMD VM)
ran inside the tick. This wrapper hands `advance(dt)` to one worker thread and returns at
once: the steps run while the loop publishes, serves datagrams and waits for the next
deadline, and MuJoCo releases the GIL while it integrates (`mj_step` is C), so they do
not hold the loop up. Every other call (`read_state`, `write_command`, the scene message,
the viewer, `stop`) first waits for the steps to finish (`settle()`), so the simulation is
never read or written half-integrated and the physics is the same, step for step, as with
the synchronous backend (a test holds them equal).

Scheduling: the worker is woken right after the command is written, i.e. about 1.5 ms
before the next tick reads the state. When its steps end while the loop spins (holding
the GIL), the interpreter hands it the GIL within the switch interval (`SWITCH_INTERVAL_S`)
to finish. A tick that starts before that (an overrun, or a short slack at 1 kHz) waits
in its state read (`waits` counts these) — or, if the worker has not woken up yet, runs
the steps itself (`stolen`). Waiting for the worker in the slack instead,
before the final busy-wait, was measured and dropped: the loop thread then slept in the
wait and woke late (bench/loop.py, AMD VM, 1 kHz: 18 % missed ticks against 7-10 %
without it, tick lateness p50 242 µs instead of 0.2).
Where the loop thread runs at SCHED_FIFO (`service.realtime`), the worker takes the same
policy one priority below it at the first `advance()`: the loop's ticks still preempt the
physics, and a competing normal process cannot delay the steps the next tick waits for.
"""

from __future__ import annotations

import os
import sys
import threading

import numpy as np

from cafe.robot.hal import RobotCommand, RobotHAL, RobotState
from cafe.robot.mujoco_backend import MujocoRobot

SWITCH_INTERVAL_S = 2e-5
"""The interpreter's GIL switch interval while a `BackgroundPhysics` runs [s]: a worker
whose `mj_step` returned waits at most this long for the GIL a spinning loop holds
(CPython's default, 5 ms, would be longer than a control period). 20 µs, not 100: two
interleaved pairs of 20 s bench/loop.py runs on the idle 2-core AMD VM missed 16 and 1
ticks against 33 and 28 (noisy machine: an A/B in one session, not a constant)."""


class BackgroundPhysics(RobotHAL):
    """`MujocoRobot` with `advance()` on a worker thread; see the module docstring."""

    def __init__(self, robot: MujocoRobot) -> None:
        self.robot = robot
        self.torque_input = robot.torque_input
        self._go = threading.Semaphore(0)
        self._done = threading.Event()
        self._done.set()
        self._dt = 0.0
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._closing = False
        self._switch_interval: float | None = None
        self._loop_policy: tuple[int, int] | None = None
        """(policy, priority) for the worker, read from the loop thread at the first
        `advance()` (after `service.realtime` has been applied)."""
        self._claim = threading.Lock()
        self._pending = False
        """An `advance()` no thread has taken yet (guarded by `_claim`)."""
        self.waits = 0
        """State reads (the start of a tick) that found the steps unfinished: ticks whose
        slack was too short for the worker's wake-up, the steps and the GIL hand-over."""
        self.stolen = 0
        """Of those, the reads that found the steps not even started (the worker not yet
        awake) and ran them on the calling thread instead of waiting for it."""

    # The simulation's own attributes (model, data, ids, cameras, counters): read them
    # only after `settle()`.
    def __getattr__(self, name: str):
        return getattr(self.robot, name)

    # --- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        self.settle()
        self.robot.start()
        if self._thread is None:
            self._closing = False
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
            self._thread = threading.Thread(target=self._work, name="cafe-physics", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self.settle()
        if self._thread is not None:
            self._closing = True
            self._go.release()
            self._thread.join()
            self._thread = None
            if self._switch_interval is not None:
                sys.setswitchinterval(self._switch_interval)
                self._switch_interval = None
        self.robot.stop()

    @property
    def running(self) -> bool:
        return self.robot.running

    # --- HAL hot path ---------------------------------------------------------------
    def settle(self) -> None:
        """Until the last `advance()` has finished; re-raise what it raised. Steps the
        worker has not started yet run here, on the calling thread: waking an idle
        (virtual) CPU took up to ms (AMD VM: p50 62 µs, p99 1.8 ms from `advance()` to the
        worker's first step), longer than the steps themselves (p50 0.2 ms)."""
        with self._claim:
            steal, self._pending = self._pending, False
        if steal:
            try:
                self.robot.advance(self._dt)
            finally:
                self._done.set()
        else:
            self._done.wait()
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def read_state(self) -> RobotState:
        if not self._done.is_set():
            self.waits += 1
            if self._pending:
                self.stolen += 1
        self.settle()
        return self.robot.read_state()

    def write_command(self, command: RobotCommand) -> dict[str, np.ndarray]:
        self.settle()
        return self.robot.write_command(command)

    def advance(self, dt: float) -> None:
        """Start integrating `dt` [s] on the worker and return (synchronously without one,
        i.e. before `start()` or after `stop()`)."""
        self.settle()
        if self._thread is None:
            self.robot.advance(dt)
            return
        if self._loop_policy is None:
            self._loop_policy = _worker_policy()
        self._dt = dt
        self._done.clear()
        with self._claim:
            self._pending = True
        self._go.release()

    def _work(self) -> None:
        robot, go, done = self.robot, self._go, self._done
        applied = False
        while True:
            go.acquire()
            if self._closing:
                return
            if not applied and self._loop_policy is not None:
                applied = True
                policy, priority = self._loop_policy
                try:
                    os.sched_setscheduler(0, policy, os.sched_param(priority))
                except (OSError, AttributeError):
                    pass  # stays at normal priority
            with self._claim:
                take, self._pending = self._pending, False
            if not take:
                continue  # settle() ran these steps itself: the wake-up came too late
            try:
                robot.advance(self._dt)
            except BaseException as exc:  # handed to the loop thread by settle()
                self._error = exc
            done.set()

    # --- what else the service calls on a simulated robot ---------------------------
    def sync_viewer(self) -> None:
        self.settle()
        sync = getattr(self.robot, "sync_viewer", None)
        if sync is not None:
            sync()

    def open_viewer(self) -> bool:
        self.settle()
        return self.robot.open_viewer()


def _worker_policy() -> tuple[int, int]:
    """The calling (loop) thread's SCHED_FIFO one priority lower, else normal (OTHER, 0)."""
    fifo = getattr(os, "SCHED_FIFO", None)
    try:
        policy = os.sched_getscheduler(0)
        if fifo is not None and policy & ~getattr(os, "SCHED_RESET_ON_FORK", 0) == fifo:
            lo = os.sched_get_priority_min(fifo)
            return fifo, max(lo, os.sched_getparam(0).sched_priority - 1)
    except (OSError, AttributeError):
        pass
    return getattr(os, "SCHED_OTHER", 0), 0
