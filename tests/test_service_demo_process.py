"""`cafe serve --demo`'s scripted operator as a process of its own (`DemoProcess`):
real datagrams on real loopback sockets, Ctrl-C left to the service, SIGTERM stops it."""

from __future__ import annotations

import asyncio
import os
import signal
import socket
import time

import pytest

from cafe.io import mvn
from cafe.io.controller import decode_controller
from cafe.service.demo_process import DemoProcess


def udp_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    s.settimeout(30.0)  # the child imports numpy/pinocchio first: generous on a slow VM
    return s


@pytest.fixture
def demo():
    pose, ctrl = udp_socket(), udp_socket()
    proc = DemoProcess("127.0.0.1", pose.getsockname()[1], ctrl.getsockname()[1])
    proc.start()
    yield proc, pose, ctrl
    proc.stop_blocking()
    pose.close()
    ctrl.close()


def test_it_sends_the_script_and_ignores_ctrl_c_until_the_service_stops_it(demo):
    proc, pose, ctrl = demo
    data, _ = pose.recvfrom(65536)
    dgram = mvn.decode_mvn_datagram(data)  # an MVN pose datagram (type 02)
    assert isinstance(dgram, mvn.MvnDatagram) and dgram.header.message_type == b"02"
    data, _ = ctrl.recvfrom(65536)
    assert decode_controller(data).seq >= 1
    # The terminal's Ctrl-C reaches the whole session: the service handles it, the demo
    # keeps sending until the service's shutdown stops it.
    os.kill(proc.pid, signal.SIGINT)
    t = time.monotonic()
    while time.monotonic() - t < 0.5:  # drain what was sent before the signal
        pose.settimeout(0.5)
        try:
            pose.recvfrom(65536)
        except TimeoutError:
            break
    pose.settimeout(30.0)
    assert pose.recvfrom(65536)[0][:6] == b"MXTP02"
    assert proc.running()
    # SIGTERM: a clean exit, not a kill. The wait is an outer guard, not the service's
    # grace period (STOP_TIMEOUT): a child at nice +10 beside a busy core exits slower.
    assert proc.stop_blocking(timeout=30.0) == 0
    assert not proc.running()


def test_it_signals_its_start_up_to_the_service_then_sends(demo):
    """`--ready-fd` (`cafe.child_process`): the service's first tick waits for this byte,
    written once the script is imported and its socket open."""
    proc, pose, _ = demo
    assert asyncio.run(asyncio.wait_for(proc.wait_ready(), 60.0)) is True
    assert pose.recvfrom(65536)[0][:6] == b"MXTP02"
    assert proc.running()


@pytest.mark.skipif(not hasattr(os, "SCHED_BATCH"), reason="SCHED_BATCH is Linux-only")
def test_it_runs_below_the_service_s_priority(demo):
    """It stands in for a rig on another machine: niced (`DEMO_NICE`) and SCHED_BATCH, so
    its wake-ups never preempt the control loop on a shared core."""
    from cafe.service.demo_process import DEMO_NICE

    proc, pose, _ = demo
    assert asyncio.run(asyncio.wait_for(proc.wait_ready(), 60.0)) is True
    pose.recvfrom(65536)  # its sending thread is the main thread: running by now
    assert os.sched_getscheduler(proc.pid) == os.SCHED_BATCH
    assert os.getpriority(os.PRIO_PROCESS, proc.pid) == min(
        19, os.getpriority(os.PRIO_PROCESS, 0) + DEMO_NICE
    )
