"""Coarse-to-fine retargeting (SPEC.md §3): pure functions and a per-arm state machine."""
