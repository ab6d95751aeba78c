"""Per-arm retargeting modes; the values are the strings sent on the wire (SPEC.md §7)."""

from __future__ import annotations

import enum


class Mode(enum.Enum):
    IDLE = "idle"
    """Not engaged: the target holds the pose it had (the measured pose at start)."""
    NATURAL = "natural"
    """Engaged, tracking the natural-mode pose (Eq. 2–3); right after engagement the target
    first converges to it at the bounded engage speed (`ArmRetargeter.converging`)."""
    FINE = "fine"
    """Joystick-assisted mode (trigger held, Eq. 4–6): position natural, orientation from
    the stick."""
    RECOVERING = "recovering"
    """Trigger released: orientation SLERPs back to natural alignment at ω_rec."""
    RELATIVE_ENGAGED = "relative_engaged"
    """Relative mode, clutch (trigger) held: target follows the hand displacement."""
    RELATIVE_IDLE = "relative_idle"
    """Relative mode engaged, clutch open: target stays."""
    HOLD = "hold"
    """Input watchdog: target frozen at the measured pose until a new valid hand pose."""
