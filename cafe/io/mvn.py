"""Xsens MVN network streamer, message type 02 (quaternion pose) — SPEC.md §7, docs/mvn.md.

Wire format (big-endian): a 24-byte header `>6sIBBIBBBBxxH`

    ID b"MXTP02" | sample counter u32 | datagram counter u8 (bit 7 = last datagram of the
    sample, bits 0-6 = index) | item count u8 | time code u32 [ms] | character id u8 |
    body segment count u8 | prop count u8 | finger segment count u8 | 2 reserved |
    payload size u16 [bytes]

followed by `item count` items of 32 bytes: segment id i32, position 3×f32 [m] (MVN
world, Z-up: x forward, y left, z up), orientation quaternion 4×f32 [w, x, y, z].
MVN before 2019 leaves the 7 bytes after the character id unused (no counts, no payload
size); such a header is accepted when the datagram length matches the item count.

A sample may span several datagrams; `MvnReassembler` puts them back together by sample
counter with bounded memory and never delivers an older sample after a newer one.
`shoulder_frame_poses` turns the segments of a complete sample into hand poses in the
shoulder frames `sh_i` (hand relative to that side's upper-arm origin, in T8 axes), which
does not change when the whole body turns, and converts MVN's segment orientation
convention (identity = T-pose, protocol spec §2.6.2) to cafe's hand convention.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Mapping
from typing import NamedTuple

import numpy as np
import pinocchio as pin

from cafe.errors import ProtocolError
from cafe.io.ordering import RESTART_WINDOW, Order, SequenceGuard, u32_behind
from cafe.io.samples import SIDES, Ignored, Side
from cafe.types import QUAT_NORM_TOL, HandPose, InvalidHandPose

MVN_MAGIC = b"MXTP"
POSE_QUATERNION_TYPE = b"02"
MVN_HEADER = struct.Struct(">6sIBBIBBBBxxH")
"""The 24-byte header of every MVN network-streamer message (MVN 2019 and later)."""
HEADER_SIZE = MVN_HEADER.size
ITEM_DTYPE = np.dtype([("id", ">i4"), ("p", ">f4", (3,)), ("q", ">f4", (4,))])
"""One type-02 item: segment id, position [m], quaternion [w, x, y, z]."""
ITEM_SIZE = ITEM_DTYPE.itemsize
LAST_DATAGRAM = 0x80
"""Bit 7 of the datagram counter: this is the last datagram of its sample."""
MAX_ITEMS_PER_DATAGRAM = 255
MAX_DATAGRAMS_PER_SAMPLE = 128
BODY_SEGMENT_COUNT = 23
"""Segments of MVN's full-body model (ids 1–23); props and finger segments follow."""

SEG_PELVIS = 1
SEG_T8 = 5
SEG_RIGHT_SHOULDER = 8
SEG_RIGHT_UPPER_ARM = 9
SEG_RIGHT_FOREARM = 10
SEG_RIGHT_HAND = 11
SEG_LEFT_SHOULDER = 12
SEG_LEFT_UPPER_ARM = 13
SEG_LEFT_FOREARM = 14
SEG_LEFT_HAND = 15
UPPER_ARM: dict[Side, int] = {"left": SEG_LEFT_UPPER_ARM, "right": SEG_RIGHT_UPPER_ARM}
FOREARM: dict[Side, int] = {"left": SEG_LEFT_FOREARM, "right": SEG_RIGHT_FOREARM}
HAND: dict[Side, int] = {"left": SEG_LEFT_HAND, "right": SEG_RIGHT_HAND}
ARM_SEGMENTS: dict[Side, tuple[int, int]] = {s: (UPPER_ARM[s], HAND[s]) for s in SIDES}
"""Per side: (upper-arm segment id, hand segment id) — what retargeting uses."""
USED_SEGMENTS = frozenset({SEG_T8, *UPPER_ARM.values(), *HAND.values()})

R_MVNHAND_HAND: dict[Side, np.ndarray] = {
    "left": pin.exp3(np.array([np.pi / 2, 0.0, 0.0])),
    "right": pin.exp3(np.array([-np.pi / 2, 0.0, 0.0])),
}
"""cafe's hand frame in MVN's hand-segment frame, per side (constant).

MVN: every segment orientation is identity in the ideal T-pose (arms stretched out
sideways, palms down), so the left hand points along its segment's +y, the right along
−y. cafe: identity = arm hanging relaxed at the side (palm towards the thigh), the hand
pointing along its −z (docs/protocols.md, native JSON). Lowering the arm from the T-pose to hanging
is Rx(−90°) for the left arm and Rx(+90°) for the right, so R_sh_hand(cafe) =
R_sh_mvnhand · R_mvnhand_hand with R_mvnhand_hand = Rx(+90°) left, Rx(−90°) right
(the ∓90° of Xsens' ROS 2 client, applied on the right)."""

_U32 = 0xFFFFFFFF


class MvnHeader(NamedTuple):
    message_type: bytes
    """The two digits after b"MXTP", e.g. b"02"."""
    sample_counter: int
    datagram_counter: int
    item_count: int
    time_ms: int
    """Time code [ms]."""
    character_id: int
    body_segment_count: int | None
    """None for a pre-2019 header (unused bytes)."""
    prop_count: int | None
    finger_segment_count: int | None
    payload_size: int | None
    """[bytes]; None for a pre-2019 header."""

    @property
    def index(self) -> int:
        """Position of this datagram within its sample (datagram counter bits 0-6)."""
        return self.datagram_counter & 0x7F

    @property
    def is_last(self) -> bool:
        return bool(self.datagram_counter & LAST_DATAGRAM)

    @property
    def legacy(self) -> bool:
        """True for a pre-2019 header (no segment counts, no payload size)."""
        return self.payload_size is None


class MvnDatagram(NamedTuple):
    """One decoded type-02 datagram; `items` is a read-only view of `ITEM_DTYPE` records."""

    header: MvnHeader
    items: np.ndarray


class MvnSample(NamedTuple):
    """A complete (reassembled) type-02 sample."""

    sample_counter: int
    time_ms: int
    character_id: int
    items: np.ndarray


def decode_mvn_datagram(data) -> MvnDatagram | Ignored:
    """Decode one MVN datagram (bytes-like; its size limit is the caller's to check).

    Returns the type-02 header and items, or `Ignored` for another (well-formed ID) MVN
    message type. Raises `ProtocolError` for a wrong ID, truncation, a length that does
    not match the item count (or a 2019 payload size that does not), duplicate segment
    ids, or any non-finite number. A payload-size field that disagrees with the item
    count while the length matches is read as a pre-2019 header (those bytes unused).
    """
    n_bytes = len(data)
    if n_bytes < 6 or data[:4] != MVN_MAGIC:
        raise ProtocolError("not an MVN message")
    msg_type = bytes(data[4:6])
    if not msg_type.isdigit():
        raise ProtocolError("bad MVN message type")
    if msg_type != POSE_QUATERNION_TYPE:
        return Ignored(f"MXTP{msg_type.decode('ascii')}")
    if n_bytes < HEADER_SIZE:
        raise ProtocolError("truncated MVN header")
    (_, sc, dc, n, time_ms, char_id, n_body, n_prop, n_finger, size) = MVN_HEADER.unpack_from(
        data, 0
    )
    expected = n * ITEM_SIZE
    payload = n_bytes - HEADER_SIZE
    if payload < expected:
        raise ProtocolError("truncated MVN datagram")
    if payload > expected:
        raise ProtocolError("MVN datagram longer than its item count")
    if size == expected:
        hdr = MvnHeader(msg_type, sc, dc, n, time_ms, char_id, n_body, n_prop, n_finger, size)
    else:  # pre-2019: the 7 bytes after the character id are unused
        hdr = MvnHeader(msg_type, sc, dc, n, time_ms, char_id, None, None, None, None)
    items = np.frombuffer(data, dtype=ITEM_DTYPE, count=n, offset=HEADER_SIZE)
    if not (np.isfinite(items["p"]).all() and np.isfinite(items["q"]).all()):
        raise ProtocolError("non-finite MVN item")
    if len(np.unique(items["id"])) != n:
        raise ProtocolError("duplicate MVN segment id")
    return MvnDatagram(hdr, items)


class _Partial:
    __slots__ = ("parts", "last_index", "time_ms", "character_id")

    def __init__(self) -> None:
        self.parts: dict[int, np.ndarray] = {}
        self.last_index: int | None = None
        self.time_ms = 0
        self.character_id = 0


def _newer(a: int, b: int) -> bool:
    """Serial-number comparison of u32 counters: a is after b."""
    return u32_behind(a, b) < 0


class MvnReassembler:
    """Reassembles multi-datagram type-02 samples, keyed by sample counter.

    Memory is bounded: at most `max_pending` incomplete samples are kept (the oldest is
    evicted and counted in `dropped_partial`), and once a sample is delivered every
    incomplete older sample is dropped (also counted). Datagrams of a sample that is not
    newer than the last delivered one are counted in `stale` and dropped, so samples are
    never delivered out of order. A restarted streamer (its counter far behind) is
    recognised only on evidence (`cafe.io.ordering`: 3 consecutive samples of a new
    counter range more than `restart_window` behind), never from one stray old datagram.
    """

    def __init__(self, max_pending: int = 4, restart_window: int = RESTART_WINDOW) -> None:
        if max_pending < 1:
            raise ValueError("max_pending must be at least 1")
        self.max_pending = max_pending
        self.order = SequenceGuard(u32_behind, window=restart_window)
        self._pending: dict[int, _Partial] = {}
        self.dropped_partial = 0
        """Incomplete samples evicted or superseded [count] (never reset)."""
        self.stale = 0
        """Datagrams of already superseded samples [count] (never reset)."""

    @property
    def pending(self) -> int:
        """Number of incomplete samples held."""
        return len(self._pending)

    @property
    def restarts(self) -> int:
        """Restarted streamers recognised [count]."""
        return self.order.restarts

    def reset(self) -> None:
        """Forget every partial sample and the last delivered counter (e.g. new sender)."""
        self.dropped_partial += len(self._pending)
        self._pending.clear()
        self.order.reset()

    def add(self, dgram: MvnDatagram) -> MvnSample | None:
        """Add one datagram; returns the sample it completes, or None.

        Raises `ProtocolError` (and drops that sample) if the datagram indices of a
        sample are inconsistent (two different last datagrams, an index past the last).
        """
        hdr, items = dgram
        sc = hdr.sample_counter
        order = self.order.check(sc)
        if order is Order.LATE:
            self.stale += 1
            return None
        if order is Order.RESTART:
            self.dropped_partial += len(self._pending)
            self._pending.clear()
        idx, last = hdr.index, hdr.is_last
        if last and idx == 0 and sc not in self._pending:
            return self._deliver(MvnSample(sc, hdr.time_ms, hdr.character_id, items))
        entry = self._pending.get(sc)
        if entry is None:
            if len(self._pending) >= self.max_pending:
                del self._pending[next(iter(self._pending))]
                self.dropped_partial += 1
            entry = self._pending[sc] = _Partial()
        if idx in entry.parts:
            self.stale += 1  # duplicated datagram
            return None
        bad = (
            (last and entry.last_index is not None)
            or (last and any(i > idx for i in entry.parts))
            or (entry.last_index is not None and idx > entry.last_index)
        )
        if bad:
            del self._pending[sc]
            self.dropped_partial += 1
            raise ProtocolError("inconsistent MVN datagram counters")
        entry.parts[idx] = items.copy()  # the caller may reuse its receive buffer
        if last:
            entry.last_index = idx
            entry.time_ms = hdr.time_ms
            entry.character_id = hdr.character_id
        if entry.last_index is None or len(entry.parts) != entry.last_index + 1:
            return None
        del self._pending[sc]
        merged = np.concatenate([entry.parts[i] for i in range(entry.last_index + 1)])
        if len(np.unique(merged["id"])) != len(merged):
            self.order.accept(sc)
            raise ProtocolError("duplicate MVN segment id across datagrams")
        return self._deliver(MvnSample(sc, entry.time_ms, entry.character_id, merged))

    def _deliver(self, sample: MvnSample) -> MvnSample:
        sc = sample.sample_counter
        self.order.accept(sc)
        old = [k for k in self._pending if not _newer(k, sc)]
        for k in old:
            del self._pending[k]
        self.dropped_partial += len(old)
        return sample


def _rotation(q: np.ndarray, what: str) -> np.ndarray:
    """Rotation matrix of a wire quaternion [w, x, y, z], re-normalised within tolerance."""
    w, x, y, z = q.tolist()  # plain floats: cheaper than numpy scalars, once per pose
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not abs(n - 1.0) < QUAT_NORM_TOL:  # (nan fails too)
        raise ProtocolError(f"non-unit {what} quaternion")
    # Four floats, never a 3x3 array: pin.Quaternion(<C-ordered 3x3 ndarray>) keeps ~80 B
    # per call (pinocchio 4.1; the copy to Eigen's column-major layout leaks).
    return pin.Quaternion(w / n, x / n, y / n, z / n).toRotationMatrix()


def shoulder_frame_poses(
    segments: Mapping[int, tuple[np.ndarray, np.ndarray]], t: float = 0.0
) -> dict[Side, HandPose]:
    """Hand poses in the shoulder frames from MVN segment poses (MVN's own convention).

    `segments` maps segment id → (position [m], quaternion [w, x, y, z]) in the MVN
    world frame, orientations as MVN sends them (identity = T-pose). For each side with
    both its upper-arm and hand segment:

        p_sh_hand = R_mvn_T8ᵀ · (p_mvn_hand − p_mvn_upperarm)
        R_sh_hand = R_mvn_T8ᵀ · R_mvn_mvnhand · R_MVNHAND_HAND[side]

    A side whose segments are missing is absent. Raises `ProtocolError` without T8, when
    no side is present, for a non-unit quaternion or an invalid hand pose.
    """
    if SEG_T8 not in segments:
        raise ProtocolError("MVN sample has no T8 segment")
    R_T8_mvn = _rotation(np.asarray(segments[SEG_T8][1], float), "T8").T
    out: dict[Side, HandPose] = {}
    for side, (upper, hand) in ARM_SEGMENTS.items():
        if upper not in segments or hand not in segments:
            continue
        p_mvn_upper = np.asarray(segments[upper][0], float)
        p_mvn_hand, q_mvn_hand = (np.asarray(x, float) for x in segments[hand])
        R_mvn_mvnhand = _rotation(q_mvn_hand, "hand")
        p_sh_hand = R_T8_mvn @ (p_mvn_hand - p_mvn_upper)
        R_sh_hand = R_T8_mvn @ R_mvn_mvnhand @ R_MVNHAND_HAND[side]
        try:
            out[side] = HandPose(p_sh_hand, R_sh_hand, t)
        except InvalidHandPose as exc:
            raise ProtocolError(f"{side} hand pose rejected: {exc}") from None
    if not out:
        raise ProtocolError("MVN sample has no complete arm")
    return out


def sample_segments(
    items: np.ndarray, wanted: frozenset[int] = USED_SEGMENTS
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The `wanted` segments of a sample (default: T8, upper arms, hands) as float64
    (position [m], quaternion [w, x, y, z]) pairs."""
    p = items["p"].astype(np.float64)  # two conversions for all items, not two per item
    q = items["q"].astype(np.float64)
    return {sid: (p[k], q[k]) for k, sid in enumerate(items["id"].tolist()) if sid in wanted}


def mvn_hand_orientation(side: Side, R_sh_hand: np.ndarray) -> np.ndarray:
    """The MVN hand-segment orientation (in the same axes) of a cafe-convention hand
    orientation: R_sh_hand · R_MVNHAND_HANDᵀ (for encoders: demo operator, tests)."""
    return np.asarray(R_sh_hand, float) @ R_MVNHAND_HAND[side].T


def encode_mvn_pose(
    sample_counter: int,
    time_ms: int,
    segments: Mapping[int, tuple],
    max_items_per_datagram: int | None = None,
    character_id: int = 0,
    prop_count: int = 0,
    finger_segment_count: int = 0,
) -> list[bytes]:
    """Encode segment poses as MVN type-02 datagrams (2019 header), as MVN sends them.

    `segments` maps segment id → (position [m], quaternion [w, x, y, z]) in MVN's
    convention (identity = T-pose); items are written in ascending id order as float32.
    The header counts describe the whole sample, as MVN fills them: body segments = the
    items that are neither props nor finger segments (23 for a full body), then
    `prop_count` props and `finger_segment_count` finger segments. With
    `max_items_per_datagram` the sample is split over several datagrams (datagram
    counter = index, bit 7 on the last one). Raises `ProtocolError` for values that
    cannot be encoded.
    """
    limit = MAX_ITEMS_PER_DATAGRAM if max_items_per_datagram is None else max_items_per_datagram
    if not 1 <= limit <= MAX_ITEMS_PER_DATAGRAM:
        raise ProtocolError(f"max_items_per_datagram must be in [1, {MAX_ITEMS_PER_DATAGRAM}]")
    if not (0 <= sample_counter <= _U32 and 0 <= time_ms <= _U32 and 0 <= character_id <= 255):
        raise ProtocolError("MVN header field out of range")
    n_body = len(segments) - prop_count - finger_segment_count
    if not (0 <= n_body <= 255 and 0 <= prop_count <= 255 and 0 <= finger_segment_count <= 255):
        raise ProtocolError("MVN segment counts out of range")
    items = np.zeros(len(segments), dtype=ITEM_DTYPE)
    for k, sid in enumerate(sorted(segments)):
        p, q = segments[sid]
        if not -(2**31) <= sid < 2**31:
            raise ProtocolError("MVN segment id out of range")
        items[k] = (sid, np.asarray(p, float).reshape(3), np.asarray(q, float).reshape(4))
    chunks = [items[i : i + limit] for i in range(0, len(items), limit)] or [items]
    if len(chunks) > MAX_DATAGRAMS_PER_SAMPLE:
        raise ProtocolError("too many datagrams for one MVN sample")
    out = []
    for idx, chunk in enumerate(chunks):
        dc = idx | (LAST_DATAGRAM if idx == len(chunks) - 1 else 0)
        header = MVN_HEADER.pack(
            MVN_MAGIC + POSE_QUATERNION_TYPE,
            sample_counter,
            dc,
            len(chunk),
            time_ms,
            character_id,
            n_body,
            prop_count,
            finger_segment_count,
            len(chunk) * ITEM_SIZE,
        )
        out.append(header + chunk.tobytes())
    return out
