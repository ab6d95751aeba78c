"""Helpers shared by the simulated-robot tests."""

import numpy as np

from cafe import ARMS
from cafe.robot.hal import RobotCommand

DT = 0.002  # one 500 Hz control tick [s]


def assert_same_physics(sync, other, ticks: int, seed: int, grip_period: int) -> None:
    """Drive the synchronous backend `sync` and `other` with the same seeded random
    torques (N(0, 3) Nm around gravity-free zero) for `ticks` ticks, the grippers closed
    in the second half of every `grip_period` ticks, and assert that every state read
    (time, q, q̇ of both arms) is equal bit for bit."""
    rng = np.random.default_rng(seed)
    cmd = RobotCommand()
    for k in range(ticks):
        for s in ARMS:
            cmd.arms[s].tau[:] = rng.normal(0.0, 3.0, 7)
            cmd.arms[s].gripper_closed = k % grip_period > grip_period // 2
        states = []
        for robot in (sync, other):
            st = robot.read_state()
            states.append(np.r_[st.t, *(np.r_[st.arms[s].q, st.arms[s].qd] for s in ARMS)])
            robot.write_command(cmd)
            robot.advance(DT)
        np.testing.assert_array_equal(states[0], states[1], err_msg=f"tick {k}")
