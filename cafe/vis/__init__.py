"""Situated wrist views: the `anchors` message (SPEC.md §6–7). Pure, synchronous math."""

from cafe.vis.anchors import (
    EYES,
    R_U_C,
    Z_MIN,
    AnchorComputer,
    anchor_to_pixel,
    build_anchors,
    p_u_from_eye,
    project_to_plane,
)
from cafe.vis.views import VisError, WristViews

__all__ = [
    "EYES",
    "R_U_C",
    "Z_MIN",
    "AnchorComputer",
    "VisError",
    "WristViews",
    "anchor_to_pixel",
    "build_anchors",
    "p_u_from_eye",
    "project_to_plane",
]
