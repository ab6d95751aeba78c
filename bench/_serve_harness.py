"""Shared plumbing of the benchmarks: the machine description and the JSON report (every
bench), for the black-box ones (`faults.py`, `soak.py`) a real `cafe serve` subprocess
on free loopback ports, driven and observed only through its wire protocols, and the
reading of what `cafe serve` prints (`parse_serve`: `faults.py`, `targets.py`).

Nothing here imports the service: the benchmarks see what a client would see.
"""

from __future__ import annotations

import json
import os
import platform
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from _host import cpu_name  # bench/ is the script's folder

from cafe.service.kernel_work import conntrack_buckets

REPO = Path(__file__).resolve().parent.parent


def free_udp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def free_tcp_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return s.getsockname()[1]


def percentiles(values, ps=(50, 95, 99)) -> dict[str, float]:
    """p50/p95/p99, max, mean and count of `values` (nan and n = 0 when empty)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {f"p{p}": float("nan") for p in ps} | {"max": float("nan"), "n": 0}
    return {f"p{p}": float(np.percentile(v, p)) for p in ps} | {
        "max": float(v.max()),
        "mean": float(v.mean()),
        "n": int(v.size),
    }


def machine() -> dict:
    """The machine a benchmark ran on: the CPU as `_host.cpu_name` names it (model name,
    family/model/stepping, AMD generation, VM), cores, Python, the kernel, the size of its
    connection-tracking table (`cafe.service.kernel_work`: its periodic scan preempts a
    normal-priority loop), load at the start."""
    return {
        "cpu": cpu_name(),
        "cores": os.cpu_count(),
        "python": sys.version.split()[0],
        "kernel": platform.release(),
        "conntrack_buckets": conntrack_buckets(),
        "loadavg_at_start": os.getloadavg(),
    }


def cafe_command() -> list[str]:
    """The `cafe` console script of this interpreter's environment (or an equivalent)."""
    script = Path(sys.executable).parent / "cafe"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-c", "import sys; from cafe.cli import main; sys.exit(main())"]


_STATUS = re.compile(r"^\[cafe\] t=\s*([\d.]+)s rate=\s*([\d.]+)Hz .*?missed=(\d+) fallbacks=(\d+)")
_LATE = re.compile(r"^cafe: (\d+) ticks more than \d+ us late(?:, (\d+) missed)?")
_REALTIME = re.compile(r"^\s+realtime\s+(.+)$")


def parse_serve(text: str) -> dict:
    """What `cafe serve` printed: its last status line (time, rate, missed ticks,
    QP fallbacks), its exit line on late ticks (the counts, and `late_line`: the whole line
    with the causes) and its banner's `realtime` line (what took effect; None if absent).
    Raises ValueError naming what is missing (a crashed or interrupted run)."""
    status = late = realtime = None
    for line in text.splitlines():
        m = _REALTIME.match(line)
        if m and realtime is None:
            realtime = m.group(1).strip()
        m = _STATUS.match(line)
        if m:
            status = m
        m = _LATE.match(line)
        if m:
            late = m
    if status is None:
        raise ValueError("no '[cafe] t=... missed=... fallbacks=...' status line in the output")
    if late is None:
        raise ValueError("no 'cafe: N ticks more than ... us late' line (did it stop cleanly?)")
    return {
        "t_s": float(status.group(1)),
        "rate_hz": float(status.group(2)),
        "missed_ticks": int(status.group(3)),
        "qp_fallbacks": int(status.group(4)),
        "late_ticks": int(late.group(1)),
        "late_missed": int(late.group(2) or 0),
        "stopped_cleanly": "cafe: stopped (arms held)" in text,
        "realtime": realtime,
        "late_line": late.string.strip(),
    }


def write_report(result: dict, path: str | None) -> None:
    """Write a benchmark's result dict as JSON to `path` (if given) and say so."""
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(result, indent=2))
        print(f"  wrote {path}")


class Server:
    """`cafe serve` in a subprocess with the shipped config on free loopback ports.

    `config_overrides` maps section → {key: value}; `extra_args` go to `cafe serve`.
    """

    def __init__(
        self, *, demo: bool, config: str | None = None, config_overrides=None, extra_args=()
    ) -> None:
        from cafe.config import load_config

        cfg = load_config(config)
        data = cfg.model_dump(mode="json")
        self.pose_port = free_udp_port()
        self.controller_port = free_udp_port()
        self.zmq_pub = f"tcp://127.0.0.1:{free_tcp_port()}"
        data["network"].update(
            host="127.0.0.1",
            pose_port=self.pose_port,
            controller_port=self.controller_port,
            zmq_pub=self.zmq_pub,
        )
        for section, values in (config_overrides or {}).items():
            data[section].update(values)
        self.cfg_data = data
        self._dir = tempfile.TemporaryDirectory(prefix="cafe-bench-")
        self.config_path = Path(self._dir.name) / "bench.yaml"
        self.config_path.write_text(yaml.safe_dump(data, sort_keys=False))
        cmd = [*cafe_command(), "serve", "--config", str(self.config_path)]
        if demo:
            cmd.append("--demo")
        # The operator view (perception process) is measured by bench/view.py, not here.
        cmd += ["--no-view", *extra_args]
        self.cmd = cmd
        self.log_path = Path(self._dir.name) / "serve.log"
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(cmd, stdout=self._log, stderr=subprocess.STDOUT, cwd=REPO)

    @property
    def pid(self) -> int:
        return self.proc.pid

    def wait_ready(self, sub, timeout: float = 60.0) -> dict:
        """Block until the first `state` message arrives (the service is up)."""
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            if self.proc.poll() is not None:
                raise RuntimeError(f"cafe serve exited early:\n{self.log()}")
            msg = sub.recv_state(timeout=0.5)
            if msg is not None:
                return msg
        raise RuntimeError(f"no state message within {timeout} s:\n{self.log()}")

    def log(self) -> str:
        """What `cafe serve` printed so far (all of it once stopped)."""
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def stop(self, timeout: float = 10.0) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(2)  # SIGINT: the ordinary shutdown
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self._log.close()
        return self.proc.returncode


class StateSubscriber:
    """ZeroMQ SUB on the `state` topic; messages as (receive time [s], dict)."""

    def __init__(self, endpoint: str) -> None:
        import zmq

        self._zmq = zmq
        self.ctx = zmq.Context()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.SUBSCRIBE, b"state ")
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.RCVHWM, 100_000)
        self.sock.connect(endpoint)

    def recv_state(self, timeout: float) -> dict | None:
        if not self.sock.poll(int(timeout * 1000)):
            return None
        frame = self.sock.recv()
        return json.loads(frame.split(b" ", 1)[1])

    def drain(self) -> list[tuple[float, dict]]:
        out = []
        while True:
            try:
                frame = self.sock.recv(self._zmq.NOBLOCK)
            except self._zmq.Again:
                return out
            out.append((time.perf_counter(), json.loads(frame.split(b" ", 1)[1])))

    def close(self) -> None:
        self.sock.close()
        self.ctx.term()
