"""PUB message framing, the `state` builder and the ZeroMQ publisher."""

import json
import math
import time

import numpy as np
import pytest
import zmq

from cafe.errors import CafeError, ProtocolError
from cafe.io.counters import Counters
from cafe.io.messages import (
    STATE_COUNTERS,
    arm_state,
    decode_pub,
    encode_pub,
    loop_state,
    state_message,
)
from cafe.io.zmq_pub import Publisher, PublisherError


def _arm(mode="natural", age=12.5):
    return arm_state(
        mode,
        np.array([0.5, 0.2, 0.9]),
        np.array([0.0, 1.0, 0.0, 0.0]),
        [0.5, 0.21, 0.9],
        (0.0, 1.0, 0.0, 0.0),
        np.arange(7) * 0.1,
        np.zeros(7),
        0.08,
        age,
    )


def _state(**kw):
    return state_message(
        42,
        12.0,
        {"left": _arm(**kw), "right": _arm("idle")},
        loop_state(499.8, 120.0, 310.0, 1, 0),
        Counters(pose_ok=5, rejected_sources=2),
    )


def test_state_has_the_spec_fields():
    msg = _state()
    assert (msg["v"], msg["seq"], msg["t"]) == (1, 42, 12.0)
    arm = msg["arms"]["left"]
    assert set(arm) == {"mode", "target_world", "ee_world", "q", "tau", "gripper", "input_age_ms"}
    assert set(arm["target_world"]) == set(arm["ee_world"]) == {"p", "q"}
    assert len(arm["q"]) == len(arm["tau"]) == 7
    assert set(msg["loop"]) == {
        "rate_hz",
        "lateness_p99_us",
        "compute_p99_us",
        "missed_ticks",
        "qp_fallbacks",
    }
    assert set(STATE_COUNTERS) <= set(msg["counters"])
    assert msg["counters"]["pose_ok"] == 5 and msg["counters"]["rejected_sources"] == 2
    topic, obj = decode_pub(encode_pub("state", msg))
    assert topic == "state" and obj == json.loads(json.dumps(msg))


def test_non_finite_is_never_emitted():
    data = encode_pub("state", _state(age=math.inf))
    assert b"NaN" not in data and b"Infinity" not in data
    _, obj = decode_pub(data)
    assert obj["arms"]["left"]["input_age_ms"] is None
    data = encode_pub("x", {"a": [np.nan, np.float32(1.5), np.int64(3), np.bool_(True)]})
    assert data == b'x {"a":[null,1.5,3,true]}'


@pytest.mark.parametrize(
    "build",
    [
        pytest.param(lambda: _arm("flying"), id="unknown-mode"),
        pytest.param(
            lambda: arm_state(
                "idle", [0, 0], [1, 0, 0, 0], [0] * 3, [1, 0, 0, 0], [0] * 7, [0] * 7, 0, 0
            ),
            id="short-p",
        ),
        pytest.param(
            lambda: arm_state(
                "idle", [0] * 3, [1, 0, 0, 0], [0] * 3, [1, 0, 0, 0], [0] * 6, [0] * 7, 0, 0
            ),
            id="six-joints",
        ),
        pytest.param(
            lambda: state_message(0, 0, {"left": _arm()}, loop_state(0, 0, 0, 0, 0), Counters()),
            id="one-arm",
        ),
        pytest.param(
            lambda: state_message(0, 0, {"left": _arm(), "right": _arm()}, {}, {"pose_ok": 1}),
            id="missing-counters",
        ),
        pytest.param(lambda: encode_pub("two words", {}), id="topic-space"),
        pytest.param(lambda: encode_pub("", {}), id="topic-empty"),
        pytest.param(lambda: encode_pub("x", {1: 2}), id="non-string-key"),
        pytest.param(lambda: encode_pub("x", {"a": object()}), id="unencodable"),
        pytest.param(lambda: decode_pub(b"nospace"), id="decode-no-topic"),
        pytest.param(lambda: decode_pub(b"x {"), id="decode-bad-json"),
    ],
)
def test_errors(build):
    with pytest.raises(ProtocolError):
        build()


def test_extra_fields_are_kept():
    arm = arm_state(
        "hold", [0] * 3, [1, 0, 0, 0], [0] * 3, [1, 0, 0, 0], [0] * 7, [0] * 7, 0, 0, why="watchdog"
    )
    assert arm["why"] == "watchdog"


def test_framing_is_compact():
    assert encode_pub("anchors", {"v": 1, "wrist": {"left": {"visible": False}}}) == (
        b'anchors {"v":1,"wrist":{"left":{"visible":false}}}'
    )


def test_pub_sub_round_trip_over_tcp():
    ctx = zmq.Context.instance()
    with Publisher("tcp://127.0.0.1:*") as pub:
        assert pub.endpoint.startswith("tcp://127.0.0.1:") and not pub.endpoint.endswith(":*")
        sub = ctx.socket(zmq.SUB)
        sub.setsockopt(zmq.LINGER, 0)
        sub.setsockopt(zmq.SUBSCRIBE, b"state ")
        sub.connect(pub.endpoint)
        try:
            msg = _state()
            deadline = time.monotonic() + 10.0
            got = None
            while got is None and time.monotonic() < deadline:  # slow-joiner: resend
                pub.send("anchors", {"v": 1})  # filtered out by the subscription
                pub.send("state", msg)
                if sub.poll(50):
                    got = sub.recv()
            assert got is not None, "no message within 10 s"
            topic, obj = decode_pub(got)
            assert topic == "state" and obj["arms"]["left"]["mode"] == "natural"
            assert pub.sent >= 2
        finally:
            sub.close(linger=0)
    assert pub.closed
    assert pub.send("state", {}) is False and pub.dropped == 1
    pub.close()  # idempotent


def test_bind_error_is_a_cafe_error():
    with Publisher("tcp://127.0.0.1:*") as pub:
        with pytest.raises(PublisherError) as info:
            Publisher(pub.endpoint)
        assert isinstance(info.value, CafeError)
    with pytest.raises(PublisherError):
        Publisher("nonsense://x")


@pytest.mark.parametrize("age", [pytest.param(12.5, id="finite"), pytest.param(math.inf, id="inf")])
def test_plain_fast_path_gives_the_same_bytes(age):
    msg = _state(age=age)
    assert encode_pub("state", msg, plain=True) == encode_pub("state", msg)
    assert b"Infinity" not in encode_pub("state", msg, plain=True)
    # numpy values are still converted on the fast path (it falls back).
    odd = {"a": [np.nan, np.float32(1.5)]}
    assert encode_pub("x", odd, plain=True) == b'x {"a":[null,1.5]}'
