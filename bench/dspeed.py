"""The output side's speed as the bench sets and measures the speed difference with it.

The encoder driver's speed is counts over its 10 ms window (drivers.base.Encoder), which
resolves 60 / (4096 x 0.01 s) = 1.46 rpm: fast enough for the lock-up detector, but 15 % of
a 10 rpm difference. Commanded from it, the drive's setpoint flips by one count every few
ms, and the valve fires on whichever side of the flip it is. The set_dspeed, arm and fire
steps take the output speed over `[steps] dspeed_window_s` instead (0.05 s: 0.29 rpm).
"""

from __future__ import annotations

import math
from collections import deque


class WindowSpeed:
    """Speed from cumulative encoder counts over the last window_s (NaN before two)."""

    __slots__ = ("_hist", "_rpm_per_count_ns", "_window_ns")

    def __init__(self, window_s: float, counts_per_rev: int) -> None:
        if not (window_s > 0 and counts_per_rev > 0):
            raise ValueError(f"window {window_s} s, {counts_per_rev} counts/rev: both > 0")
        self._window_ns = round(window_s * 1e9)
        self._rpm_per_count_ns = 60e9 / counts_per_rev
        self._hist: deque[tuple[int, int]] = deque()

    def update(self, t_ns: int, counts: int) -> None:
        """Add the count read at t_ns (bench clock), dropping what is older than the window."""
        hist = self._hist
        hist.append((t_ns, counts))
        t_first = t_ns - self._window_ns
        while hist[0][0] < t_first:
            hist.popleft()

    @property
    def rpm(self) -> float:
        """Counts over the window as rpm."""
        hist = self._hist
        if len(hist) < 2:
            return math.nan
        (t0, c0), (t1, c1) = hist[0], hist[-1]
        return (c1 - c0) * self._rpm_per_count_ns / (t1 - t0)
