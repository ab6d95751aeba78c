"""Coarse-to-fine retargeting (SPEC.md §3): pure functions and a per-arm state machine."""

from cafe.retarget.arm import ArmRetargeter
from cafe.retarget.modes import Mode

__all__ = ["ArmRetargeter", "Mode"]
