"""The built-in scripted operator of `cafe serve --demo`.

It sends real datagrams to the service's UDP ports — Xsens MVN type-02 poses at 60 Hz and
controller JSON at 50 Hz — exactly as a VR rig would, so a newcomer sees the whole chain
work; `cafe serve --demo` runs it as a process of its own (`python -m cafe.service.demo`,
`cafe.service.demo_process`), as a real operator sends from another machine. The script
(40 s, looping):

| t [s]     | what the operator does                                                  |
|-----------|-------------------------------------------------------------------------|
| 1.5       | B and Y (secondary) pressed: both arms engage and converge to the hands |
| 3 – 14    | both hands reach around the table; the right hand closes its gripper     |
| 14 – 19   | R2 held: right stick twists the gripper (in-plane, then pitch); release  |
| 19 – 22   | recovery: the right gripper rotates back to the natural alignment        |
| 20 / 25   | R4 (A): right wrist view on / off                                        |
| 26 / 31   | L4 (X): left wrist view on / off                                         |
| 22 – 27   | L2 held: left stick pitches the gripper; release and recovery            |
| 36        | B and Y: both arms disengage and hold                                    |

The whole body also turns slowly (T8 yaw), which must not move the robot: hand poses are
taken relative to the torso. The MVN stream is what a real suit sends: all 23 body
segments, a rigid two-link arm (r_H = 0.62 m, d_H = 0.38 m) and MVN's own orientation
convention (identity = T-pose), so the demo exercises the decoder's conversion.
"""

from __future__ import annotations

import argparse
import asyncio
import math
import os
import signal
import socket
import time

import numpy as np
import pinocchio as pin
from scipy.spatial.transform import Rotation

from cafe.child_process import avoid_cpu, signal_ready
from cafe.io.controller import ControllerRaw, encode_controller
from cafe.io.mvn import FOREARM, HAND, SEG_T8, UPPER_ARM, encode_mvn_pose, mvn_hand_orientation
from cafe.priority import lower_priority

PERIOD = 40.0
"""Length of the script before it repeats [s]."""
POSE_RATE = 60.0
CONTROLLER_RATE = 50.0
SIGN = {"left": 1.0, "right": -1.0}

T8 = SEG_T8
"""MVN segment ids (one source: `cafe.io.mvn`); `UPPER_ARM`, `FOREARM`, `HAND` per side."""

P_T8_SHOULDER = {"left": np.array([0.0, 0.19, 0.25]), "right": np.array([0.0, -0.19, 0.25])}
"""Shoulder (upper-arm origin) in the T8 frame [m]: d_H = 0.38 m."""
UPPER_ARM_LENGTH = 0.32
FOREARM_LENGTH = 0.30
"""Segment lengths of the scripted operator [m] (upper-arm → forearm → hand origins):
r_H = 0.62 m, so `cafe calibrate` against the demo finds the default operator profile."""

_P_T8_BODY = {
    # The rest of MVN's 23-segment body (id: origin in the T8 frame [m]), standing upright:
    # a real suit streams every segment, and the decoder must skip the ones it does not use.
    1: [0.0, 0.0, -0.35],  # Pelvis
    2: [0.0, 0.0, -0.25],  # L5
    3: [0.0, 0.0, -0.17],  # L3
    4: [0.0, 0.0, -0.09],  # T12
    6: [0.0, 0.0, 0.28],  # Neck
    7: [0.0, 0.0, 0.38],  # Head
    8: [0.0, -0.03, 0.24],  # RightShoulder
    12: [0.0, 0.03, 0.24],  # LeftShoulder
    16: [0.0, -0.09, -0.38],  # RightUpperLeg
    17: [0.0, -0.09, -0.83],  # RightLowerLeg
    18: [0.0, -0.09, -1.26],  # RightFoot
    19: [0.15, -0.09, -1.31],  # RightToe
    20: [0.0, 0.09, -0.38],  # LeftUpperLeg
    21: [0.0, 0.09, -0.83],  # LeftLowerLeg
    22: [0.0, 0.09, -1.26],  # LeftFoot
    23: [0.15, 0.09, -1.31],  # LeftToe
}


def rest_hand(side: str) -> np.ndarray:
    """Resting hand position in the shoulder frame [m]: in front, low, slightly inward."""
    return np.array([0.33, -0.08 * SIGN[side], -0.24])


def _pulse(t: float, at: float, width: float = 0.12) -> bool:
    return at <= t < at + width


def hand_in_shoulder(side: str, t: float) -> tuple[np.ndarray, np.ndarray]:
    """Scripted hand pose in `sh_side` at script time t: (p_sh_hand [m], R_sh_hand)."""
    tau = t % PERIOD
    p = rest_hand(side)
    if 3.0 <= tau < 34.0:
        # A smooth reach pattern, faded in and out so engagement starts at rest.
        fade = min(1.0, (tau - 3.0) / 1.5, (34.0 - tau) / 1.5)
        w = 2 * math.pi / 8.0
        phase = 0.0 if side == "left" else math.pi / 2
        p = p + fade * np.array(
            [
                0.09 * math.sin(w * (tau - 3.0) + phase),
                0.05 * SIGN[side] * math.sin(0.5 * w * (tau - 3.0)),
                0.06 * math.sin(2 * w * (tau - 3.0) + phase) - 0.02,
            ]
        )
    # Small natural wrist motion: radial/ulnar deviation and flexion of ±8°.
    wobble = math.radians(8.0) * math.sin(2 * math.pi * tau / 6.0)
    R = pin.rpy.rpyToMatrix(0.0, 0.5 * wobble, SIGN[side] * wobble)
    return p, R


def torso_pose(t: float) -> pin.SE3:
    """T8 in the MVN global frame: the operator slowly turns and sways (must not matter)."""
    yaw = 0.35 * math.sin(2 * math.pi * t / 23.0)
    p = np.array([0.4 + 0.05 * math.sin(2 * math.pi * t / 17.0), -0.2, 1.25])
    return pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaw), p)


def _quats_wxyz(Rs: list[np.ndarray]) -> list[list[float]]:
    # One scipy call for the whole body; never pin.Quaternion(<C-ordered 3x3 ndarray>):
    # it keeps ~80 B per call (pinocchio 4.1), ~100 MiB/h at the demo's rates.
    return Rotation.from_matrix(np.array(Rs)).as_quat(scalar_first=True).tolist()


def elbow_in_shoulder(side: str, p_sh_hand: np.ndarray) -> np.ndarray:
    """Elbow (forearm origin) in `sh_side` [m] for a hand at `p_sh_hand`: two-link arm
    of `UPPER_ARM_LENGTH` and `FOREARM_LENGTH`, elbow swung down and slightly outward."""
    norm = max(float(np.linalg.norm(p_sh_hand)), 1e-9)
    u = p_sh_hand / norm
    d = min(norm, UPPER_ARM_LENGTH + FOREARM_LENGTH - 1e-9)
    a = (UPPER_ARM_LENGTH**2 - FOREARM_LENGTH**2 + d * d) / (2 * d)
    h = math.sqrt(max(UPPER_ARM_LENGTH**2 - a * a, 0.0))
    swivel = np.array([0.0, 0.3 * SIGN[side], -1.0])
    n = swivel - (swivel @ u) * u
    return a * u + h * n / np.linalg.norm(n)


def _bone_orientation(side: str, direction: np.ndarray) -> np.ndarray:
    """MVN orientation (identity = T-pose) of an arm segment whose bone points along
    `direction` (torso axes): the shortest turn from the T-pose bone (±y)."""
    t_pose_bone = np.array([0.0, SIGN[side], 0.0])
    d = direction / np.linalg.norm(direction)
    axis = np.cross(t_pose_bone, d)
    angle = math.atan2(float(np.linalg.norm(axis)), float(t_pose_bone @ d))
    n = float(np.linalg.norm(axis))
    return pin.exp3(axis * (angle / n)) if n > 1e-12 else np.eye(3)


def mvn_segments(t: float) -> dict[int, tuple[list[float], list[float]]]:
    """All 23 MVN body segments (position [m], quaternion [w,x,y,z]) of the scripted
    operator in the MVN world frame, with orientations in MVN's own convention (identity
    = T-pose), exactly as a real suit streams them."""
    T_g_t8 = torso_pose(t)
    R_g_t8 = T_g_t8.rotation
    ids = [T8, *_P_T8_BODY]
    positions = [T_g_t8.translation, *(T_g_t8.act(np.array(p)) for p in _P_T8_BODY.values())]
    rotations = [R_g_t8]  # the trunk and the legs stand upright: the torso's orientation
    for side in ("left", "right"):
        p_sh_hand, R_sh_hand = hand_in_shoulder(side, t)
        p_sh_elbow = elbow_in_shoulder(side, p_sh_hand)
        p_g_shoulder = T_g_t8.act(P_T8_SHOULDER[side])
        ids += [UPPER_ARM[side], FOREARM[side], HAND[side]]
        positions += [
            p_g_shoulder,
            p_g_shoulder + R_g_t8 @ p_sh_elbow,
            p_g_shoulder + R_g_t8 @ p_sh_hand,
        ]
        rotations += [
            R_g_t8 @ _bone_orientation(side, p_sh_elbow),
            R_g_t8 @ _bone_orientation(side, p_sh_hand - p_sh_elbow),
            R_g_t8 @ mvn_hand_orientation(side, R_sh_hand),
        ]
    quats = _quats_wxyz(rotations)
    q_trunk, q_arms = quats[0], quats[1:]
    q_all = [q_trunk] * (1 + len(_P_T8_BODY)) + q_arms
    return {sid: (list(p), q) for sid, p, q in zip(ids, positions, q_all, strict=True)}


def controller_sample(t: float) -> dict[str, ControllerRaw]:
    """The raw controller state (SPEC.md §7 field names) at script time t."""
    tau = t % PERIOD
    sides = {}
    for side in ("left", "right"):
        trigger = 0.0
        stick = [0.0, 0.0]
        if side == "right" and 14.0 <= tau < 19.0:
            trigger = 0.9
            if tau < 16.0:
                stick = [0.8, 0.0]  # in-plane rotation
            elif tau < 17.5:
                stick = [0.0, -0.6]  # pitch
        if side == "left" and 22.0 <= tau < 27.0:
            trigger = 0.9
            if 23.0 <= tau < 25.0:
                stick = [0.0, 0.7]
        engage = _pulse(tau, 1.5) or _pulse(tau, 36.0)
        view_on_off = (20.0, 25.0) if side == "right" else (26.0, 31.0)
        primary = any(_pulse(tau, at) for at in view_on_off)
        grip = 1.0 if side == "right" and 8.0 <= tau < 12.0 else 0.0
        sides[side] = ControllerRaw(
            trigger=trigger,
            grip=grip,
            stick=np.array(stick),
            stick_click=False,
            primary=primary,
            secondary=engage,
        )
    return sides


class DemoOperator:
    """Sends the scripted operator's datagrams to the service over real UDP sockets."""

    def __init__(self, host: str, pose_port: int, controller_port: int) -> None:
        self.pose_addr = (host, pose_port)
        self.controller_addr = (host, controller_port)
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        self.sock.setblocking(False)
        self.sent_poses = 0
        self.sent_controller = 0

    def close(self) -> None:
        self.sock.close()

    def _send(self, data: bytes, addr) -> None:
        try:
            self.sock.sendto(data, addr)
        except (BlockingIOError, OSError):
            pass  # a demo datagram lost is like one lost on the wire

    async def run(self, clock) -> None:
        """Send the script in real time from `clock` [s] until cancelled; each sample keeps
        its scheduled time."""
        t0 = clock()
        next_pose = next_ctrl = 0.0
        counter = 0
        try:
            while True:
                t = clock() - t0
                if t >= next_pose:
                    counter += 1
                    self._send_pose(counter, next_pose)
                    next_pose += 1.0 / POSE_RATE
                if t >= next_ctrl:
                    self._send_controller(next_ctrl)
                    next_ctrl += 1.0 / CONTROLLER_RATE
                await asyncio.sleep(max(0.0, min(next_pose, next_ctrl) - (clock() - t0)))
        finally:
            self.close()

    def _send_pose(self, counter: int, t: float) -> None:
        for datagram in encode_mvn_pose(counter, int(t * 1000), mvn_segments(t)):
            self._send(datagram, self.pose_addr)
        self.sent_poses += 1

    def _send_controller(self, t: float) -> None:
        self.sent_controller += 1
        data = encode_controller(self.sent_controller, t, controller_sample(t))
        self._send(data, self.controller_addr)


async def _serve(
    host: str, pose_port: int, controller_port: int, parent_pid: int | None, ready_fd: int | None
):
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    loop.add_signal_handler(signal.SIGTERM, stop.set)
    if parent_pid is None:
        loop.add_signal_handler(signal.SIGINT, stop.set)
    else:  # started by `cafe serve --demo`: the terminal's Ctrl-C is the service's
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    operator = DemoOperator(host, pose_port, controller_port)
    signal_ready(ready_fd)  # imported and the socket open: the service may start its loop
    task = loop.create_task(operator.run(time.perf_counter))
    while not stop.is_set() and not task.done():
        try:
            await asyncio.wait_for(stop.wait(), timeout=0.2)
        except TimeoutError:
            if parent_pid is not None and os.getppid() != parent_pid:
                break  # the service is gone
    task.cancel()
    await asyncio.gather(task, return_exceptions=True)


def main(argv: list[str] | None = None) -> int:
    """`python -m cafe.service.demo`: the scripted operator as a process of its own (how
    `cafe serve --demo` runs it: `cafe.service.demo_process`)."""
    parser = argparse.ArgumentParser(prog="python -m cafe.service.demo", description=__doc__)
    parser.add_argument("--host", default="127.0.0.1", help="the service's UDP host")
    parser.add_argument("--pose-port", type=int, required=True)
    parser.add_argument("--controller-port", type=int, required=True)
    parser.add_argument("--parent-pid", type=int, default=None, help="exit when it exits")
    parser.add_argument("--avoid-cpu", type=int, default=None, help="keep off this CPU")
    parser.add_argument(
        "--nice", type=int, default=0, help="run this much below the caller's priority [0-19]"
    )
    parser.add_argument(
        "--ready-fd", type=int, default=None, help="write one byte here once started up"
    )
    args = parser.parse_args(argv)
    if args.nice:  # nice + SCHED_BATCH before the event loop exists (`cafe.priority`)
        lower_priority(args.nice)
    avoid_cpu(args.avoid_cpu)
    try:
        import uvloop
    except ImportError:  # pragma: no cover - uvloop is a dependency
        run = asyncio.run
    else:
        run = uvloop.run
    run(_serve(args.host, args.pose_port, args.controller_port, args.parent_pid, args.ready_fd))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
