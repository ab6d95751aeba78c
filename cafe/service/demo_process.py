"""The scripted operator of `cafe serve --demo` as a child process (`DemoProcess`).

It used to run on the service's own event loop, as jobs in the control task's slack
(`Service.run_in_slack`, patience 5 ms). Building and sending one sample costs ~0.2 ms hot
and more at a cold cache, 110 times a second; where no tick left room for it within its
patience it ran anyway, right after a tick, and on a slow machine that made the next tick
late: in a 10-minute demo on the 2-core AMD VM, 18 482 of 122 883 late ticks were the
demo operator's (`cafe.service.late_ticks`). A real operator sends from another machine;
the demo now sends from another process, which the OS can run on the other core. Started
like the perception process (before the loop thread gets real-time priority or a CPU, so
it inherits neither; kept off `service.cpu`; below the loop's priority: `DEMO_NICE`) and
stopped in order with it (`cafe.child_process`).
"""

from __future__ import annotations

import os
import sys

from cafe.child_process import ChildProcess

DEMO_NICE = 10
"""Niceness the demo operator gives itself when `cafe serve --demo` starts it (with
SCHED_BATCH, `cafe.priority`). It stands in for a VR rig on another machine, so it must
not compete with the control loop: building one MVN sample costs ~0.5-1 ms (23 segments,
scipy rotations), ~6-12 % of a core at 60 + 50 Hz, and at nice 0 each of its wake-ups
could preempt the loop's spin or tick on a shared core."""


class DemoProcess(ChildProcess):
    """`python -m cafe.service.demo` sending to the service's UDP ports."""

    name = "the demo operator"

    def __init__(
        self, host: str, pose_port: int, controller_port: int, avoid_cpu: int | None = None
    ) -> None:
        super().__init__()
        self.host = host
        self.pose_port = int(pose_port)
        self.controller_port = int(controller_port)
        self.avoid_cpu = avoid_cpu

    def start(self) -> None:
        cmd = [sys.executable, "-m", "cafe.service.demo", "--host", self.host]
        cmd += ["--pose-port", str(self.pose_port), "--controller-port", str(self.controller_port)]
        cmd += ["--parent-pid", str(os.getpid()), "--nice", str(DEMO_NICE)]
        if self.avoid_cpu is not None:
            cmd += ["--avoid-cpu", str(self.avoid_cpu)]
        self.spawn(cmd)
