"""Controller datagrams and the mapping to per-side commands."""

import json
import math

import numpy as np
import pytest

from cafe.config.models import ControllerMappingConfig
from cafe.errors import ProtocolError
from cafe.io.controller import (
    ControllerMapper,
    ControllerRaw,
    ControllerSample,
    decode_controller,
    encode_controller,
    radial_deadzone,
)

CFG = ControllerMappingConfig()  # on 0.6, off 0.4, grip 0.5, dead-zone 0.1, A/X view, B/Y engage


@pytest.mark.parametrize("seed", range(10))
def test_round_trip(seed):
    rng = np.random.default_rng(seed)
    sides = {}
    for side in ("left", "right")[: 1 + seed % 2]:
        sides[side] = ControllerRaw(
            trigger=float(rng.uniform()),
            grip=float(rng.uniform()),
            stick=rng.uniform(-1, 1, 2),
            stick_click=bool(rng.integers(2)),
            primary=bool(rng.integers(2)),
            secondary=bool(rng.integers(2)),
        )
    s = decode_controller(encode_controller(seed, 0.25 * seed, sides), t_arrival=9.0)
    assert (s.seq, s.t, s.t_arrival) == (seed, 0.25 * seed, 9.0)
    assert set(s.sides) == set(sides)
    for side, raw in sides.items():
        got = s.sides[side]
        assert (got.trigger, got.grip) == (raw.trigger, raw.grip)
        np.testing.assert_array_equal(got.stick, raw.stick)
        assert (got.stick_click, got.primary, got.secondary) == (
            raw.stick_click,
            raw.primary,
            raw.secondary,
        )


SIDE = {
    "trigger": 0.0,
    "grip": 0.0,
    "stick": [0, 0],
    "stick_click": False,
    "primary": False,
    "secondary": False,
}


def _msg(**side_overrides):
    side = {**SIDE, **side_overrides}
    side = {k: v for k, v in side.items() if v is not KeyError}
    return json.dumps({"v": 1, "seq": 0, "t": 0.0, "left": side}, separators=(",", ":")).encode()


@pytest.mark.parametrize(
    "data",
    [
        pytest.param(_msg(trigger=1.01), id="trigger>1"),
        pytest.param(_msg(trigger=-0.01), id="trigger<0"),
        pytest.param(_msg(grip=2), id="grip>1"),
        pytest.param(_msg(stick=[1.5, 0]), id="stick-x>1"),
        pytest.param(_msg(stick=[0, -1.01]), id="stick-y<-1"),
        pytest.param(_msg(stick=[0]), id="stick-short"),
        pytest.param(_msg(stick=[0, 0, 0]), id="stick-long"),
        pytest.param(_msg(primary=1), id="button-int"),
        pytest.param(_msg(secondary="true"), id="button-string"),
        pytest.param(_msg(trigger=True), id="trigger-bool"),
        pytest.param(_msg(grip=KeyError), id="grip-missing"),
        pytest.param(_msg(stick_click=KeyError), id="button-missing"),
        pytest.param(_msg().replace(b'"trigger":0.0', b'"trigger":NaN'), id="trigger-NaN"),
        pytest.param(_msg().replace(b'"v":1', b'"v":2'), id="v2"),
        pytest.param(b'{"v":1,"seq":0,"t":0,"left":3}', id="side-number"),
        pytest.param(b"not json", id="not-json"),
    ],
)
def test_bad_datagrams_raise(data):
    with pytest.raises(ProtocolError):
        decode_controller(data)


def test_boundary_values_are_accepted():
    s = decode_controller(_msg(trigger=1, grip=0, stick=[-1, 1]))
    assert s.sides["left"].trigger == 1.0


def _raw(**kw) -> ControllerSample:
    return ControllerSample(0, 0.0, {"right": ControllerRaw(**kw)}, t_arrival=kw.pop("t", 0.0))


def _run(cfg, key, values):
    m = ControllerMapper(cfg)
    return [m.update(_raw(**{key: v}))["right"] for v in values]


@pytest.mark.parametrize(
    ("triggers", "expected"),
    [
        pytest.param([0.0, 0.61, 0.5, 0.41, 0.39], [0, 1, 1, 1, 0], id="on-hold-off"),
        pytest.param([0.6, 0.6000001], [0, 1], id="on-is-strictly-above"),
        pytest.param([0.9, 0.4, 0.3999], [1, 1, 0], id="off-is-strictly-below"),
        pytest.param([0.5, 0.55, 0.45], [0, 0, 0], id="start-inside-band-is-off"),
        pytest.param([1.0, 0.0, 0.5, 1.0], [1, 0, 0, 1], id="full-swings"),
    ],
)
def test_trigger_hysteresis(triggers, expected):
    assert [s.fine_held for s in _run(CFG, "trigger", triggers)] == [bool(e) for e in expected]


@pytest.mark.parametrize(
    ("presses", "edges"),
    [
        pytest.param(
            [False, True, True, False, True], [0, 1, 0, 0, 1], id="press-hold-release-press"
        ),
        pytest.param([True, True, False, True], [0, 0, 0, 1], id="held-at-start-gives-no-edge"),
        pytest.param([False, False], [0, 0], id="never"),
    ],
)
@pytest.mark.parametrize(
    ("button", "field"), [("primary", "view_edge"), ("secondary", "engage_edge")]
)
def test_rising_edges(presses, edges, button, field):
    out = _run(CFG, button, presses)
    assert [getattr(s, field) for s in out] == [bool(e) for e in edges]
    other = "engage_edge" if field == "view_edge" else "view_edge"
    assert not any(getattr(s, other) for s in out)


def test_configured_buttons_and_stick_click_unused_by_default():
    assert not any(s.view_edge or s.engage_edge for s in _run(CFG, "stick_click", [False, True]))
    cfg = ControllerMappingConfig(view_toggle="stick_click", engage_toggle="primary")
    assert [s.view_edge for s in _run(cfg, "stick_click", [False, True])] == [False, True]
    assert [s.engage_edge for s in _run(cfg, "primary", [False, True])] == [False, True]


def test_missing_side_forgets_button_history_and_reset():
    m = ControllerMapper(CFG)
    m.update(_raw(secondary=False))
    assert m.update(ControllerSample(1, 0.0, {})) == {}
    assert not m.update(_raw(secondary=True))["right"].engage_edge  # unknown previous state
    m.update(_raw(secondary=False, trigger=0.9))
    m.reset()
    out = m.update(_raw(secondary=True, trigger=0.5))["right"]
    assert not out.engage_edge and not out.fine_held


@pytest.mark.parametrize(
    ("grip", "closed"),
    [
        pytest.param(0.0, False, id="open"),
        pytest.param(0.5, False, id="at-threshold"),
        pytest.param(0.51, True, id="closed"),
    ],
)
def test_grip(grip, closed):
    assert _run(CFG, "grip", [grip])[0].grip_closed is closed


@pytest.mark.parametrize(
    ("stick", "expected"),
    [
        pytest.param([0.0, 0.0], [0.0, 0.0], id="centre"),
        pytest.param([0.1, 0.0], [0.0, 0.0], id="at-deadzone"),
        pytest.param([0.05, -0.08], [0.0, 0.0], id="inside"),
        pytest.param([1.0, 0.0], [1.0, 0.0], id="full-right"),
        pytest.param([0.0, -1.0], [0.0, -1.0], id="full-down"),
        pytest.param([0.55, 0.0], [0.5, 0.0], id="half"),
        pytest.param([1.0, 1.0], [math.sqrt(0.5), math.sqrt(0.5)], id="corner-clipped"),
    ],
)
def test_deadzone(stick, expected):
    np.testing.assert_allclose(radial_deadzone(np.array(stick), 0.1), expected, atol=1e-12)
    out = _run(CFG, "stick", [np.array(stick)])[0].stick
    np.testing.assert_allclose(out, expected, atol=1e-12)


def test_deadzone_is_continuous_and_bounded():
    rng = np.random.default_rng(0)
    for _ in range(500):
        s = rng.uniform(-1, 1, 2)
        out = radial_deadzone(s, 0.2)
        assert np.all(np.abs(out) <= 1.0)
        near = radial_deadzone(s * (1 + 1e-9), 0.2)
        assert np.linalg.norm(out - near) < 1e-6
        if np.linalg.norm(out) > 0:  # direction kept
            np.testing.assert_allclose(out / np.linalg.norm(out), s / np.linalg.norm(s))


def test_arrival_time_propagates():
    m = ControllerMapper(CFG)
    s = ControllerSample(0, 0.0, {"left": ControllerRaw()}, t_arrival=4.25)
    assert m.update(s)["left"].t == 4.25
