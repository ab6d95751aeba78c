"""A wake-up at an absolute time with microsecond precision, for the control task.

asyncio timers sit on the event loop's own timer queue, which libuv (uvloop) keeps in
milliseconds: `asyncio.sleep` can wake up to ~1 ms late, so the control task used to wake
1.5 ms early and yield-spin to its deadline — the service burnt a whole core doing
nothing. On Linux a `timerfd` armed at an absolute CLOCK_MONOTONIC time (the clock
`time.perf_counter` reads there) is a file descriptor that becomes readable at that time
(hrtimer precision, tens of µs wake-up latency); the event loop watches it like a socket,
so everything else keeps running while the task waits. `DeadlineTimer.open()` returns
None where there is no timerfd (other systems, a seccomp filter): the caller falls back to
asyncio's timers.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import os
import sys
import time

_CLOCK_MONOTONIC = 1
_TFD_NONBLOCK = os.O_NONBLOCK
_TFD_CLOEXEC = os.O_CLOEXEC
_TFD_TIMER_ABSTIME = 1


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


def _libc():
    return ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)


def _timerfd() -> int | None:
    """A new non-blocking timerfd on CLOCK_MONOTONIC, or None (not Linux, perf_counter on
    another clock, no timerfd_create)."""
    if not sys.platform.startswith("linux"):
        return None
    if time.get_clock_info("perf_counter").implementation != "clock_gettime(CLOCK_MONOTONIC)":
        return None
    try:
        fd = _libc().timerfd_create(_CLOCK_MONOTONIC, _TFD_NONBLOCK | _TFD_CLOEXEC)
    except (OSError, AttributeError):
        return None
    return None if fd < 0 else int(fd)


class DeadlineTimer:
    """One timerfd registered with the running event loop; `await sleep_until(t)`."""

    def __init__(self, libc, fd: int, loop: asyncio.AbstractEventLoop) -> None:
        self._libc = libc
        self.fd = fd
        self._loop = loop
        self._spec = _Itimerspec()
        self._waiter: asyncio.Future | None = None
        loop.add_reader(fd, self._fired)

    @staticmethod
    def open_possible() -> bool:
        """Whether `open()` can succeed here (a probe timerfd is created and closed)."""
        fd = _timerfd()
        if fd is None:
            return False
        os.close(fd)
        return True

    @classmethod
    def open(cls) -> DeadlineTimer | None:
        """A timer on the running loop, or None where timerfd (or the clock) is missing."""
        fd = _timerfd()
        if fd is None:
            return None
        try:
            return cls(_libc(), fd, asyncio.get_running_loop())
        except Exception:
            os.close(fd)
            raise

    def _fired(self) -> None:
        try:
            os.read(self.fd, 8)  # the expiration count; clears readability
        except BlockingIOError:
            return
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    async def sleep_until(self, t: float) -> None:
        """Return at (or, by the wake-up latency, just after) `time.perf_counter()` = t [s];
        at once if t has passed."""
        sec = int(t)
        nsec = int((t - sec) * 1e9)
        if sec <= 0 and nsec <= 0:
            return
        spec = self._spec
        spec.it_value.tv_sec = sec
        spec.it_value.tv_nsec = nsec
        waiter = self._loop.create_future()
        self._waiter = waiter
        if self._libc.timerfd_settime(self.fd, _TFD_TIMER_ABSTIME, ctypes.byref(spec), None):
            self._waiter = None
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")
        try:
            await waiter
        finally:
            self._waiter = None

    def close(self) -> None:
        try:
            self._loop.remove_reader(self.fd)
        finally:
            os.close(self.fd)
