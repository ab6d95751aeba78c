"""Loading and validating YAML configuration files, with one-line error messages.

Types are strict: a YAML boolean or a quoted string is not a number (`max_linear_speed:
true`, `rate_hz: '500'` are refused), an integer is accepted where a float is expected,
and numbers must be finite. The YAML is validated as JSON data in pydantic's strict mode,
which is what makes YAML lists load into tuple fields while no scalar is coerced.
"""

from __future__ import annotations

import json
import math
import re
import sys
from pathlib import Path
from typing import Any

import yaml
from pydantic import ValidationError

from cafe.config.models import CafeConfig
from cafe.errors import ConfigError

DEFAULT_CONFIG = Path(__file__).resolve().parents[2] / "configs" / "curi_sim.yaml"
STDIN = "-"
"""The config path that means "read it from standard input"."""


class _Loader(yaml.SafeLoader):
    """PyYAML's safe loader, plus YAML 1.2 floats without a dot (`1e-3`, `2E5`): YAML 1.1
    reads them as strings, which strict types would then refuse."""


_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^[-+]?[0-9][0-9_]*(?:\.[0-9_]*)?[eE][-+]?[0-9]+$"),
    list("-+0123456789"),
)

_EXPECTED = {
    "float_type": "expected a number",
    "int_type": "expected an integer",
    "int_from_float": "expected an integer",
    "bool_type": "expected true or false",
    "string_type": "expected a string",
    "list_type": "expected a list",
    "tuple_type": "expected a list",
    "dict_type": "expected a mapping",
    "model_type": "expected a mapping",
    "model_attributes_type": "expected a mapping",
    "finite_number": "expected a finite number",
}


def _loc(loc: tuple[Any, ...]) -> str:
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<top level>"


def _describe(value: Any) -> str:
    """A YAML reader's name for `value`'s type, with the value."""
    if isinstance(value, bool):
        return f"the boolean {str(value).lower()}"
    if isinstance(value, str):
        return f"the string {value!r}"
    if value is None:
        return "null"
    if isinstance(value, dict):
        return "a mapping"
    if isinstance(value, list):
        return f"a list of {len(value)}"
    return repr(value)


def _allowed_keys(model: type, loc: tuple[Any, ...]) -> list[str] | None:
    """Field names valid at `loc` (the parent of an unknown key), for the error message."""
    from pydantic import BaseModel

    current: Any = model
    for part in loc[:-1]:
        if isinstance(part, int) or not (
            isinstance(current, type) and issubclass(current, BaseModel)
        ):
            if isinstance(part, str) and part in ("left", "right"):
                continue
            return None
        field = current.model_fields.get(part)
        if field is None:
            return None
        ann = field.annotation
        args = getattr(ann, "__args__", ())
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            current = ann
        elif args and isinstance(args[-1], type) and issubclass(args[-1], BaseModel):
            current = args[-1]  # dict[str, Model] or Model | None
        else:
            return None
    if isinstance(current, type) and issubclass(current, BaseModel):
        return sorted(current.model_fields)
    return None


def format_validation_error(err: ValidationError, source: str) -> str:
    """One line: where, which key, the bad value and what is allowed."""
    first = err.errors(include_url=False)[0]
    loc = tuple(first["loc"])
    key = _loc(loc)
    bad = first.get("input")
    kind = first["type"]
    if kind == "extra_forbidden":
        allowed = _allowed_keys(CafeConfig, loc)
        hint = f"; allowed keys: {', '.join(allowed)}" if allowed else ""
        msg = f"unknown key '{key}'{hint}"
    elif kind == "missing":
        msg = f"missing required key '{key}'"
    elif kind in _EXPECTED:
        msg = f"{key}: {_EXPECTED[kind]}, got {_describe(bad)}"
    else:
        text = str(first["msg"]).removeprefix("Value error, ")
        # A whole section's mapping (model-level checks) would make the line unreadable.
        got = "" if isinstance(bad, dict) else f" (got {bad!r})"
        msg = f"{key}: {text}{got}"
    more = len(err.errors()) - 1
    if more:
        msg += f" (+{more} more error{'s' if more > 1 else ''})"
    return f"config error in {source}: {msg}"


def _check_plain(node: Any, loc: tuple[Any, ...], source: str) -> None:
    """Refuse what JSON cannot carry (YAML dates, binary, sets, non-string keys, NaN),
    naming the key, so validation sees only mappings, lists, strings, numbers, booleans."""
    if isinstance(node, dict):
        for k, v in node.items():
            if not isinstance(k, str):
                where = f" under '{_loc(loc)}'" if loc else ""
                raise ConfigError(
                    f"config error in {source}: key {k!r}{where} must be a string (a name)"
                )
            _check_plain(v, (*loc, k), source)
    elif isinstance(node, (list, tuple)):
        for i, v in enumerate(node):
            _check_plain(v, (*loc, i), source)
    elif isinstance(node, float):
        if not math.isfinite(node):
            raise ConfigError(
                f"config error in {source}: {_loc(loc)}: expected a finite number, got {node}"
            )
    elif node is not None and not isinstance(node, (str, int, bool)):
        raise ConfigError(
            f"config error in {source}: {_loc(loc)}: expected a number, string, list or "
            f"mapping, got a YAML {type(node).__name__} ({node!r:.40})"
        )


def _operator_include(data: dict, base_dir: Path | None) -> dict:
    """`operator: FILE` (a string) includes an operator profile written by `cafe
    calibrate`; a relative path is relative to the including config file."""
    ref = data.get("operator")
    if not isinstance(ref, str):
        return data
    from cafe.calibrate.profile import load_operator_profile  # lazy: calibrate imports config

    path = Path(ref).expanduser()
    if not path.is_absolute() and base_dir is not None:
        path = base_dir / path
    return {**data, "operator": load_operator_profile(path).model_dump()}


def config_from_dict(data: Any, source: str = "<dict>", base_dir: Path | None = None) -> CafeConfig:
    """Validate plain data (as YAML or JSON would give) in strict mode; `base_dir`
    resolves a relative `operator: FILE` include."""
    if not isinstance(data, dict):
        raise ConfigError(
            f"config error in {source}: the top level must be a mapping with keys "
            f"{', '.join(CafeConfig.model_fields)}, got {_describe(data)}"
        )
    data = _operator_include(data, base_dir)
    _check_plain(data, (), source)
    try:
        return CafeConfig.model_validate_json(json.dumps(data), strict=True)
    except ValidationError as err:
        raise ConfigError(format_validation_error(err, source)) from None


def load_config(path: str | Path | None = None, operator: str | Path | None = None) -> CafeConfig:
    """Read and validate a YAML config; raises `ConfigError` with a one-line message.

    `path`: a YAML (or JSON) file; None: the shipped config; `-` (`STDIN`): standard input,
    read to its end. `cafe serve` hands its exact config to the perception process that
    way, so no file is left behind when the service is killed.
    `operator`: an operator profile file (`cafe calibrate --out`) that replaces the
    config's `operator` section.
    """
    if path is not None and str(path) == STDIN:
        name, base_dir = "<stdin>", Path.cwd()
        try:
            raw = sys.stdin.buffer.read()
        except (OSError, AttributeError) as exc:  # AttributeError: no stdin at all (None)
            raise ConfigError(f"config error: cannot read {name}: {exc}") from None
    else:
        file = Path(path) if path is not None else DEFAULT_CONFIG
        name, base_dir = str(file), file.parent
        try:
            raw = file.read_bytes()
        except OSError as exc:
            raise ConfigError(f"config error: cannot read {file}: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ConfigError(
            f"config error in {name}: not a UTF-8 text file (byte 0x{raw[exc.start]:02x} at "
            f"offset {exc.start}); expected a YAML file"
        ) from None
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - _Loader is a SafeLoader
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" line {mark.line + 1} column {mark.column + 1}" if mark else ""
        problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
        raise ConfigError(f"config error in {name}:{where}: invalid YAML: {problem}") from None
    except RecursionError:
        raise ConfigError(f"config error in {name}: invalid YAML: nested too deeply") from None
    cfg = config_from_dict(data, name, base_dir=base_dir)
    return cfg if operator is None else with_operator_profile(cfg, operator)


def with_operator_profile(cfg: CafeConfig, operator: str | Path) -> CafeConfig:
    """`cfg` with its `operator` section replaced by the profile file `operator`."""
    from cafe.calibrate.profile import load_operator_profile  # lazy: calibrate imports config

    return cfg.model_copy(update={"operator": load_operator_profile(operator)})
