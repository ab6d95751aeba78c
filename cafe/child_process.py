"""A child process of `cafe serve` — the perception process, the demo operator — started
beside the service and stopped in order (`ChildProcess`).

Children stay in the service's session on purpose: with the kernel's autogroup
scheduling, a new session would be a new scheduling group whose CPU share ignores `nice`.
A Ctrl-C in the terminal therefore reaches them too; they ignore SIGINT (they are started
with `--parent-pid`) and the service stops them during its shutdown: SIGTERM, up to
`STOP_TIMEOUT` seconds, then SIGKILL. Each also exits by itself when the service dies (it
watches `os.getppid()`).
"""

from __future__ import annotations

import asyncio
import os
import signal
import subprocess

STOP_TIMEOUT = 1.5
"""Seconds a stopping child gets before it is killed [s]."""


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

    def __init__(self) -> None:
        self.proc: subprocess.Popen | None = None

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def spawn(self, cmd: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, env=env)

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

    def cleanup(self) -> None:
        """What a subclass removes once the child has exited (e.g. a temporary file)."""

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
            self.cleanup()

    async def stop(self, timeout: float = STOP_TIMEOUT) -> int | None:
        """`stop_blocking` without blocking the event loop."""
        return await asyncio.get_running_loop().run_in_executor(None, self.stop_blocking, timeout)
