"""The error hierarchy. Everything cafe raises on purpose derives from `CafeError`.

Exceptions are for set-up and misconfiguration; the hot loop returns status enums.
"""


class CafeError(Exception):
    """Base of every error cafe raises on purpose."""


class ConfigError(CafeError):
    """A configuration file is missing, unreadable or invalid. The message is one line."""


class ModelError(CafeError):
    """The robot model cannot be built (missing URDF/meshes, inconsistent geometry)."""


class ProtocolError(CafeError):
    """A datagram or message does not follow the wire protocol (decoders raise it; the
    intake tasks catch it, drop the datagram and count it)."""
