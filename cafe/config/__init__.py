"""Configuration: pydantic models, YAML loading and derived values."""

from cafe.config.derived import ArmFrames, Derived, derive, scale_vector
from cafe.config.loader import DEFAULT_CONFIG, config_from_dict, load_config
from cafe.config.models import CafeConfig

__all__ = [
    "DEFAULT_CONFIG",
    "ArmFrames",
    "CafeConfig",
    "Derived",
    "config_from_dict",
    "derive",
    "load_config",
    "scale_vector",
]
