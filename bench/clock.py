"""The bench clock: virtual (steps the simulated hardware) or wall (real time).

The control loop asks ``now_ns()`` and ``wait_until(t_ns)``; with a VirtualClock waiting
is stepping the Plant, one tick at a time, so a run is deterministic and as fast as
the Plant allows. ``pace=True`` also holds each tick to real time and counts the ticks
that ran late, as the WallClock does for real hardware.
"""

from __future__ import annotations

import time
from typing import Protocol, runtime_checkable

from sim.devices import SimHardware


@runtime_checkable
class Clock(Protocol):
    """Bench time in integer nanoseconds, and a way to wait for a moment of it."""

    @property
    def tick_ns(self) -> int:
        """The control-loop period."""
        ...

    @property
    def deadline_misses(self) -> int:
        """Waits that started after their deadline (plus tolerance)."""
        ...

    def now_ns(self) -> int:
        """Bench time now."""
        ...

    def wait_until(self, t_ns: int) -> None:
        """Return once bench time has reached t_ns."""
        ...


class VirtualClock:
    """Bench time is the simulated hardware's: waiting advances it tick by tick."""

    def __init__(
        self, hw: SimHardware, *, pace: bool = False, miss_tolerance_s: float = 5e-4
    ) -> None:
        self.hw = hw
        self.pace = pace
        self._tol_ns = round(miss_tolerance_s * 1e9)
        self._wall0 = time.monotonic_ns() - hw.t_ns
        self.deadline_misses = 0

    @property
    def tick_ns(self) -> int:
        """One hardware tick."""
        return self.hw.tick_ns

    def now_ns(self) -> int:
        """The hardware's time."""
        return self.hw.t_ns

    def tick(self) -> None:
        """Advance one tick (paced to real time if asked)."""
        self.hw.tick()
        if self.pace:
            _sleep_until(self, self._wall0 + self.hw.t_ns, self._tol_ns)

    def wait_until(self, t_ns: int) -> None:
        """Step the hardware until its time reaches t_ns."""
        hw = self.hw
        while hw.ticks * hw.tick_ns < t_ns:  # hw.t_ns, without the property's call
            if self.pace:
                self.tick()
            else:
                hw.tick()  # what tick() does unpaced, one call fewer each tick


class WallClock:
    """Real time from a monotonic clock, started at zero."""

    def __init__(self, tick_s: float = 1e-3, *, miss_tolerance_s: float = 5e-4) -> None:
        self._tick_ns = round(tick_s * 1e9)
        self._tol_ns = round(miss_tolerance_s * 1e9)
        self._t0 = time.monotonic_ns()
        self.deadline_misses = 0

    @property
    def tick_ns(self) -> int:
        """The control-loop period."""
        return self._tick_ns

    def now_ns(self) -> int:
        """Nanoseconds since the clock was made."""
        return time.monotonic_ns() - self._t0

    def wait_until(self, t_ns: int) -> None:
        """Sleep until t_ns; count a deadline miss when already later than the tolerance."""
        _sleep_until(self, self._t0 + t_ns, self._tol_ns)


class _Misses(Protocol):
    deadline_misses: int


def _sleep_until(clock: _Misses, wall_ns: int, tol_ns: int) -> None:
    late = time.monotonic_ns() - wall_ns
    if late > tol_ns:
        clock.deadline_misses += 1
        return
    while late < 0:
        time.sleep(-late * 1e-9)
        late = time.monotonic_ns() - wall_ns
