"""Limits as data: warning, alarm and trip levels watched every tick.

A level is reported once when the quantity crosses into it (and again only after it has
come back below the warning level), so a signal that sits at a level does not flood the
log. A trip is latched: the run goes to the safe state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bench.sequence import Limit, Limits

LEVELS = ("warning", "alarm", "trip")


@dataclass(frozen=True, slots=True)
class Crossing:
    """A quantity entering a level."""

    quantity: str
    level: str  # "warning", "alarm" or "trip"
    value: float
    threshold: float

    def describe(self) -> str:
        """One line for the log and the run status."""
        return f"{self.quantity} {self.value:.4g} over its {self.level} level {self.threshold:g}"


class LimitMonitor:
    """Check each quantity against its levels; report new crossings."""

    def __init__(self, limits: Limits) -> None:
        self._limits: dict[str, Limit] = {
            name: getattr(limits, name) for name in type(limits).model_fields
        }
        self._level: dict[str, int] = dict.fromkeys(self._limits, -1)  # highest level reported
        self._lowest = {
            name: min(
                (x for x in (lim.warning, lim.alarm, lim.trip) if x is not None), default=math.inf
            )
            for name, lim in self._limits.items()
        }
        self.tripped: Crossing | None = None
        # -1: never checked (a magnitude is >= 0), so the every-tick update stays one test.
        self.worst: dict[str, float] = dict.fromkeys(self._limits, -1.0)

    def largest(self) -> dict[str, float]:
        """The largest magnitude checked of each quantity, NaN for one never checked."""
        return {q: v if v >= 0.0 else math.nan for q, v in self.worst.items()}

    def check(self, quantity: str, value: float) -> list[Crossing]:
        """Check one value (its magnitude); return the levels newly crossed, lowest first."""
        v = abs(value)
        if v > self.worst[quantity]:
            self.worst[quantity] = v
        if v <= self._lowest[quantity] and self._level[quantity] < 0:
            return []  # the every-tick case: below every level, nothing reported before
        lim = self._limits[quantity]
        if not math.isfinite(v):
            return []
        levels = (lim.warning, lim.alarm, lim.trip)
        now = -1
        for i, thr in enumerate(levels):
            if thr is not None and v > thr:
                now = i
        prev = self._level[quantity]
        if now <= prev:
            if now == -1 and prev >= 0 and prev < 2:
                self._level[quantity] = -1  # back below warning: report anew next time
            return []
        out = [
            Crossing(quantity, LEVELS[i], v, levels[i])  # type: ignore[arg-type]
            for i in range(prev + 1, now + 1)
            if levels[i] is not None
        ]
        self._level[quantity] = now
        if now == 2 and self.tripped is None:
            self.tripped = out[-1]
        return out

    def level(self, quantity: str) -> float | None:
        """The trip level of a quantity (None when it has none)."""
        return self._limits[quantity].trip
