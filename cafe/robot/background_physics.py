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

Two workers (`robot.sim.worker`): by default a native one (`cafe.robot.native_physics`:
numba code that calls libmujoco without ever taking the GIL, so the loop thread never
hands the GIL over for the physics), else a Python thread (`PythonStepper`), which needs
the GIL to wake and to report: the interpreter hands it over within the switch interval
(`SWITCH_INTERVAL_S`, set while it runs), on the loop's time. The worker is woken right
after the command is written, i.e. about 1.5 ms before the next tick reads the state. A
tick that starts before the steps end (an overrun, or a short slack at 1 kHz) waits in its
state read (`waits` counts these) — or, if the worker has not woken up yet, runs the steps
itself (`stolen`). With `adaptive` (`robot.sim.background: auto`), a `PlacementChooser`
moves the steps between the worker and the tick, whichever it measures cheaper for the
loop (on a VM whose vCPUs the host time-shares, waking the worker costs the loop more than
the steps). Waiting for the worker in the slack instead,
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
import time
from collections.abc import Callable

import numpy as np

from cafe.robot.hal import RobotCommand, RobotHAL, RobotState
from cafe.robot.mujoco_backend import BackendError, MujocoRobot
from cafe.robot.native_physics import NativeStepper
from cafe.robot.native_physics import unavailable as native_unavailable
from cafe.robot.physics_placement import Placement, PlacementChooser

SWITCH_INTERVAL_S = 2e-5
"""The interpreter's GIL switch interval while a `BackgroundPhysics` runs [s]: a worker
whose `mj_step` returned waits at most this long for the GIL a spinning loop holds
(CPython's default, 5 ms, would be longer than a control period). 20 µs, not 100: two
interleaved pairs of 20 s bench/loop.py runs on the idle 2-core AMD VM missed 16 and 1
ticks against 33 and 28 (noisy machine: an A/B in one session, not a constant)."""


WORKERS = ("auto", "native", "python")
"""`robot.sim.worker`: the native worker where it can run (else Python), or either one."""


class PythonStepper:
    """The steps on a Python thread (`robot.integrate(n)`; MuJoCo releases the GIL while
    it integrates, the thread needs it to wake and to report). Same protocol as
    `NativeStepper`; an exception in the steps is handed to the loop by `take_error()`."""

    kind = "python"

    def __init__(self, robot: MujocoRobot) -> None:
        self.robot = robot
        self._go = threading.Semaphore(0)
        self._done = threading.Event()
        self._done.set()
        self._n = 0
        self._claim = threading.Lock()
        self._pending = False
        """A job no thread has taken yet (guarded by `_claim`)."""
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._closing = False
        self._switch_interval: float | None = None

    @property
    def native_id(self) -> int | None:
        return None if self._thread is None else self._thread.native_id

    def start(self) -> None:
        self._closing = False
        self._switch_interval = sys.getswitchinterval()
        sys.setswitchinterval(min(self._switch_interval, SWITCH_INTERVAL_S))
        self._thread = threading.Thread(target=self._work, name="cafe-physics", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        if self._thread is None:
            return
        self._closing = True
        self._go.release()
        self._thread.join()
        self._thread = None
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None

    def submit(self, n: int) -> None:
        self._n = n
        self._done.clear()
        with self._claim:
            self._pending = True
        self._go.release()

    def busy(self) -> bool:
        return not self._done.is_set()

    def reclaim(self) -> int:
        with self._claim:
            take, self._pending = self._pending, False
        if not take:
            return 0
        self._done.set()
        return self._n

    def wait(self) -> None:
        self._done.wait()

    def take_error(self) -> BaseException | None:
        err, self._error = self._error, None
        return err

    def _work(self) -> None:
        go, done = self._go, self._done
        while True:
            go.acquire()
            if self._closing:
                return
            with self._claim:
                take, self._pending = self._pending, False
            if not take:
                continue  # reclaim() took these steps back: the wake-up came too late
            try:
                self.robot.integrate(self._n)
            except BaseException as exc:  # handed to the loop thread by settle()
                self._error = exc
            done.set()


def choose_worker(worker: str = "auto") -> tuple[str, str | None]:
    """("native" | "python", why the native worker cannot run or None) for
    `robot.sim.worker`; an explicit "native" that cannot run raises `BackendError`."""
    if worker not in WORKERS:
        raise BackendError(f"robot.sim.worker: expected one of {list(WORKERS)}, got {worker!r}")
    if worker == "python":
        return "python", None
    why = native_unavailable()
    if why is None:
        return "native", None
    if worker == "native":
        raise BackendError(f"robot.sim.worker: native cannot run here ({why}); use auto or python")
    return "python", why


class BackgroundPhysics(RobotHAL):
    """`MujocoRobot` with `advance()` on a worker thread; see the module docstring.

    `worker`: "native" (`NativeStepper`, no GIL), "python" (`PythonStepper`) or "auto"
    (native where it can run); `kind` says which one runs, `native_unavailable` why not.
    `adaptive` (`robot.sim.background: auto`): each tick's steps run on the worker or
    inside the tick, whichever a `PlacementChooser` measures cheaper for the loop
    (`probe_s` of each every `hold_s`; `clock` [s] times the loop from the state read to
    the end of `advance()`).
    """

    def __init__(
        self,
        robot: MujocoRobot,
        worker: str = "auto",
        adaptive: bool = False,
        probe_s: float = 0.5,
        hold_s: float = 10.0,
        clock: Callable[[], float] = time.perf_counter,
    ) -> None:
        self.robot = robot
        self.torque_input = robot.torque_input
        self.kind, self.native_unavailable = choose_worker(worker)
        self._stepper: NativeStepper | PythonStepper | None = None
        self._policy_applied = False
        self.adaptive = bool(adaptive)
        self._probe_s, self._hold_s = float(probe_s), float(hold_s)
        self._clock = clock
        self.chooser: PlacementChooser | None = None
        """Where the steps go (`adaptive`), set up at the first `advance()` (it needs the
        period); None otherwise."""
        self._t_read: float | None = None
        self.worker_ticks = 0
        """Ticks whose steps were handed to the worker."""
        self.inline_ticks = 0
        """Ticks whose steps ran inside the tick (`adaptive`)."""
        self.waits = 0
        """State reads (the start of a tick) that found the steps unfinished: ticks whose
        slack was too short for the worker's wake-up and the steps."""
        self.stolen = 0
        """Of those, the reads that found the steps not even started (the worker not yet
        awake) and ran them on the calling thread instead of waiting for it."""

    # The simulation's own attributes (model, data, ids, cameras, counters): read them
    # only after `settle()`.
    def __getattr__(self, name: str):
        return getattr(self.robot, name)

    def describe(self) -> str:
        """Which worker runs the steps, in words (the start-up banner, bench/loop.py)."""
        if self.kind == "native":
            worker = "native worker thread (no GIL)"
        else:
            why = f" (native: {self.native_unavailable})" if self.native_unavailable else ""
            worker = f"Python worker thread{why}"
        if not self.adaptive:
            return f"beside the loop on a {worker}"
        return (
            f"on a {worker} or inside the tick, whichever costs the loop less (both "
            f"measured every {self._hold_s:g} s)"
        )

    def summary_line(self) -> str:
        """Where the steps ran, for the exit line of `cafe serve`."""
        line = (
            f"physics: {self.worker_ticks} ticks on the {self.kind} worker ({self.waits} "
            f"waited for it, {self.stolen} ran the steps themselves)"
        )
        c = self.chooser
        if c is None:
            return line
        change = "change" if c.switches == 1 else "changes"
        line += f", {self.inline_ticks} inside the tick, {c.switches} {change} of placement"
        if c.last_means:
            means = ", ".join(f"{p.value} {m * 1e6:.0f} us" for p, m in c.last_means.items())
            line += f"; loop time per tick in the last cycle: {means}"
        return line

    @property
    def worker_native_id(self) -> int | None:
        """The worker thread's kernel id while it runs."""
        return None if self._stepper is None else self._stepper.native_id

    # --- lifecycle ------------------------------------------------------------------
    def start(self) -> None:
        self.settle()
        self.robot.start()
        if self._stepper is None:
            robot = self.robot
            if self.kind == "native":
                self._stepper = NativeStepper(robot.model, robot.data)
            else:
                self._stepper = PythonStepper(robot)
            self._policy_applied = False
            self._stepper.start()

    def stop(self) -> None:
        self.settle()
        if self._stepper is not None:
            self._stepper.stop()
            self._stepper = None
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
        self._settle()

    def _settle(self) -> tuple[bool, bool]:
        """`settle()`; returns (the steps were unfinished, they ran on this thread)."""
        stepper = self._stepper
        if stepper is None:
            return False, False
        busy = stepper.busy()
        stole = False
        if busy:
            n = stepper.reclaim()
            if n:
                stole = True
                self.robot.integrate(n)
            else:
                stepper.wait()
        err = stepper.take_error()
        if err is not None:
            raise err
        return busy, stole

    def read_state(self) -> RobotState:
        if self.adaptive:
            self._t_read = self._clock()
        busy, stole = self._settle()
        if busy:
            self.waits += 1
            self.stolen += stole
        return self.robot.read_state()

    def write_command(self, command: RobotCommand) -> dict[str, np.ndarray]:
        self.settle()
        return self.robot.write_command(command)

    def advance(self, dt: float) -> None:
        """Start integrating `dt` [s] on the worker and return (synchronously without one,
        i.e. before `start()` or after `stop()`). The finger ramp runs here."""
        self.settle()
        n = self.robot.begin_advance(dt)
        if not n:
            return
        stepper = self._stepper
        if stepper is None:
            self.robot.integrate(n)
            return
        chooser = self.chooser
        if chooser is None and self.adaptive:
            chooser = self.chooser = _chooser(dt, self._probe_s, self._hold_s)
        if chooser is not None and chooser.placement is Placement.TICK:
            self.robot.integrate(n)
            self.inline_ticks += 1
        else:
            if not self._policy_applied:
                self._policy_applied = True
                _apply_policy(stepper.native_id, *_worker_policy())
            stepper.submit(n)
            self.worker_ticks += 1
        if chooser is not None and self._t_read is not None:
            chooser.observe(self._clock() - self._t_read)
            self._t_read = None

    # --- what else the service calls on a simulated robot ---------------------------
    def sync_viewer(self) -> None:
        self.settle()
        sync = getattr(self.robot, "sync_viewer", None)
        if sync is not None:
            sync()

    def open_viewer(self) -> bool:
        self.settle()
        return self.robot.open_viewer()


def _chooser(period_s: float, probe_s: float, hold_s: float) -> PlacementChooser:
    """A chooser whose windows last `probe_s` / `hold_s` [s] at this control period."""
    return PlacementChooser(
        probe=max(2, round(probe_s / period_s)),
        hold=max(1, round(hold_s / period_s)),
        clip_s=2.0 * period_s,
    )


def _apply_policy(tid: int | None, policy: int, priority: int) -> None:
    """Give the worker thread `tid` the scheduling (policy, priority), where permitted."""
    if tid is None or policy == getattr(os, "SCHED_OTHER", 0):
        return  # a new thread already runs at normal priority
    try:
        os.sched_setscheduler(tid, policy, os.sched_param(priority))
    except (OSError, AttributeError):
        pass  # stays at normal priority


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
