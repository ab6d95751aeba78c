"""`NativeStepper`: MuJoCo's steps on a worker thread that never takes the GIL.

The Python worker of `BackgroundPhysics` needs the GIL twice per tick, once when it wakes
(to take the job) and once when `mj_step` returns (to report it done), and the loop thread
holds the GIL nearly all the time (computing, serving the slack, spinning before the
deadline). So every tick paid a forced hand-over on the loop's time: the interpreter's
switch interval, then a wake-up of each thread on the other CPU. On the 2-core AMD VM a
250 µs stretch of Python work on the loop thread right after it woke the worker took
+60–110 µs at p50 and +250–600 µs at p99 with the Python worker, about +0 / +80–100 µs
with this one (docs/robot.md, "A worker without the GIL").

Here the worker is one numba function compiled with `nogil=True`: it sleeps on a futex in
a small shared int32 array, calls libmujoco's own `mj_step` through ctypes (the library
the `mujoco` package has loaded, on the `mjModel`/`mjData` behind the Python objects) and
reports through the same array; no Python object is touched between `start()` and
`stop()`. Taking a job is one compare-and-swap, so either the worker or the loop thread
(`reclaim`, when the worker has not woken up in time) runs it, never both. The physics is
the same, step for step, as `mujoco.mj_step(model, data, n)` (a test holds them equal).

Where it cannot run (not Linux on x86-64 or aarch64, numba missing or `CAFE_NUMBA=0`, a
`mujoco` without its shared library or the objects' `_address`), `unavailable()` says why
and `BackgroundPhysics` keeps its Python worker. MuJoCo errors inside a native step have
no Python handler to raise through: libmujoco's default handler prints them and ends the
process (warnings print, as through the bindings). cafe's fixed model reaches `mju_error`
only if its arena overflows.
"""

from __future__ import annotations

import ctypes
import functools
import glob
import os
import platform
import sys
import threading
from types import SimpleNamespace

import mujoco
import numpy as np

IDLE, PENDING, RUNNING, STOP = 0, 1, 2, 3
"""Values of the state word `st[0]`: no job / a job nobody has taken / the worker runs it /
the worker must end."""

_SYS_FUTEX = {"x86_64": 202, "aarch64": 98}
"""futex(2)'s system call number (Linux)."""
_FUTEX_WAIT_PRIVATE = 128
_FUTEX_WAKE_PRIVATE = 129
_WAKE_ALL = 1 << 30

SPIN_READS = 4096
"""How many times a waiting loop thread re-reads the state word before it sleeps on the
futex (~50-100 µs): the steps it waits for usually end sooner than an idle vCPU wakes."""


def _library() -> str | None:
    """Path of the libmujoco the `mujoco` package ships (and has loaded), if found."""
    here = os.path.dirname(mujoco.__file__)
    names = sorted(glob.glob(os.path.join(here, f"libmujoco.so.{mujoco.__version__}")))
    names += sorted(glob.glob(os.path.join(here, "libmujoco.so*")))
    return names[0] if names else None


@functools.cache
def unavailable() -> str | None:
    """Why the native worker cannot run here, or None when it can."""
    if not sys.platform.startswith("linux"):
        return f"futex needs Linux, not {sys.platform}"
    if platform.machine() not in _SYS_FUTEX:
        return f"no futex system call number for {platform.machine()}"
    if os.environ.get("CAFE_NUMBA", "1") == "0":
        return "CAFE_NUMBA=0"
    try:
        import numba  # noqa: F401, PLC0415
    except ImportError:
        return "numba is not installed"
    if _library() is None:
        return "the mujoco package has no libmujoco.so"
    if not hasattr(mujoco.MjData, "_address"):
        return "this mujoco's MjModel/MjData have no _address"
    try:
        _kernels()
    except Exception as exc:  # noqa: BLE001 - any failure means: use the Python worker
        return f"compiling the native worker failed: {exc}"
    return None


@functools.cache
def _kernels() -> SimpleNamespace:
    """Compile the worker's numba functions (once per process, ~1 s: they call ctypes
    function pointers, which numba cannot cache on disk)."""
    from numba import njit, types  # noqa: PLC0415
    from numba.core import cgutils  # noqa: PLC0415
    from numba.extending import intrinsic  # noqa: PLC0415

    lib = ctypes.CDLL(_library())
    mj_step = lib.mj_step
    # Pointer-sized integers: passed in the same registers as the C pointers.
    mj_step.argtypes = [ctypes.c_size_t, ctypes.c_size_t]
    mj_step.restype = None
    syscall = ctypes.CDLL(None).syscall
    syscall.argtypes = [ctypes.c_long] * 6
    syscall.restype = ctypes.c_long
    nr = _SYS_FUTEX[platform.machine()]
    wait_op, wake_op = _FUTEX_WAIT_PRIVATE, _FUTEX_WAKE_PRIVATE

    @intrinsic
    def cas(typingctx, arr, idx, expected, new):
        """Atomic compare-and-swap of `arr[idx]` (sequentially consistent); the old value."""
        sig = types.int32(arr, types.intp, types.int32, types.int32)

        def codegen(context, builder, signature, args):
            aryty = signature.args[0]
            ary = context.make_array(aryty)(context, builder, args[0])
            ptr = cgutils.get_item_pointer(context, builder, aryty, ary, [args[1]])
            res = builder.cmpxchg(ptr, args[2], args[3], "seq_cst", "seq_cst")
            return builder.extract_value(res, 0)

        return sig, codegen

    @njit(nogil=True)
    def load(st):
        # An atomic read with a full barrier: a swap that never matches (no value is -1).
        return cas(st, 0, -1, -1)

    @njit(nogil=True)
    def work(st, m, d):
        addr = st.ctypes.data
        while True:
            s = load(st)
            if s == STOP:
                return
            if s == PENDING:
                if cas(st, 0, PENDING, RUNNING) == PENDING:
                    for _ in range(st[1]):
                        mj_step(m, d)
                    st[2] += 1
                    cas(st, 0, RUNNING, IDLE)  # publishes the steps' writes (barrier)
                    syscall(nr, addr, wake_op, _WAKE_ALL, 0, 0)
                continue
            # Sleep while the word still holds `s` (the kernel checks it atomically).
            syscall(nr, addr, wait_op, s, 0, 0)

    @njit(nogil=True)
    def wait_idle(st, spins):
        addr = st.ctypes.data
        k = 0
        while True:
            s = load(st)
            if s == IDLE or s == STOP:
                return
            k += 1
            if k > spins:
                syscall(nr, addr, wait_op, s, 0, 0)

    @njit
    def submit(st, n):
        st[1] = n
        old = cas(st, 0, IDLE, PENDING)
        syscall(nr, st.ctypes.data, wake_op, 1, 0, 0)
        return old

    @njit
    def reclaim(st):
        if cas(st, 0, PENDING, IDLE) == PENDING:
            return st[1]
        return 0

    @njit
    def finish(st):
        old = cas(st, 0, IDLE, STOP)
        syscall(nr, st.ctypes.data, wake_op, _WAKE_ALL, 0, 0)
        return old

    # Compile every function now, with the argument types of the hot path.
    st = np.array([STOP, 0, 0, 0], dtype=np.int32)
    work(st, 0, 0)  # STOP: returns before any step
    wait_idle(st, 0)
    st[0] = IDLE
    submit(st, 1)
    reclaim(st)
    finish(st)
    return SimpleNamespace(
        load=load, work=work, wait_idle=wait_idle, submit=submit, reclaim=reclaim, finish=finish
    )


class NativeStepper:
    """Runs `n` MuJoCo steps of (`model`, `data`) on a thread without the GIL.

    The caller (one thread: the control loop) keeps this protocol: `submit(n)` only when
    `busy()` is false; `reclaim()` takes a submitted job back if the worker has not taken
    it yet (the caller then runs those steps itself); `wait()` until the job is done.
    """

    kind = "native"

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        why = unavailable()
        if why is not None:
            raise RuntimeError(f"the native physics worker cannot run here: {why}")
        self._k = _kernels()
        self._model, self._data = model, data  # alive while the worker holds their pointers
        self._st = np.array([IDLE, 0, 0, 0], dtype=np.int32)
        self._thread: threading.Thread | None = None

    @property
    def jobs_done(self) -> int:
        """Jobs the worker itself has run."""
        return int(self._st[2])

    @property
    def native_id(self) -> int | None:
        """The worker thread's kernel id (None before `start()`)."""
        return None if self._thread is None else self._thread.native_id

    def start(self) -> None:
        st = self._st
        st[0] = IDLE
        self._thread = threading.Thread(
            target=self._k.work,
            args=(st, self._model._address, self._data._address),
            name="cafe-physics",
            daemon=True,
        )
        self._thread.start()

    def stop(self) -> None:
        """End the worker (call when not busy); joins its thread."""
        if self._thread is None:
            return
        self._k.finish(self._st)
        self._thread.join()
        self._thread = None

    def submit(self, n: int) -> None:
        if self._k.submit(self._st, n) != IDLE:
            raise RuntimeError("NativeStepper.submit() while a job is in progress")

    def busy(self) -> bool:
        """A job submitted and not finished yet."""
        return self._k.load(self._st) in (PENDING, RUNNING)

    def reclaim(self) -> int:
        """Take back a job the worker has not started: its step count (0: none)."""
        return int(self._k.reclaim(self._st))

    def wait(self) -> None:
        """Until the worker has finished its job (releases the GIL meanwhile)."""
        self._k.wait_idle(self._st, SPIN_READS)

    def take_error(self) -> BaseException | None:
        return None  # a native step cannot raise (see the module docstring)
