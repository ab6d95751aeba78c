"""`SolveWorker`: one thread that runs OSQP's iterations of one arm while the loop thread
builds the other arm's QP (`BimanualController`, `control.parallel_solve`).

OSQP releases the GIL for its iterations (`QPSolver.run`) but not for the value update
(`QPSolver.push`), and the model terms and QP build are numpy/numba/pinocchio calls that
hold it: so the only work two threads can do at once is one arm's iterations beside the
other arm's build, update and iterations. That is where the tick's tail is (a p99 tick is
50-80 iterations of one arm), and it is what this thread overlaps.

OSQP's SIGINT listener is process-wide and not re-entrant (a static saved handler): two
solves at once can leave OSQP's handler installed after both ended. `restore_sigint()`
puts Python's handler back after every parallel tick (main thread only).
"""

from __future__ import annotations

import signal
import threading

from cafe.control.solver import QPSolver


class SolveWorker:
    """A daemon thread that runs `solver.run()` for whoever `submit()`s one."""

    def __init__(self) -> None:
        self._go = threading.Semaphore(0)
        self._done = threading.Event()
        self._done.set()
        self._solver: QPSolver | None = None
        self._error: BaseException | None = None
        self._closing = False
        self._thread = threading.Thread(target=self._work, name="cafe-solve", daemon=True)
        self._thread.start()

    def submit(self, solver: QPSolver) -> None:
        """Start `solver.run()` on the worker (its values already pushed)."""
        self._done.wait()  # at most one solve in flight
        self._solver = solver
        self._done.clear()
        self._go.release()

    def wait(self) -> None:
        """Until the submitted solve has ended; re-raises what it raised."""
        self._done.wait()
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def close(self) -> None:
        self._done.wait()
        self._closing = True
        self._go.release()
        self._thread.join()

    def _work(self) -> None:
        while True:
            self._go.acquire()
            if self._closing:
                return
            try:
                self._solver.run()
            except BaseException as exc:  # handed to the caller by wait()
                self._error = exc
            self._done.set()


def restore_sigint() -> None:
    """Re-install Python's SIGINT handler at the C level, where it was set from Python and
    this is the main thread (elsewhere nothing to do: signals are the main thread's)."""
    if threading.current_thread() is not threading.main_thread():
        return
    handler = signal.getsignal(signal.SIGINT)
    if handler is not None:
        signal.signal(signal.SIGINT, handler)
