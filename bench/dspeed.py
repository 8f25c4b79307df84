"""The speed difference the bench records at firing: its mean over the last window.

The set_dspeed and arm steps command the drive from the encoder driver's speed (counts
over its 10 ms window, drivers.base.Encoder), which resolves 60 / (4096 x 0.01 s) =
1.46 rpm, 15 % of a 10 rpm difference. The drive follows the setpoint's one-count steps
within a few ms, so the plant holds the difference asked to a fraction of a count, but
one tick's reading of it does not (on the simulated rig the instant at firing read up
to 1.1 rpm off what the plant had). The mean of the readings over `[steps]
dspeed_window_s` before firing is what the row records: a steady speed's 10 ms counts
alternate between two levels in the proportion that puts their mean on it. The
difference, not the output speed, is averaged: the drive follows the coasting output, so
the difference does not drift with the coast. At firing the sequencer holds the drive at
the speed the motor has, not at that last setpoint.
"""

from __future__ import annotations

import math
from collections import deque


class WindowMean:
    """Mean of a tick-by-tick reading over the last window_s (NaN readings skipped)."""

    __slots__ = ("_hist", "_sum", "_window_ns")

    def __init__(self, window_s: float) -> None:
        if not window_s > 0:
            raise ValueError(f"window {window_s} s: must be > 0")
        self._window_ns = round(window_s * 1e9)
        self._hist: deque[tuple[int, float]] = deque()
        self._sum = 0.0

    def update(self, t_ns: int, value: float) -> None:
        """Add the tick's reading, dropping those older than the window."""
        hist = self._hist
        if value == value:  # not NaN
            hist.append((t_ns, value))
            self._sum += value
        t_first = t_ns - self._window_ns
        while hist and hist[0][0] <= t_first:
            self._sum -= hist.popleft()[1]

    def clear(self) -> None:
        """Forget every reading (a new engagement's difference)."""
        self._hist.clear()
        self._sum = 0.0

    @property
    def mean(self) -> float:
        """The mean of the readings in the window; NaN if none."""
        n = len(self._hist)
        if not n:
            return math.nan
        return self._sum / n  # a running sum: its rounding stays far below an rpm
