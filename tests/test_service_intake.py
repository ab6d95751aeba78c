"""The service's UDP streams on real loopback sockets, driven by hand (no event loop):
bulk drain, foreign sources rejected before decoding, a decode budget per control period,
the newest sample wins, superseded datagrams counted, every datagram counted once."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from cafe.io import intake
from cafe.io.counters import Counters
from cafe.io.native import encode_native_pose
from cafe.service.intake import SO_RXQ_OVFL, BindError, UdpStream, open_udp_socket
from cafe.types import HandPose


class Clock:
    def __init__(self) -> None:
        self.t = 10.0

    def __call__(self) -> float:
        return self.t


def pose_datagram(seq: int) -> bytes:
    hand = HandPose(np.array([0.3, 0.01 * (seq % 10), -0.2]), np.eye(3))
    return encode_native_pose(seq, 0.01 * seq, {"left": hand})


class Slack:
    """The control task's slack before its next deadline, set by the test [s]."""

    def __init__(self) -> None:
        self.value = float("inf")

    def __call__(self, _now: float) -> float:
        return self.value


@pytest.fixture
def stream(cfg):
    counters = Counters()
    sock = open_udp_socket("127.0.0.1", 0, 1 << 20, "pose_port")
    delivered: list = []
    pipeline = intake.PoseIntake(cfg.network, counters)
    s = UdpStream(
        sock,
        pipeline,
        lambda sample, now: delivered.append((sample.seq, now)),
        counters,
        "pose_superseded",
        Clock(),
        slack=Slack(),
        decode_budget=4,
        keep=6,
        newest_only=True,
        on_superseded_result=lambda: setattr(
            counters, "pose_samples_superseded", counters.pose_samples_superseded + 1
        ),
    )
    senders = [socket.socket(socket.AF_INET, socket.SOCK_DGRAM) for _ in range(2)]
    yield s, counters, delivered, senders
    for x in senders:
        x.close()
    s.close()


def send(sender, stream, datagrams) -> None:
    for d in datagrams:
        sender.sendto(d, ("127.0.0.1", stream.port))


def seqs(delivered) -> list[int]:
    return [seq for seq, _ in delivered]


def accounted(c: Counters) -> int:
    return c.pose_ok + c.pose_bad + c.pose_ignored + c.pose_superseded + c.rejected_sources


def test_a_burst_costs_one_budget_and_the_newest_sample_wins(stream):
    s, c, delivered, (operator, _) = stream
    send(operator, s, [pose_datagram(k) for k in range(1, 41)])
    s._on_readable()  # one wake-up drains the socket
    # Only `keep` = 6 wait; 34 were pushed out; the budget of 4 decodes the oldest 4 of
    # those 6 and hands on the newest complete one.
    assert c.pose_superseded == 34
    assert c.pose_ok == 4 and seqs(delivered) == [38]
    assert c.pose_samples_superseded == 3
    s.process()  # same period: the budget is spent, nothing more is decoded
    assert c.pose_ok == 4
    s.new_period()  # the next tick: the last two
    assert c.pose_ok == 6 and seqs(delivered) == [38, 40]
    assert accounted(c) == 40


def test_a_foreign_flood_is_rejected_before_decoding(stream):
    s, c, delivered, (operator, foreign) = stream
    send(operator, s, [pose_datagram(1)])
    s._on_readable()
    assert seqs(delivered) == [1]
    # Garbage from a second port: refused by the source lock, never decoded (not bad).
    send(foreign, s, [b"\xff" * 200] * 50)
    send(operator, s, [pose_datagram(2)])
    s.new_period()
    s._on_readable()
    assert c.rejected_sources == 50
    assert c.pose_bad == 0 and c.pose_superseded == 0
    assert seqs(delivered) == [1, 2]
    assert accounted(c) == 52


def test_without_slack_for_it_a_datagram_is_decoded_by_the_tick(stream):
    """A datagram that arrives when the slack before the next tick is shorter than a
    decode costs waits for the tick (whose start calls `process()`, see
    `Service._tick`) and keeps its arrival time."""
    s, c, delivered, (operator, _) = stream
    send(operator, s, [pose_datagram(1)])
    s._on_readable()
    assert seqs(delivered) == [1] and s.decode_cost.samples == 1
    s.decode_cost.value = 300e-6  # decoding costs 300 µs ...
    s._slack.value = 250e-6  # ... and only 250 µs are left before the next tick
    s.clock.t = 20.0
    send(operator, s, [pose_datagram(2)])
    s._on_readable()
    assert seqs(delivered) == [1] and c.pose_ok == 1 and s.deferred == 1  # not decoded
    assert s.deferred_waiting
    s.clock.t = 20.0004  # the tick starts
    s.process()
    assert seqs(delivered) == [1, 2] and not s.deferred_waiting
    assert delivered[1][1] == 20.0  # the arrival time, not the decode time
    s._slack.value = 1e-3  # room again: decoded at once
    send(operator, s, [pose_datagram(3)])
    s._on_readable()
    assert seqs(delivered) == [1, 2, 3] and s.deferred == 1
    assert accounted(c) == 3


def test_bind_errors_name_the_address():
    sock = open_udp_socket("127.0.0.1", 0, 1 << 16, "pose_port")
    try:
        port = sock.getsockname()[1]
        with pytest.raises(BindError, match=f"pose_port: cannot bind UDP 127.0.0.1:{port}"):
            open_udp_socket("127.0.0.1", port, 1 << 16, "pose_port")
    finally:
        sock.close()
    with pytest.raises(BindError, match="network.host"):
        open_udp_socket("no-such-host.invalid", 0, 1 << 16, "pose_port")


def test_receive_buffer_is_enlarged():
    small = open_udp_socket("127.0.0.1", 0, 1 << 16, "x")
    big = open_udp_socket("127.0.0.1", 0, 4 << 20, "x")
    try:
        got_small = small.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        got_big = big.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF)
        assert got_big >= got_small  # the kernel may cap it (net.core.rmem_max)
    finally:
        small.close()
        big.close()


def test_other_avatars_and_repeats_cost_no_decoding(stream, cfg):
    """MVN datagrams of another character, or repeats of the newest sample, from the locked
    sender itself: dropped by their header bytes (pose_ignored), never queued or decoded."""
    from tests.service_helpers import mvn_datagrams

    s, c, delivered, (operator, _) = stream
    hands = {"left": (np.array([0.3, 0.0, -0.2]), np.eye(3))}
    current = mvn_datagrams(7, hands)[0]
    other = bytearray(current)
    other[16] = 3  # character id 3
    send(operator, s, [current])
    s._on_readable()
    assert seqs(delivered) == [7]
    send(operator, s, [bytes(other)] * 30 + [current] * 30 + [mvn_datagrams(8, hands)[0]])
    s.new_period()
    s._on_readable()
    assert c.pose_ignored == 60 and c.pose_superseded == 0
    assert c.pose_ok == 2 and seqs(delivered) == [7, 8]
    assert accounted(c) == 62


@pytest.mark.skipif(SO_RXQ_OVFL is None, reason="the kernel does not report drops here")
def test_kernel_drops_are_counted(cfg):
    """A receive buffer far too small for a burst: what the kernel dropped is reported
    (SO_RXQ_OVFL, carried by the next datagram received) and every datagram is accounted
    for, read or dropped."""
    counters = Counters()
    sock = open_udp_socket("127.0.0.1", 0, 4096, "pose_port")
    s = UdpStream(
        sock,
        intake.PoseIntake(cfg.network, counters),
        lambda sample, now: None,
        counters,
        "pose_superseded",
        Clock(),
        decode_budget=1000,
        keep=1000,
    )
    sender = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        burst = [b"{" + b" " * 1500 + b"}"] * 60  # bad JSON, 1.5 kB each
        send(sender, s, burst)
        s._on_readable()
        read = accounted(counters)
        assert 0 < read < 60
        send(sender, s, [b"{}"])  # the next datagram carries the drop count
        s._on_readable()
        assert counters.kernel_dropped == 60 - read
        assert accounted(counters) + counters.kernel_dropped == 61
    finally:
        sender.close()
        s.close()
