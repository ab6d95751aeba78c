"""On-demand wrist-view visibility (paper §III-C-1, SPEC.md §6).

Layouts:
- `situated`: each side's wrist view is toggled by that side's L4/R4 button (rising edge).
  Both views start **hidden**: the paper's on-demand display shows a wrist view only when
  the operator asks for it, and a view that pops up unrequested at start would cover the
  eye view.
- `static`: both views always shown (at the configured `fixed_u` places); buttons ignored.
- `none`: no wrist views (the N-S baseline); buttons ignored.
"""

from __future__ import annotations

from collections.abc import Mapping

from cafe import ARMS
from cafe.config.models import VisConfig
from cafe.errors import CafeError
from cafe.types import ControllerSide


class VisError(CafeError):
    """Misuse of the visualization API (unknown side, bad argument)."""


def _check_side(side: str) -> None:
    if side not in ARMS:
        raise VisError(f"unknown side {side!r}, expected one of {ARMS}")


class WristViews:
    """Toggle state of the two wrist views.

    Feed it button edges with `on_view_edge(side)` (an edge already detected by the
    controller intake, `ControllerSide.view_edge`), or whole controller samples with
    `apply(controllers)`, or raw button levels with `on_button(side, pressed)`. Read the
    result with `shown(side)`. Not thread-safe (one event loop).
    """

    __slots__ = ("layout", "_toggled", "_pressed", "_last_t")

    def __init__(self, vis: VisConfig, initially_shown: bool = False) -> None:
        self.layout: str = vis.layout
        self._toggled: dict[str, bool] = {s: bool(initially_shown) for s in ARMS}
        self._pressed: dict[str, bool] = {s: False for s in ARMS}
        self._last_t: dict[str, float | None] = {s: None for s in ARMS}

    def on_view_edge(self, side: str) -> bool:
        """A rising edge of `side`'s view button: toggles that view in `situated` layout
        (no effect in `static`/`none`). Returns `shown(side)` afterwards."""
        _check_side(side)
        if self.layout == "situated":
            self._toggled[side] = not self._toggled[side]
        return self.shown(side)

    def on_button(self, side: str, pressed: bool) -> bool:
        """Raw button level of `side`'s view button; toggles on the rising edge only
        (False → True). Returns `shown(side)` afterwards."""
        _check_side(side)
        was = self._pressed[side]
        self._pressed[side] = bool(pressed)
        if pressed and not was:
            return self.on_view_edge(side)
        return self.shown(side)

    def apply(self, controllers: Mapping[str, ControllerSide | None]) -> None:
        """Consume the `view_edge` of one controller sample per side (missing sides or None
        are skipped). A sample is consumed once: passing the same sample again (same arrival
        time `t`) does not toggle twice, so the caller may hand over the latest sample at
        any rate, as long as it does not skip samples."""
        for side in ARMS:
            c = controllers.get(side)
            if c is None or self._last_t[side] == c.t:
                continue
            self._last_t[side] = c.t
            if c.view_edge:
                self.on_view_edge(side)

    def shown(self, side: str) -> bool:
        """Whether the layout and the operator's toggles ask for `side`'s view (before the
        geometric checks of `build_anchors`, e.g. a gripper behind the camera)."""
        if self.layout == "static":
            return True
        if self.layout == "none":
            return False
        return self._toggled[side]

    def set(self, side: str, on: bool) -> None:
        """Set `side`'s toggle state directly (situated layout; e.g. a UI reset)."""
        _check_side(side)
        self._toggled[side] = bool(on)

    def reset(self) -> None:
        """Back to the start state: both views hidden, no button held."""
        for s in ARMS:
            self._toggled[s] = False
            self._pressed[s] = False
            self._last_t[s] = None

    def snapshot(self) -> dict[str, bool]:
        """`shown(side)` for both sides."""
        return {s: self.shown(s) for s in ARMS}
