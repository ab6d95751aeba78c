"""MVN type-02 decoder, reassembler, shoulder-frame conversion and encoder."""

import struct

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from cafe.errors import ProtocolError
from cafe.io.mvn import (
    HEADER_SIZE,
    MVN_HEADER,
    SEG_LEFT_HAND,
    SEG_LEFT_UPPER_ARM,
    SEG_RIGHT_HAND,
    SEG_RIGHT_UPPER_ARM,
    SEG_T8,
    MvnDatagram,
    MvnReassembler,
    decode_mvn_datagram,
    encode_mvn_pose,
    sample_segments,
    shoulder_frame_poses,
)
from cafe.io.pose import PoseDecoder
from cafe.io.samples import Ignored, Pending, PoseSample


def _quat(rot: Rotation) -> np.ndarray:
    return rot.as_quat(scalar_first=True)


def random_body(rng: np.random.Generator, extra: bool = True) -> dict:
    """A plausible MVN body: T8 somewhere, upper arms ±0.19 m beside it, hands within reach."""
    R_T8 = Rotation.from_euler("z", rng.uniform(-np.pi, np.pi)) * Rotation.from_rotvec(
        rng.normal(scale=0.2, size=3)
    )
    p_T8 = np.array([rng.uniform(-2, 2), rng.uniform(-2, 2), 1.3])
    segs = {SEG_T8: (p_T8, _quat(R_T8))}
    for upper, hand, y in (
        (SEG_LEFT_UPPER_ARM, SEG_LEFT_HAND, 0.19),
        (SEG_RIGHT_UPPER_ARM, SEG_RIGHT_HAND, -0.19),
    ):
        p_upper = p_T8 + R_T8.apply([0.0, y, 0.15])
        p_hand = p_upper + R_T8.apply(rng.uniform([-0.1, -0.4, -0.6], [0.6, 0.4, 0.3]))
        segs[upper] = (p_upper, _quat(Rotation.random(random_state=rng)))
        segs[hand] = (p_hand, _quat(Rotation.random(random_state=rng)))
    if extra:  # segments the decoder does not use
        for sid in (1, 8, 10, 12, 14, 22):
            segs[sid] = (rng.normal(size=3), _quat(Rotation.random(random_state=rng)))
    return segs


def assert_same_pose(a, b, atol):
    np.testing.assert_allclose(a.p, b.p, atol=atol)
    np.testing.assert_allclose(a.R, b.R, atol=atol)


def test_known_conversion_operator_facing_left():
    # T8 yawed +90°: the operator's forward is world +y. Hand 0.5 m along world +y from the
    # upper arm = 0.5 m forward in sh. The hand hangs relaxed (MVN: the T-pose hand turned
    # by Rx(-90°) in the torso's axes) = identity in cafe's convention.
    R_T8 = Rotation.from_euler("z", 90, degrees=True)
    segs = {
        SEG_T8: ([1.0, 2.0, 1.3], _quat(R_T8)),
        SEG_LEFT_UPPER_ARM: ([0.8, 2.0, 1.4], _quat(Rotation.identity())),
        SEG_LEFT_HAND: ([0.8, 2.5, 1.1], _quat(R_T8 * Rotation.from_euler("x", -90, degrees=True))),
    }
    poses = shoulder_frame_poses(segs, t=3.0)
    assert set(poses) == {"left"}
    np.testing.assert_allclose(poses["left"].p, [0.5, 0.0, -0.3], atol=1e-12)
    np.testing.assert_allclose(poses["left"].R, np.eye(3), atol=1e-12)
    assert poses["left"].t == 3.0


@pytest.mark.parametrize("seed", range(20))
def test_invariant_to_turning_the_whole_body(seed):
    rng = np.random.default_rng(seed)
    segs = random_body(rng)
    R0 = Rotation.random(random_state=rng)
    t0 = rng.uniform(-5, 5, size=3)
    moved = {
        sid: (R0.apply(p) + t0, _quat(R0 * Rotation.from_quat(q, scalar_first=True)))
        for sid, (p, q) in segs.items()
    }
    a, b = shoulder_frame_poses(segs), shoulder_frame_poses(moved)
    assert set(a) == set(b) == {"left", "right"}
    for side in a:
        np.testing.assert_allclose(a[side].p, b[side].p, atol=1e-9)
        np.testing.assert_allclose(a[side].R, b[side].R, atol=1e-9)


@pytest.mark.parametrize("seed", range(10))
@pytest.mark.parametrize("per_datagram", [None, 1, 3, 5])
def test_round_trip(seed, per_datagram):
    rng = np.random.default_rng(100 + seed)
    segs = random_body(rng)
    sc, time_ms = int(rng.integers(0, 2**32)), int(rng.integers(0, 2**32))
    datagrams = encode_mvn_pose(sc, time_ms, segs, max_items_per_datagram=per_datagram)
    n_items = len(segs)
    assert len(datagrams) == (1 if per_datagram is None else -(-n_items // per_datagram))
    dec = PoseDecoder(max_datagram=8192)
    results = [dec.decode(d, t_arrival=7.5) for d in datagrams]
    assert all(isinstance(r, Pending) for r in results[:-1])
    sample = results[-1]
    assert isinstance(sample, PoseSample)
    assert (sample.seq, sample.t, sample.source, sample.t_arrival) == (
        sc,
        time_ms / 1000,
        "mvn",
        7.5,
    )
    expected = shoulder_frame_poses(segs)
    for side in ("left", "right"):
        assert_same_pose(sample.poses[side], expected[side], atol=2e-6)
        assert sample.poses[side].t == 7.5


def test_header_layout():
    dgram = encode_mvn_pose(0x01020304, 0x0A0B0C0D, {SEG_T8: ([0, 0, 1], [1, 0, 0, 0])})[0]
    assert MVN_HEADER.size == HEADER_SIZE == 24
    assert dgram[:6] == b"MXTP02"
    assert dgram[6:10] == bytes([1, 2, 3, 4])
    assert dgram[10] == 0x80 and dgram[11] == 1
    assert dgram[12:16] == bytes([10, 11, 12, 13])
    # character id, body segments, props, finger segments
    assert (dgram[16], dgram[17], dgram[18], dgram[19]) == (0, 1, 0, 0)
    assert struct.unpack(">H", dgram[22:24])[0] == 32 == len(dgram) - 24
    assert struct.unpack_from(">i3f4f", dgram, 24) == (5, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)


def test_header_counts_as_mvn_fills_them():
    body = {sid: ([0, 0, 1], [1, 0, 0, 0]) for sid in range(1, 23 + 2 + 40 + 1)}
    parts = encode_mvn_pose(1, 0, body, 30, prop_count=2, finger_segment_count=40)
    assert len(parts) == 3
    for d in parts:  # every datagram of the sample describes the whole sample
        assert (d[17], d[18], d[19]) == (23, 2, 40)


def _split(seed=0, sc=1, per=4):
    return encode_mvn_pose(
        sc, (10 * sc) & 0xFFFFFFFF, random_body(np.random.default_rng(seed)), per
    )


def test_two_datagram_sample_reassembles_in_any_order():
    a, b = _split(per=6)  # 11 segments → 6 + 5
    for order in ((a, b), (b, a)):
        dec = PoseDecoder()
        assert isinstance(dec.decode(order[0]), Pending)
        assert isinstance(dec.decode(order[1]), PoseSample)


def _dgram(data) -> MvnDatagram:
    d = decode_mvn_datagram(data)
    assert isinstance(d, MvnDatagram)
    return d


def test_newer_sample_drops_stale_partial_and_late_datagrams():
    r = MvnReassembler()
    old = _split(sc=1)
    new = _split(sc=2)
    assert r.add(_dgram(old[0])) is None
    for d in new[:-1]:
        assert r.add(_dgram(d)) is None
    assert r.add(_dgram(new[-1])).sample_counter == 2
    assert r.pending == 0 and r.dropped_partial == 1
    for d in old[1:]:  # late datagrams of the superseded sample
        assert r.add(_dgram(d)) is None
    assert r.stale == len(old) - 1 and r.pending == 0


def test_pending_memory_is_bounded():
    r = MvnReassembler(max_pending=3)
    for sc in range(1, 11):
        r.add(_dgram(_split(sc=sc)[0]))
        assert r.pending <= 3
    assert r.dropped_partial == 7


def test_duplicate_datagram_is_ignored():
    r = MvnReassembler()
    parts = _split()
    assert r.add(_dgram(parts[0])) is None
    assert r.add(_dgram(parts[0])) is None
    assert r.stale == 1
    for d in parts[1:-1]:
        assert r.add(_dgram(d)) is None
    assert r.add(_dgram(parts[-1])) is not None


def test_inconsistent_indices_raise_and_drop():
    r = MvnReassembler()
    parts = _split()  # 3 datagrams: idx 0, 1, 2|last
    r.add(_dgram(parts[2]))
    bogus = bytearray(parts[1])
    bogus[10] = 0x85  # index 5 claims to be last, but 2 is already last
    with pytest.raises(ProtocolError):
        r.add(_dgram(bytes(bogus)))
    assert r.pending == 0


def test_counter_wraps():
    r = MvnReassembler(restart_window=64)
    assert r.add(_dgram(_split(sc=2**32 - 1, per=255)[0])) is not None
    assert r.add(_dgram(_split(sc=0, per=255)[0])) is not None  # wrapped: newer
    assert r.add(_dgram(_split(sc=2**32 - 5, per=255)[0])) is None  # 5 behind: late
    assert r.stale == 1


def _one(sc):
    return _dgram(_split(sc=sc, per=255)[0])


def test_one_stray_old_datagram_is_not_a_restart():
    # Issue #16: one datagram delivered 1.5 s late (counter 121 behind) moved the arm back.
    r = MvnReassembler()
    for sc in range(1000, 1010):
        assert r.add(_one(sc)) is not None
    assert r.add(_one(1009 - 121)) is None
    assert r.add(_one(1010)) is not None
    assert r.add(_one(1009 - 120)) is None  # and another one later: still late
    assert (r.stale, r.restarts) == (2, 0)


def test_restart_needs_three_consecutive_samples_of_a_new_range():
    r = MvnReassembler()
    assert r.add(_one(5000)) is not None
    assert r.add(_one(1)) is None
    assert r.add(_one(2)) is None
    sample = r.add(_one(3))  # third consecutive: a restarted streamer
    assert sample is not None and sample.sample_counter == 3 and r.restarts == 1
    assert r.add(_one(4)) is not None
    assert r.add(_one(5001)) is None  # a straggler of the old streamer: late
    assert r.add(_one(5)) is not None
    assert r.add(_one(4)) is None and r.add(_one(5)) is None  # late, duplicate
    assert r.add(_one(200)) is not None  # a legitimate forward jump (e.g. after a gap)


def test_restart_evidence_is_broken_by_old_range_traffic():
    r = MvnReassembler()
    assert r.add(_one(5000)) is not None
    assert r.add(_one(1)) is None
    assert r.add(_one(2)) is None
    assert r.add(_one(5001)) is not None  # the old streamer is still alive
    assert r.add(_one(3)) is None  # run restarted from 1
    assert r.add(_one(4)) is None
    assert r.restarts == 0


def test_restart_evidence_must_be_one_coherent_range():
    r = MvnReassembler()
    assert r.add(_one(5000)) is not None
    for sc in (10, 900, 2000, 3, 4000):  # far behind, but scattered: stray datagrams
        assert r.add(_one(sc)) is None
    assert r.restarts == 0


def test_restarted_streamer_with_split_samples():
    r = MvnReassembler()
    assert r.add(_one(5000)) is not None
    delivered = []
    for sc in (1, 2, 3, 4):
        for d in _split(sc=sc, per=4):
            got = r.add(_dgram(d))
            if got is not None:
                delivered.append(got.sample_counter)
    assert delivered == [3, 4] and r.restarts == 1


def _raw(msg_id=b"MXTP02", sc=1, dc=0x80, n=None, items=b"", size=None, char=0):
    n = len(items) // 32 if n is None else n
    size = len(items) if size is None else size
    return MVN_HEADER.pack(msg_id, sc, dc, n, 0, char, n, 0, 0, size) + items


def _item(sid=5, p=(0, 0, 1), q=(1, 0, 0, 0)):
    return struct.pack(">i3f4f", sid, *p, *q)


@pytest.mark.parametrize(
    "data",
    [
        pytest.param(b"MXTP0", id="short-id"),
        pytest.param(b"MXTP02" + bytes(10), id="truncated-header"),
        pytest.param(_raw(msg_id=b"MXTPx2"), id="non-digit-type"),
        pytest.param(_raw(items=_item(), n=2), id="item-count-vs-payload-size"),
        pytest.param(_raw(items=_item() + _item(sid=6), n=1), id="length-vs-item-count"),
        pytest.param(_raw(items=_item())[:-1], id="truncated-item"),
        pytest.param(_raw(items=_item()) + b"\0", id="trailing-byte"),
        pytest.param(_raw(items=_item(p=(np.nan, 0, 0))), id="nan-position"),
        pytest.param(_raw(items=_item(q=(np.inf, 0, 0, 0))), id="inf-quaternion"),
        pytest.param(_raw(items=_item(sid=99, p=(np.nan, 0, 0))), id="nan-unused-segment"),
        pytest.param(_raw(items=_item() + _item()), id="duplicate-segment"),
    ],
)
def test_malformed_datagrams_raise(data):
    with pytest.raises(ProtocolError):
        PoseDecoder().decode(data)


@pytest.mark.parametrize("msg_id", [b"MXTP01", b"MXTP03", b"MXTP13", b"MXTP20", b"MXTP25"])
def test_other_message_types_are_ignored(msg_id):
    r = PoseDecoder().decode(_raw(msg_id=msg_id, items=b"\x01" * 40, n=3, size=7))
    assert isinstance(r, Ignored) and r.reason == msg_id.decode()


def test_other_character_is_ignored():
    body = random_body(np.random.default_rng(0))
    (d,) = encode_mvn_pose(1, 0, body, character_id=1)
    assert isinstance(PoseDecoder().decode(d), Ignored)
    assert isinstance(PoseDecoder(character_id=1).decode(d), PoseSample)


def _segs_without(*drop):
    body = random_body(np.random.default_rng(3), extra=False)
    return {k: v for k, v in body.items() if k not in drop}


def test_missing_side_is_absent():
    (d,) = encode_mvn_pose(1, 0, _segs_without(SEG_RIGHT_HAND))
    assert set(PoseDecoder().decode(d).poses) == {"left"}


@pytest.mark.parametrize(
    "segs",
    [
        pytest.param(_segs_without(SEG_T8), id="no-T8"),
        pytest.param(_segs_without(SEG_LEFT_HAND, SEG_RIGHT_UPPER_ARM), id="no-complete-arm"),
        pytest.param(
            {**_segs_without(), SEG_LEFT_HAND: ([9.0, 0, 0], [1, 0, 0, 0])}, id="hand-too-far"
        ),
        pytest.param({**_segs_without(), SEG_T8: ([0, 0, 1], [0.9, 0, 0, 0])}, id="non-unit-T8"),
        pytest.param(
            {**_segs_without(), SEG_RIGHT_HAND: ([0, 0, 1], [1, 0.1, 0, 0])}, id="non-unit-hand"
        ),
    ],
)
def test_invalid_samples_raise(segs):
    (d,) = encode_mvn_pose(1, 0, segs)
    with pytest.raises(ProtocolError):
        PoseDecoder().decode(d)


def test_decoded_items_match_encoded_float32():
    body = random_body(np.random.default_rng(5))
    (d,) = encode_mvn_pose(1, 0, body)
    segs = sample_segments(decode_mvn_datagram(d).items)
    for sid, (p, q) in segs.items():
        np.testing.assert_array_equal(p, np.float32(body[sid][0]))
        np.testing.assert_array_equal(q, np.float32(body[sid][1]))


@pytest.mark.parametrize(
    "kwargs",
    [
        {"sample_counter": -1},
        {"sample_counter": 2**32},
        {"max_items_per_datagram": 0},
        {"max_items_per_datagram": 256},
    ],
)
def test_encoder_rejects_bad_arguments(kwargs):
    args = {"sample_counter": 1, "time_ms": 0, "segments": _segs_without(), **kwargs}
    with pytest.raises(ProtocolError):
        encode_mvn_pose(**args)


def test_partial_sample_survives_receive_buffer_reuse():
    parts = _split(per=6)
    buf = bytearray(parts[0])
    dec = PoseDecoder()
    assert isinstance(dec.decode(buf), Pending)
    buf[24:] = bytes(len(buf) - 24)  # the caller overwrites its buffer
    expected = PoseDecoder()
    expected.decode(parts[0])
    a, b = dec.decode(parts[1]), expected.decode(parts[1])
    for side in ("left", "right"):
        np.testing.assert_array_equal(a.poses[side].p, b.poses[side].p)


# --------------------------------------------------------------------------------------
# Samples built from the protocol text, in MVN's own convention (not with cafe's encoder):
# big-endian header ">6sIBBIBBBBxxH", items ">i3f4f"; every segment orientation is the
# identity in the ideal T-pose (arms stretched sideways, palms down, the left arm along
# +y, the right along -y); a segment turned by R from the T-pose sends R.

_HDR_2019 = struct.Struct(">6sIBBIBBBBxxH")
_HDR_PRE_2019 = struct.Struct(">6sIBBIB7x")  # the 7 bytes after the character id unused
_ITEM = struct.Struct(">i3f4f")
_UPPER_ARM_LEN, _FOREARM_LEN = 0.30, 0.27


def _protocol_datagram(segs, sc=7, time_ms=116, char=0, legacy=False, unused=bytes(7)):
    items = b"".join(_ITEM.pack(sid, *p, *q) for sid, (p, q) in sorted(segs.items()))
    n = len(segs)
    if legacy:
        head = _HDR_PRE_2019.pack(b"MXTP02", sc, 0x80, n, time_ms, char)[:17] + unused
    else:
        head = _HDR_2019.pack(b"MXTP02", sc, 0x80, n, time_ms, char, n, 0, 0, 32 * n)
    return head + items


def _rot(axis, deg):
    return Rotation.from_euler(axis, deg, degrees=True)


_ARM_POSES = {
    # side → (upper-arm rotation, forearm+hand rotation) from the T-pose, in torso axes
    "tpose": {"left": (_rot("x", 0), _rot("x", 0)), "right": (_rot("x", 0), _rot("x", 0))},
    "hanging": {
        "left": (_rot("x", -90), _rot("x", -90)),
        "right": (_rot("x", 90), _rot("x", 90)),
    },
    "forearms_forward_palms_down": {
        "left": (_rot("x", -90), _rot("z", -90)),
        "right": (_rot("x", 90), _rot("z", 90)),
    },
}


def _protocol_body(pose, R_T8=None, p_T8=(0.3, -0.2, 1.3)):
    """T8, upper arms, forearms, hands of an operator in `pose` (MVN world, Z-up)."""
    R_T8 = R_T8 or Rotation.identity()
    p_T8 = np.asarray(p_T8, float)
    segs = {SEG_T8: (p_T8, _quat(R_T8))}
    for side, y in (("left", 1.0), ("right", -1.0)):
        R_upper, R_fore = _ARM_POSES[pose][side]
        bone = np.array([0.0, y, 0.0])  # T-pose bone direction
        p_upper = p_T8 + R_T8.apply([0.0, 0.19 * y, 0.15])
        p_elbow = p_upper + R_T8.apply((R_upper.apply(bone)) * _UPPER_ARM_LEN)
        p_wrist = p_elbow + R_T8.apply((R_fore.apply(bone)) * _FOREARM_LEN)
        ids = {"left": (13, 14, 15), "right": (9, 10, 11)}[side]
        segs[ids[0]] = (p_upper, _quat(R_T8 * R_upper))
        segs[ids[1]] = (p_elbow, _quat(R_T8 * R_fore))
        segs[ids[2]] = (p_wrist, _quat(R_T8 * R_fore))
    return segs


@pytest.fixture(scope="module")
def shipped():
    from cafe.config import load_config
    from cafe.robot.frames import derive

    cfg = load_config()
    return cfg, derive(cfg)


def _approach_in_world(shipped, side, hand):
    """The gripper approach axis (ee z) in `world` that natural mode gives for `hand`."""
    from cafe.retarget.mapping import natural_target

    cfg, der = shipped
    frames = der.arms[side]
    T_ab_ee = natural_target(
        hand.p, hand.R, der.s, frames.T_ab_w, cfg.retarget.R_hand_ee.rotation()
    )
    return (frames.T_world_ab * T_ab_ee).rotation[:, 2]


def _angle_deg(a, b):
    return np.degrees(np.arccos(np.clip(a @ b / np.linalg.norm(a) / np.linalg.norm(b), -1, 1)))


def _decode(data, **kwargs):
    sample = PoseDecoder(**kwargs).decode(data)
    assert isinstance(sample, PoseSample)
    return sample.poses


def test_tpose_sends_identity_and_points_the_hands_sideways():
    segs = _protocol_body("tpose")
    assert all(np.array_equal(q, [1, 0, 0, 0]) for _, q in segs.values())
    poses = _decode(_protocol_datagram(segs))
    # cafe's hand points along its -z: in the T-pose, outward; the palm (-y left, +y
    # right in cafe's hand axes) faces down.
    np.testing.assert_allclose(poses["left"].R @ [0, 0, -1], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(poses["right"].R @ [0, 0, -1], [0, -1, 0], atol=1e-6)
    np.testing.assert_allclose(poses["left"].R @ [0, -1, 0], [0, 0, -1], atol=1e-6)
    np.testing.assert_allclose(poses["right"].R @ [0, 1, 0], [0, 0, -1], atol=1e-6)


@pytest.mark.parametrize("yaw_deg", [0.0, 73.0, -150.0])
def test_hanging_relaxed_arms_point_both_grippers_down(shipped, yaw_deg):
    segs = _protocol_body("hanging", R_T8=_rot("z", yaw_deg))
    poses = _decode(_protocol_datagram(segs))
    for side in ("left", "right"):
        np.testing.assert_allclose(poses[side].R, np.eye(3), atol=1e-6)  # cafe's neutral
        approach = _approach_in_world(shipped, side, poses[side])
        assert _angle_deg(approach, np.array([0.0, 0.0, -1.0])) < 2.0


def test_forearms_forward_palms_down_point_both_grippers_forward(shipped):
    poses = _decode(_protocol_datagram(_protocol_body("forearms_forward_palms_down")))
    for side in ("left", "right"):
        approach = _approach_in_world(shipped, side, poses[side])
        assert _angle_deg(approach, np.array([1.0, 0.0, 0.0])) < 2.0
        # the hand is in front of the shoulder, a forearm below it
        np.testing.assert_allclose(poses[side].p[[0, 2]], [0.27, -0.30], atol=1e-6)


_MIRROR = np.diag([1.0, -1.0, 1.0])
"""Reflection in the operator's sagittal (x-z) plane."""


def _mirrored(segs):
    """The body mirrored left ↔ right: positions y → -y, orientations M R M."""
    swap = {13: 9, 14: 10, 15: 11, 9: 13, 10: 14, 11: 15}
    out = {}
    for sid, (p, q) in segs.items():
        R = _MIRROR @ Rotation.from_quat(q, scalar_first=True).as_matrix() @ _MIRROR
        out[swap.get(sid, sid)] = (_MIRROR @ p, _quat(Rotation.from_matrix(R)))
    return out


@pytest.mark.parametrize("seed", range(8))
def test_left_and_right_mirror_each_other(shipped, seed):
    rng = np.random.default_rng(seed)
    R_T8 = _rot("z", rng.uniform(-30, 30))
    segs = _protocol_body("hanging", R_T8=R_T8, p_T8=(0.0, 0.0, 1.3))
    # turn the left arm's hand somewhere random (in MVN's convention) and mirror the body
    segs[SEG_LEFT_HAND] = (
        segs[SEG_LEFT_HAND][0] + rng.uniform(-0.1, 0.1, 3),
        _quat(Rotation.random(random_state=rng)),
    )
    segs[SEG_T8] = (segs[SEG_T8][0], _quat(Rotation.identity()))
    a = _decode(_protocol_datagram(segs))
    b = _decode(_protocol_datagram(_mirrored(segs)))
    np.testing.assert_allclose(b["right"].p, _MIRROR @ a["left"].p, atol=1e-6)
    np.testing.assert_allclose(b["right"].R, _MIRROR @ a["left"].R @ _MIRROR, atol=1e-6)
    up_a = _approach_in_world(shipped, "left", a["left"])
    up_b = _approach_in_world(shipped, "right", b["right"])
    np.testing.assert_allclose(up_b, _MIRROR @ up_a, atol=1e-6)


@pytest.mark.parametrize("unused", [bytes(7), bytes(range(1, 8))], ids=["zeros", "garbage"])
@pytest.mark.parametrize("pose", list(_ARM_POSES))
def test_pre_2019_datagram_decodes_like_its_2019_twin(pose, unused):
    segs = _protocol_body(pose)
    new = _protocol_datagram(segs)
    old = _protocol_datagram(segs, legacy=True, unused=unused)
    assert len(old) == len(new) and old[:17] == new[:17] and old[17:24] != new[17:24]
    hdr_old = decode_mvn_datagram(old).header
    assert hdr_old.legacy and hdr_old.payload_size is None
    assert not decode_mvn_datagram(new).header.legacy
    a, b = _decode(new), _decode(old)
    for side in ("left", "right"):
        np.testing.assert_array_equal(a[side].p, b[side].p)
        np.testing.assert_array_equal(a[side].R, b[side].R)


def test_pre_2019_datagram_with_wrong_length_is_bad():
    old = _protocol_datagram(_protocol_body("tpose"), legacy=True)
    for data in (old[:-1], old + b"\0"):
        with pytest.raises(ProtocolError):
            PoseDecoder().decode(data)


def test_character_is_chosen_by_config():
    from cafe.config import load_config

    cfg = load_config()
    segs = _protocol_body("hanging")
    zero, one = _protocol_datagram(segs, char=0), _protocol_datagram(segs, char=1)
    default = PoseDecoder.from_network(cfg.network)
    assert isinstance(default.decode(zero), PoseSample)
    assert default.decode(one) == Ignored("MVN character 1")
    net1 = cfg.network.model_copy(update={"mvn_character": 1})
    chosen = PoseDecoder.from_network(net1)
    assert chosen.decode(zero) == Ignored("MVN character 0")
    assert isinstance(chosen.decode(_protocol_datagram(segs, sc=8, char=1)), PoseSample)


def test_other_character_is_counted_as_ignored():
    from cafe.config import load_config
    from cafe.io.intake import PoseIntake

    intake = PoseIntake(load_config().network)
    segs = _protocol_body("hanging")
    assert intake.handle(_protocol_datagram(segs, sc=1, char=2), ("127.0.0.1", 9), 0.0) is None
    assert intake.handle(_protocol_datagram(segs, sc=2, char=0), ("127.0.0.1", 9), 0.0)
    c = intake.counters
    assert (c.pose_ignored, c.pose_ok, c.pose_bad) == (1, 1, 0)


def test_encoder_agrees_with_the_protocol_text():
    segs = _protocol_body("forearms_forward_palms_down")
    (ours,) = encode_mvn_pose(7, 116, segs)
    theirs = _protocol_datagram(segs)
    assert ours[:17] == theirs[:17] and ours[20:] == theirs[20:]
    assert (ours[17], ours[18], ours[19]) == (len(segs), 0, 0)


@pytest.mark.parametrize("t", [0.0, 4.1, 15.3, 27.9, 33.3])
def test_demo_operator_sends_mvn_convention_that_decodes_to_its_script(t):
    from cafe.service import demo

    segs = demo.mvn_segments(t)
    assert sorted(segs) == list(range(1, 24))  # a full MVN body
    (data,) = encode_mvn_pose(1, int(t * 1000), segs)
    assert data[17] == 23
    poses = PoseDecoder().decode(data).poses
    for side in ("left", "right"):
        p, R = demo.hand_in_shoulder(side, t)
        np.testing.assert_allclose(poses[side].p, p, atol=2e-6)
        np.testing.assert_allclose(poses[side].R, R, atol=2e-6)
        upper, fore, hand = (
            np.asarray(segs[sid][0]) for sid in ({"left": (13, 14, 15), "right": (9, 10, 11)}[side])
        )
        assert np.linalg.norm(fore - upper) + np.linalg.norm(hand - fore) == pytest.approx(
            demo.UPPER_ARM_LENGTH + demo.FOREARM_LENGTH, abs=1e-9
        )


def _c_heap_in_use():
    """Bytes malloc'ed and not freed (glibc `mallinfo2`), or None elsewhere: sees C and
    C++ allocations that tracemalloc cannot (pinocchio's leak is one of those)."""
    import ctypes
    import ctypes.util

    class MallInfo2(ctypes.Structure):
        _fields_ = [
            (name, ctypes.c_size_t)
            for name in "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks "
            "fordblks keepcost".split()
        ]

    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        fn = libc.mallinfo2
    except (OSError, AttributeError):
        return None
    fn.restype = MallInfo2
    info = fn()
    return info.uordblks + info.hblkhd


def _growth(call, n, warmup=300):
    """(Python-heap growth by tracemalloc, C-heap growth by mallinfo2 or None) [bytes]
    over `n` calls of `call(i)`, after a warm-up, and the three lines that grew most."""
    import gc
    import tracemalloc

    for i in range(warmup):
        call(i)
    gc.collect()
    c0 = _c_heap_in_use()
    for i in range(warmup, warmup + n):
        call(i)
    gc.collect()
    c1 = _c_heap_in_use()
    tracemalloc.start()
    try:
        for i in range(warmup + n, warmup + 2 * n):  # the first pass warmed every cache
            call(i)
        gc.collect()
        before = tracemalloc.take_snapshot()
        for i in range(warmup + 2 * n, warmup + 3 * n):
            call(i)
        gc.collect()
        after = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    diff = after.compare_to(before, "lineno")
    py = sum(d.size_diff for d in diff)
    top = "; ".join(str(d) for d in diff[:3])  # where it grew most (for the message)
    return py, (None if c0 is None else c1 - c0), top


_LEAK_N = 1000
_LEAK_BUDGET = 16 * 1024
"""[bytes] over `_LEAK_N` calls: 16 B/call. The pinocchio leak of issue #16 (80 B per
pin.Quaternion(3x3) call, 2–7 calls per sample) is 160–560 KiB here."""


def test_mvn_decoding_does_not_grow_memory():
    from cafe.service import demo

    dec = PoseDecoder()
    data = bytearray(encode_mvn_pose(1, 0, demo.mvn_segments(3.0))[0])

    def decode(i):
        struct.pack_into(">I", data, 6, i + 1)  # a new sample counter each time
        assert isinstance(dec.decode(data), PoseSample)

    py, c, top = _growth(decode, _LEAK_N)
    assert py < _LEAK_BUDGET, f"Python heap grew {py} B: {top}"
    if c is not None:
        assert c < _LEAK_BUDGET, f"C heap grew {c} B"


def test_demo_operator_encoding_does_not_grow_memory():
    from cafe.service import demo

    py, c, top = _growth(lambda i: encode_mvn_pose(i, i, demo.mvn_segments(i / 60.0)), _LEAK_N // 4)
    assert py < _LEAK_BUDGET, f"Python heap grew {py} B: {top}"
    if c is not None:
        assert c < _LEAK_BUDGET, f"C heap grew {c} B"


def test_leak_detector_sees_the_pinocchio_leak():
    # The regression tests above can fail: the leaking call is visible to them.
    import pinocchio as pin

    if _c_heap_in_use() is None:
        pytest.skip("needs glibc mallinfo2")
    R = Rotation.from_euler("xyz", [0.1, 0.2, 0.3]).as_matrix()
    _, c, _ = _growth(lambda i: pin.Quaternion(R), _LEAK_N)
    if c < _LEAK_N * 40:
        pytest.skip("this pinocchio build does not leak in pin.Quaternion(3x3)")
    assert c >= _LEAK_BUDGET
