"""Preallocated rolling statistics for the hot loop (no allocation per sample)."""

from __future__ import annotations

import numpy as np


class RollingStats:
    """The last `capacity` samples of one quantity in a ring buffer.

    `add` is O(1) and allocation-free; percentiles are computed on demand (status line,
    30 Hz state message), never on the hot path.
    """

    __slots__ = ("_buf", "_n", "_i", "total", "_scratch")

    def __init__(self, capacity: int = 2500) -> None:
        self._buf = np.zeros(capacity)
        self._scratch = np.zeros(capacity)
        self._n = 0
        self._i = 0
        self.total = 0
        """Samples added since creation (not capped by the capacity)."""

    def add(self, value: float) -> None:
        self._buf[self._i] = value
        self._i += 1
        if self._i == self._buf.shape[0]:
            self._i = 0
        if self._n < self._buf.shape[0]:
            self._n += 1
        self.total += 1

    def __len__(self) -> int:
        return self._n

    def values(self) -> np.ndarray:
        return self._buf[: self._n] if self._n < self._buf.shape[0] else self._buf

    def percentile(self, p: float) -> float:
        return self.percentiles((p,))[0]

    def percentiles(self, ps) -> tuple[float, ...]:
        """The percentiles `ps` [0–100] of the window, as `np.percentile` (linear
        interpolation) computes them, from one in-place partition of a scratch copy: a
        third of `np.percentile`'s cost on 5000 samples (it runs on the control thread)."""
        n = self._n
        if n == 0:
            return tuple(0.0 for _ in ps)
        a = self._scratch[:n]
        a[:] = self.values()
        pos = [p / 100.0 * (n - 1) for p in ps]
        kth = sorted({int(np.floor(x)) for x in pos} | {int(np.ceil(x)) for x in pos})
        a.partition(kth)
        out = []
        for x in pos:
            lo = int(np.floor(x))
            hi = int(np.ceil(x))
            out.append(float(a[lo] + (a[hi] - a[lo]) * (x - lo)))
        return tuple(out)

    def max(self) -> float:
        return float(self.values().max()) if self._n else 0.0

    def mean(self) -> float:
        return float(self.values().mean()) if self._n else 0.0


class RateMeter:
    """Events per second over the last window, from event timestamps [s]."""

    __slots__ = ("_times",)

    def __init__(self, capacity: int = 1000) -> None:
        self._times = RollingStats(capacity)

    def tick(self, t: float) -> None:
        self._times.add(t)

    def rate(self) -> float:
        n = len(self._times)
        if n < 2:
            return 0.0
        v = self._times.values()
        span = float(v.max() - v.min())
        return (n - 1) / span if span > 0 else 0.0
