"""A child process of `cafe serve` — the perception process, the demo operator — started
beside the service and stopped in order (`ChildProcess`).

Children stay in the service's session on purpose: with the kernel's autogroup
scheduling, a new session would be a new scheduling group whose CPU share ignores `nice`.
A Ctrl-C in the terminal therefore reaches them too; they ignore SIGINT (they are started
with `--parent-pid`) and the service stops them during its shutdown: SIGTERM, up to
`STOP_TIMEOUT` seconds, then SIGKILL. Each also exits by itself when the service dies (it
watches `os.getppid()`).

Ordered start-up: each child gets the write end of a pipe (`--ready-fd N`) and writes one
byte to it (`signal_ready`) once its own start-up is over — imports, the renderer, the web
server, the sockets. `cafe serve` waits for all of them (`wait_all_ready`, at most
`READY_TIMEOUT`) before its control loop's first tick: their start-up costs seconds of CPU
on both cores, and while the loop ran beside it the 2-core VM missed ~25 ticks in the
first two seconds of every `cafe serve --demo` (docs/benchmarks.md, "twelfth pass"). A
child that exits first, or does not answer in time, does not hold the loop back.
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess

STOP_TIMEOUT = 1.5
"""Seconds a stopping child gets before it is killed [s]."""
READY_TIMEOUT = 30.0
"""How long `cafe serve` waits for its children's start-up before its first tick [s]."""


def signal_ready(fd: int | None) -> None:
    """In a child: say "started up" on the `--ready-fd` pipe (None: not started by the
    service). Never raises: a service that is gone or stopped listening changes nothing."""
    if fd is None:
        return
    try:
        os.write(fd, b"r")
        os.close(fd)
    except OSError:
        pass


async def wait_all_ready(
    children: list[ChildProcess],
    timeout: float | None = READY_TIMEOUT,
    stop: asyncio.Event | None = None,
) -> list[ChildProcess]:
    """Wait until every child has signalled its start-up or exited, `timeout` [s] passed
    (None: no limit) or `stop` is set; returns the children still starting up then."""
    waits = {asyncio.ensure_future(c.wait_ready()): c for c in children}
    if not waits:
        return []
    others = [] if stop is None else [asyncio.ensure_future(stop.wait())]
    pending = set(waits)
    try:
        async with asyncio.timeout(timeout):
            while pending and not (stop is not None and stop.is_set()):
                done, _ = await asyncio.wait(
                    pending | set(others), return_when=asyncio.FIRST_COMPLETED
                )
                pending -= done
    except TimeoutError:
        pass
    finally:
        for task in [*pending, *others]:
            task.cancel()
        # Collects every outcome (a failed wait counts as "not waiting any more").
        await asyncio.gather(*waits, *others, return_exceptions=True)
    return [waits[t] for t in pending]


def avoid_cpu(cpu: int | None) -> None:
    """Keep the calling process off the CPU the control loop is pinned to (`service.cpu`),
    if others exist."""
    if cpu is None or not hasattr(os, "sched_setaffinity"):
        return
    allowed = os.sched_getaffinity(0) - {cpu}
    if allowed:
        os.sched_setaffinity(0, allowed)


class ChildProcess:
    """One child process as seen from the service: `spawn`, then `stop_with()` in the
    service's task list (SIGTERM when the shutdown cancels it) and `await stop()`."""

    name = "a child process"
    """What the service's messages call it."""

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None
        self._ready_r: int | None = None
        """The read end of the `--ready-fd` pipe (None: not spawned, or read already)."""

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def spawn(
        self, cmd: list[str], env: dict[str, str] | None = None, stdin: bytes | None = None
    ) -> None:
        """Start `cmd` (a child that takes `--ready-fd N`, see `signal_ready`); `stdin`:
        what the child reads on its standard input, then end of file (None: nothing).

        `stdin` goes through a pipe, not a file, so nothing is left behind whichever way the
        service ends. It is written here, at once: a few kB fit in the pipe's buffer
        (64 KiB on Linux); more waits here until the child has read it. A child that has
        exited already just does not read it."""
        r, w = os.pipe()
        try:
            self.proc = subprocess.Popen(
                [*cmd, "--ready-fd", str(w)],
                stdin=subprocess.DEVNULL if stdin is None else subprocess.PIPE,
                env=env,
                pass_fds=(w,),
            )
        except BaseException:
            os.close(r)
            raise
        finally:
            os.close(w)  # the child holds it now: its exit closes the pipe
        self._ready_r = r
        if stdin is not None:
            try:
                self.proc.stdin.write(stdin)
                self.proc.stdin.close()
            except OSError:  # BrokenPipeError: the child is gone; wait_ready will say so
                pass

    async def wait_ready(self) -> bool:
        """Until the child signals its start-up (True) or exits without doing so (False)."""
        fd = self._ready_r
        if fd is None:
            return self.running()
        loop = asyncio.get_running_loop()
        answer: asyncio.Future[bool] = loop.create_future()

        def readable() -> None:
            try:
                said = os.read(fd, 1) == b"r"
            except OSError:
                said = False
            if not answer.done():
                answer.set_result(said)

        loop.add_reader(fd, readable)
        try:
            return await answer
        finally:
            loop.remove_reader(fd)
            self._close_ready()

    def _close_ready(self) -> None:
        if self._ready_r is not None:
            os.close(self._ready_r)
            self._ready_r = None

    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def terminate(self) -> None:
        """Send SIGTERM now (no wait); `stop()` later waits for the exit."""
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)

    async def stop_with(self) -> None:
        """A task for the service's task list: it waits until cancelled — the service
        cancels its tasks during shutdown — and then sends SIGTERM, so the child stops
        while the service finishes its own shutdown."""
        try:
            await asyncio.Event().wait()
        finally:
            self.terminate()

    def stop_blocking(self, timeout: float = STOP_TIMEOUT) -> int | None:
        """SIGTERM, wait up to `timeout` [s], then SIGKILL; returns the exit code."""
        p = self.proc
        try:
            if p is None:
                return None
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                try:
                    p.wait(timeout)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
            return p.returncode
        finally:
            self._close_ready()

    async def stop(self, timeout: float = STOP_TIMEOUT) -> int | None:
        """`stop_blocking` without blocking the event loop."""
        return await asyncio.get_running_loop().run_in_executor(None, self.stop_blocking, timeout)
