"""cafe: CaFe-TeleVision teleoperation server for bimanual Franka arms."""

__version__ = "0.1.0"

ARMS: tuple[str, str] = ("left", "right")
"""Arm sides, in the order used for every per-arm array."""
