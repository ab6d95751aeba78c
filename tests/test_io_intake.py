"""The per-datagram intake pipelines (lock → size → decode → count)."""

import numpy as np
from test_io_mvn import random_body  # tests/ is on sys.path (rootdir-relative import)

from cafe.config.models import ControllerMappingConfig, NetworkConfig
from cafe.io.controller import ControllerRaw, encode_controller
from cafe.io.counters import Counters
from cafe.io.intake import ControllerIntake, PoseIntake
from cafe.io.mvn import encode_mvn_pose
from cafe.io.native import encode_native_pose
from cafe.io.samples import PoseSample

A = ("127.0.0.1", 40000)
B = ("127.0.0.1", 40001)
NET = NetworkConfig(max_datagram=1024)


def test_pose_intake_counts_every_datagram_once():
    c = Counters()
    intake = PoseIntake(NET, c)
    body = random_body(np.random.default_rng(0))
    parts = encode_mvn_pose(1, 0, body, max_items_per_datagram=4)
    assert intake.handle(parts[0], A, 0.0) is None  # pending
    assert intake.handle(b"garbage", A, 0.01) is None
    assert intake.handle(encode_native_pose(1, 0, {}), B, 0.02) is None  # rejected source
    assert intake.handle(b"MXTP13" + bytes(18), A, 0.03) is None  # ignored type
    assert intake.handle(b"{" + b" " * 2000 + b"}", A, 0.04) is None  # oversized
    for d in parts[1:-1]:
        assert intake.handle(d, A, 0.05) is None
    sample = intake.handle(parts[-1], A, 0.06)
    assert isinstance(sample, PoseSample) and set(sample.poses) == {"left", "right"}
    assert sample.poses["left"].t == 0.06
    assert (c.pose_ok, c.pose_bad, c.pose_ignored, c.rejected_sources, c.oversized) == (
        len(parts),
        2,
        1,
        1,
        1,
    )
    assert intake.last_error


def test_new_sender_resets_the_reassembler():
    c = Counters()
    intake = PoseIntake(NET, c)
    body = random_body(np.random.default_rng(1))
    parts = encode_mvn_pose(500, 0, body, max_items_per_datagram=4)
    intake.handle(parts[0], A, 0.0)
    # A goes silent; B takes over with a restarted (lower) sample counter
    (single,) = encode_mvn_pose(3, 0, body)
    assert isinstance(intake.handle(single, B, 2.0), PoseSample)
    assert c.mvn_partial_dropped == 1


def test_controller_intake_maps_and_resets_on_new_sender():
    c = Counters()
    intake = ControllerIntake(NET, ControllerMappingConfig(), c)

    def dgram(seq, secondary):
        return encode_controller(seq, 0.0, {"left": ControllerRaw(secondary=secondary)})

    assert not intake.handle(dgram(0, False), A, 0.0)["left"].engage_edge
    assert intake.handle(dgram(1, True), A, 0.02)["left"].engage_edge
    assert intake.handle(dgram(2, False), B, 0.04) is None  # locked to A
    assert intake.handle(b'{"v":2}', A, 0.06) is None
    # A silent; B takes over holding the button: unknown previous state, no edge
    assert not intake.handle(dgram(0, True), B, 2.0)["left"].engage_edge
    assert (c.controller_ok, c.controller_bad, c.rejected_sources) == (3, 1, 1)
