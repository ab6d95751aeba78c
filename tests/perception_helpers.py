"""Helpers for the perception tests: GL check, free ports, config files, `cafe serve` as a
subprocess."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time

import mujoco
import pytest
import yaml


def gl_or_skip() -> None:
    try:
        ctx = mujoco.GLContext(16, 16)
        ctx.make_current()
        ctx.free()
    except Exception as exc:  # noqa: BLE001
        pytest.skip(f"no OpenGL context for headless rendering (MUJOCO_GL egl/osmesa): {exc}")


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def write_config(cfg, path, **sections) -> str:
    """`cfg` with loopback-free ports (UDP 0, ZeroMQ *, a free view port) and `sections`
    merged in, written as YAML to `path`."""
    data = cfg.model_dump(mode="json")
    data["network"].update(pose_port=0, controller_port=0, zmq_pub="tcp://127.0.0.1:*")
    data["vis"]["stream"]["port"] = free_tcp_port()
    for section, values in sections.items():
        for k, v in values.items():
            if isinstance(v, dict) and isinstance(data[section].get(k), dict):
                data[section][k].update(v)
            else:
                data[section][k] = v
    with open(path, "w") as f:
        yaml.safe_dump(data, f)
    return str(path)


def process_exited(pid: int) -> bool:
    """Whether process `pid` has exited: gone, or a zombie (exited, not yet reaped: an
    orphan's new parent may reap it late or never)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rpartition(")")[2].split()[0] == "Z"
    except FileNotFoundError:
        return True


def wait_exited(pid: int, tries: int = 100) -> bool:
    """Whether process `pid` exits within `tries` checks 0.1 s apart (a guard, not a
    measure: the result does not depend on how fast it exits)."""
    for _ in range(tries):
        if process_exited(pid):
            return True
        time.sleep(0.1)
    return process_exited(pid)


class Served:
    """`cafe serve` as a subprocess, exactly as a user runs it; stdout is collected."""

    def __init__(self, config: str, *args: str, env: dict[str, str] | None = None) -> None:
        """`args`: more `cafe serve` arguments (`--demo`, `--record DIR`, ...); `env`: more
        environment variables."""
        # -X faulthandler: a SIGABRT on a hung stop prints every thread's stack.
        cmd = [sys.executable, "-X", "faulthandler", "-m", "cafe.cli", "serve", "--config", config]
        cmd += args
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), **(env or {}))
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env
        )
        self.lines: list[str] = []
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))

    def wait_line(self, pattern: str, timeout: float = 120.0) -> re.Match:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            for line in list(self.lines):
                m = re.search(pattern, line)
                if m:
                    return m
            if self.proc.poll() is not None and not self._reader.is_alive():
                break
            time.sleep(0.05)
        raise AssertionError(f"no line matching {pattern!r}; output:\n" + "\n".join(self.lines))

    def stop(self, timeout: float = 30.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.send_signal(signal.SIGABRT)  # stacks into the output, then exit
                try:
                    self.proc.wait(10)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait()
        self._reader.join(5)
        return self.proc.returncode
