"""Config loading, derived values and the `cafe config show` command."""

import io
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from cafe.config import DEFAULT_CONFIG, load_config
from cafe.errors import ConfigError
from cafe.robot.frames import derive, scale_vector


def test_shipped_config_is_the_full_system(cfg):
    assert cfg.retarget.mode == "coarse_to_fine"
    assert cfg.vis.layout == "situated"


@pytest.mark.parametrize(
    ("r_C", "r_H", "d_C", "d_H", "expected"),
    [
        pytest.param(
            0.855, 0.62, 0.693, 0.38, [0.855 / 0.62, 0.693 / 0.38, 0.855 / 0.62], id="dC/dH>rC/rH"
        ),
        pytest.param(0.855, 0.62, 0.40, 0.38, [0.855 / 0.62] * 3, id="dC/dH<rC/rH"),
        pytest.param(0.8, 0.8, 0.5, 0.5, [1.0, 1.0, 1.0], id="equal"),
        pytest.param(
            0.855, 0.55, 1.2, 0.30, [0.855 / 0.55, 4.0, 0.855 / 0.55], id="small-operator"
        ),
    ],
)
def test_scale_vector_eq1(r_C, r_H, d_C, d_H, expected):
    np.testing.assert_allclose(scale_vector(r_C, r_H, d_C, d_H), expected, rtol=1e-12)


def test_derived_frames(cfg, derived):
    for side in ("left", "right"):
        fr = derived.arms[side]
        # w axes are aligned with the world; w is the joint-2 centre, 0.333 m up link0 z.
        np.testing.assert_allclose(fr.T_world_w.rotation, np.eye(3), atol=1e-12)
        z_ab = fr.T_world_ab.rotation[:, 2]
        np.testing.assert_allclose(
            fr.T_world_w.translation, fr.T_world_ab.translation + 0.333 * z_ab, atol=1e-12
        )
    d_C = np.linalg.norm(
        derived.arms["left"].T_world_w.translation - derived.arms["right"].T_world_w.translation
    )
    assert derived.d_C == pytest.approx(d_C)
    assert derived.s[1] == pytest.approx(max(derived.s[0], d_C / cfg.operator.shoulder_distance))


def _write(tmp_path: Path, mutate) -> Path:
    data = yaml.safe_load(DEFAULT_CONFIG.read_text())
    mutate(data)
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _set(path, value):
    def mutate(data):
        node = data
        for key in path[:-1]:
            node = node[key]
        node[path[-1]] = value

    return mutate


BROKEN = [
    pytest.param(
        _set(["retarget", "mode"], "fast"),
        ["retarget.mode", "'fast'", "coarse_to_fine"],
        id="bad-enum",
    ),
    pytest.param(
        _set(["robot", "arms", "left", "home_q"], [0.0, 1.0]),
        ["robot.arms.left.home_q", "7"],
        id="short-vector",
    ),
    pytest.param(
        _set(["operator", "arm_length"], -0.6),
        ["operator.arm_length", "greater than 0", "-0.6"],
        id="negative",
    ),
    pytest.param(
        _set(["network", "pose_prot"], 9000),
        ["network.pose_prot", "allowed keys", "pose_port"],
        id="typo-key",
    ),
    pytest.param(_set(["vis", "f_w"], 2.0), ["vis", "f_w", "f_e"], id="fw-not-below-fe"),
    pytest.param(
        _set(["controller", "trigger_off"], 0.9),
        ["controller", "trigger_off", "trigger_on"],
        id="hysteresis",
    ),
    pytest.param(lambda d: d["robot"].pop("arms"), ["robot.arms", "missing"], id="missing-key"),
    pytest.param(
        _set(["retarget", "max_linear_speed"], True),
        ["retarget.max_linear_speed", "expected a number", "boolean true"],
        id="bool-is-not-a-number",
    ),
    pytest.param(
        _set(["control", "rate_hz"], "500"),
        ["control.rate_hz", "expected a number", "string '500'"],
        id="string-is-not-a-number",
    ),
    pytest.param(
        _set(["control", "horizon"], 3.5),
        ["control.horizon", "expected an integer", "3.5"],
        id="float-is-not-an-int",
    ),
    pytest.param(
        _set(["vis", "mirror_left"], 1),
        ["vis.mirror_left", "expected true or false"],
        id="int-is-not-a-bool",
    ),
    pytest.param(
        _set(["network", "host"], 127),
        ["network.host", "expected a string"],
        id="int-is-not-a-string",
    ),
    pytest.param(
        _set(["network", "controller_port"], 9763),
        ["network.controller_port", "network.pose_port", "9763"],
        id="same-ports",
    ),
    pytest.param(
        _set(["control", "horizon_dt"], float("nan")),
        ["control.horizon_dt", "finite"],
        id="nan",
    ),
    pytest.param(
        _set(["service", "rt_priority"], 100),
        ["service.rt_priority", "100"],
        id="rt-priority-range",
    ),
]


@pytest.mark.parametrize(("mutate", "needles"), BROKEN)
def test_broken_config_gives_one_line(tmp_path, mutate, needles):
    path = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    msg = str(info.value)
    assert "\n" not in msg
    for needle in needles:
        assert needle in msg, msg


def test_invalid_yaml_names_the_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("robot:\n  arms: [1, 2\n")
    with pytest.raises(ConfigError, match="line"):
        load_config(path)


def _cafe(*args):
    return subprocess.run(
        [sys.executable, "-m", "cafe.cli", *args], capture_output=True, text=True, timeout=120
    )


def test_config_show_json_on_shipped_config(cfg, derived):
    res = _cafe("config", "show", "--json", "--config", str(DEFAULT_CONFIG))
    assert res.returncode == 0, res.stderr
    data = json.loads(res.stdout)
    np.testing.assert_allclose(data["derived"]["s"], derived.s, atol=1e-6)
    assert data["derived"]["d_C"] == pytest.approx(derived.d_C, abs=1e-6)
    assert set(data["derived"]["arms"]["left"]) >= {"T_ab_w", "T_world_ab", "T_world_w"}
    assert data["retarget"]["mode"] == "coarse_to_fine"


@pytest.mark.parametrize(("mutate", "needles"), BROKEN[:5])
def test_config_show_broken_exits_2_without_traceback(tmp_path, mutate, needles):
    path = _write(tmp_path, mutate)
    res = _cafe("config", "show", "--config", str(path))
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    assert needles[0] in lines[0]


def test_missing_file(tmp_path):
    res = _cafe("config", "show", "--config", str(tmp_path / "nope.yaml"))
    assert res.returncode == 2 and "cannot read" in res.stderr


def test_derive_with_other_operator(cfg):
    from cafe.config.models import OperatorConfig

    der = derive(cfg, OperatorConfig(arm_length=0.7, shoulder_distance=0.45))
    assert der.s[0] == pytest.approx(cfg.robot.reach / 0.7)


@pytest.mark.parametrize(
    ("text", "key", "expected"),
    [
        pytest.param("rate_hz: 500", "rate_hz", 500.0, id="int-into-float"),
        pytest.param("time_limit: 8e-4", "time_limit", 8e-4, id="yaml12-exponent-without-dot"),
        pytest.param("time_limit: 1.5E-3", "time_limit", 1.5e-3, id="exponent-with-dot"),
        pytest.param(
            "brake_acceleration: [7, 3.75, 5, 6.25, 7.5, 10, 10]",
            "brake_acceleration",
            [7.0, 3.75, 5.0, 6.25, 7.5, 10.0, 10.0],
            id="ints-in-a-list",
        ),
    ],
)
def test_strict_types_still_take_what_yaml_means(tmp_path, text, key, expected):
    base = yaml.safe_load(DEFAULT_CONFIG.read_text())
    path = tmp_path / "ok.yaml"
    # The key written as text, so the YAML reader (not yaml.safe_dump) decides its type.
    path.write_text(yaml.safe_dump({"robot": base["robot"]}) + "control:\n  " + text + "\n")
    value = getattr(load_config(path).control, key)
    assert value == pytest.approx(expected)
    assert all(isinstance(v, float) for v in np.atleast_1d(value))


def test_non_string_key_is_named(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text(DEFAULT_CONFIG.read_text() + "\n1: x\n")
    with pytest.raises(ConfigError, match="key 1 must be a string"):
        load_config(path)


def test_not_utf8_is_one_line(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_bytes(b"robot:\n  name: caf\xe9\n")
    with pytest.raises(ConfigError, match=r"not a UTF-8 text file \(byte 0xe9 at offset 18\)"):
        load_config(path)


def _stdin(monkeypatch, data: bytes) -> None:
    monkeypatch.setattr(sys, "stdin", io.TextIOWrapper(io.BytesIO(data)))


def test_config_read_from_standard_input_is_the_same_config(cfg, monkeypatch):
    """`--config -`: how `cafe serve` hands its exact config to the perception process."""
    _stdin(monkeypatch, json.dumps(cfg.model_dump(mode="json")).encode())
    assert load_config("-") == cfg


@pytest.mark.parametrize(
    ("data", "needle"),
    [
        pytest.param(b"robot:\n  arms: [1, 2\n", "in <stdin>: line 3", id="invalid-yaml"),
        pytest.param(b"", "in <stdin>: the top level must be a mapping", id="empty"),
        pytest.param(b"robot: caf\xe9\n", "in <stdin>: not a UTF-8 text file", id="not-utf8"),
    ],
)
def test_a_bad_config_on_standard_input_is_one_line_naming_it(monkeypatch, data, needle):
    _stdin(monkeypatch, data)
    with pytest.raises(ConfigError) as info:
        load_config("-")
    assert needle in str(info.value) and "\n" not in str(info.value)


def test_no_standard_input_at_all_is_a_config_error(monkeypatch):
    monkeypatch.setattr(sys, "stdin", None)  # as Python sets it when fd 0 is closed
    with pytest.raises(ConfigError, match="cannot read <stdin>"):
        load_config("-")


def test_config_show_reads_standard_input(derived):
    res = subprocess.run(
        [sys.executable, "-m", "cafe.cli", "config", "show", "--json", "--config", "-"],
        input=DEFAULT_CONFIG.read_text(),
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["derived"]["d_C"] == pytest.approx(derived.d_C, abs=1e-6)
