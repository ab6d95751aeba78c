"""Errors of the control package (set-up only; the hot loop returns `ControlStatus`)."""

from cafe.errors import CafeError


class ControlSetupError(CafeError):
    """The controller cannot be built (bad model, bad parameters, OSQP set-up failure)."""
