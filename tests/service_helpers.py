"""Helpers for the service integration tests: a real service on loopback ports, a UDP
operator and a ZeroMQ subscriber."""

from __future__ import annotations

import asyncio
import contextlib
import socket
import time

import numpy as np
import pinocchio as pin
import zmq
import zmq.asyncio

from cafe.config import config_from_dict
from cafe.io.controller import ControllerRaw, encode_controller
from cafe.io.messages import decode_pub
from cafe.io.mvn import encode_mvn_pose, mvn_hand_orientation
from cafe.service.demo import HAND, P_T8_SHOULDER, T8, UPPER_ARM
from cafe.service.service import Service


async def run_for(task, ticks: int) -> None:
    """Run a `ControlTask` until it has ticked `ticks` times, then stop it."""
    runner = asyncio.ensure_future(task.run())
    while task.stats.ticks < ticks:
        await asyncio.sleep(0.001)
    task.stop()
    await runner


def loopback_config(cfg, **sections):
    """The shipped config on free loopback ports (UDP port 0, ZeroMQ port *)."""
    data = cfg.model_dump(mode="json")
    data["network"].update(pose_port=0, controller_port=0, zmq_pub="tcp://127.0.0.1:*")
    for section, values in sections.items():
        data[section].update(values)
    return config_from_dict(data, "test")


def quat_wxyz(R) -> list[float]:
    # Through SE3ToXYZQUAT: pin.Quaternion(3x3) leaks in pinocchio 4.1 (issue #16).
    x, y, z, w = pin.SE3ToXYZQUAT(pin.SE3(np.asarray(R), np.zeros(3)))[3:].tolist()
    return [w, x, y, z]


def mvn_datagrams(
    counter: int,
    hands: dict[str, tuple[np.ndarray, np.ndarray]],
    T_g_t8: pin.SE3 | None = None,
    max_items: int | None = None,
) -> list[bytes]:
    """MVN type-02 datagrams for hand poses given in the shoulder frames."""
    T_g_t8 = T_g_t8 if T_g_t8 is not None else pin.SE3(np.eye(3), np.array([0.0, 0.0, 1.2]))
    R = T_g_t8.rotation
    segments = {T8: (T_g_t8.translation.tolist(), quat_wxyz(R))}
    for side, (p_sh, R_sh) in hands.items():
        p_g_sh = T_g_t8.act(P_T8_SHOULDER[side])
        segments[UPPER_ARM[side]] = (p_g_sh.tolist(), quat_wxyz(R))
        R_mvn_hand = R @ mvn_hand_orientation(side, R_sh)  # MVN's T-pose convention
        segments[HAND[side]] = ((p_g_sh + R @ p_sh).tolist(), quat_wxyz(R_mvn_hand))
    return encode_mvn_pose(counter, counter * 16, segments, max_items_per_datagram=max_items)


class Operator:
    """A UDP client sending pose and controller datagrams to a running service."""

    def __init__(self, service: Service) -> None:
        host = service.cfg.network.host
        self.pose_addr = (host, service.pose_port)
        self.ctrl_addr = (host, service.controller_port)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.counter = 0
        self.ctrl_seq = 0

    def close(self) -> None:
        self.sock.close()

    def send_pose(self, hands, max_items=None, T_g_t8=None) -> None:
        self.counter += 1
        for d in mvn_datagrams(self.counter, hands, T_g_t8, max_items):
            self.sock.sendto(d, self.pose_addr)

    def send_raw_pose(self, data: bytes) -> None:
        self.sock.sendto(data, self.pose_addr)

    def send_raw_controller(self, data: bytes) -> None:
        self.sock.sendto(data, self.ctrl_addr)

    def send_controller(self, **per_side: ControllerRaw) -> None:
        self.ctrl_seq += 1
        sides = {s: per_side.get(s, ControllerRaw()) for s in ("left", "right")}
        self.sock.sendto(encode_controller(self.ctrl_seq, time.time(), sides), self.ctrl_addr)

    async def stream(self, hands, seconds: float, rate: float = 60.0, ctrl=None, **kw) -> None:
        """Send poses (and a controller sample with every other pose) for `seconds`."""
        n = max(1, int(seconds * rate))
        for k in range(n):
            self.send_pose(hands(k / rate) if callable(hands) else hands, **kw)
            if ctrl is not None and k % 2 == 0:
                self.send_controller(**ctrl)
            await asyncio.sleep(1.0 / rate)

    async def press(self, side: str, button: str, hands=None) -> None:
        """Release, press, release a button (a clean rising edge)."""
        for pressed in (False, True, False):
            self.send_controller(**{side: ControllerRaw(**{button: pressed})})
            if hands is not None:
                self.send_pose(hands)
            await asyncio.sleep(0.02)


class StateReader:
    """Subscribes to the service's PUB socket."""

    def __init__(self, endpoint: str) -> None:
        self.ctx = zmq.asyncio.Context.instance()
        self.sock = self.ctx.socket(zmq.SUB)
        self.sock.setsockopt(zmq.LINGER, 0)
        self.sock.setsockopt(zmq.SUBSCRIBE, b"")
        self.sock.connect(endpoint)

    def drain(self) -> None:
        """Drop what is queued: the next message read is a fresh one."""
        while True:
            try:
                self.sock.recv(zmq.NOBLOCK).result()
            except zmq.Again:
                return

    async def next(self, topic: str, timeout: float = 3.0, fresh: bool = True) -> dict:
        """The next `topic` message published after this call (queued ones are dropped
        unless `fresh` is False)."""
        if fresh:
            self.drain()
        deadline = time.monotonic() + timeout
        while True:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise TimeoutError(f"no '{topic}' message within {timeout} s")
            data = await asyncio.wait_for(self.sock.recv(), remaining)
            got, obj = decode_pub(data)
            if got == topic:
                return obj

    def close(self) -> None:
        self.sock.close(linger=0)


@contextlib.asynccontextmanager
async def running_service(cfg):
    service = Service(cfg, print_status=False)
    await service.startup()
    main = asyncio.get_running_loop().create_task(service.main_loop())
    reader = StateReader(service.publisher.endpoint)
    operator = Operator(service)
    try:
        await reader.next("state", timeout=10.0)
        yield service, operator, reader
    finally:
        operator.close()
        reader.close()
        service.request_stop()
        await asyncio.wait_for(main, 10.0)
