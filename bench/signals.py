"""Per-tick readings gathered into ~100 ms signal blocks for the listeners.

The control loop appends one value per scalar channel per tick (and whole sample blocks
for the 10 kHz torque channels); every ``flush_ticks`` ticks each channel goes out as one
SignalBlock. Gathering here keeps the per-tick cost to array stores, not objects.
"""

from __future__ import annotations

from array import array
from collections.abc import Callable, Sequence

import numpy as np

from recordings import SignalBlock


class ChannelBuffer:
    """Scalar channels sampled once per tick, and block channels of any length."""

    def __init__(
        self,
        scalars: Sequence[tuple[str, str, bool]],
        blocks: Sequence[tuple[str, str]],
        emit: Callable[[SignalBlock], None],
        flush_ticks: int = 100,
    ) -> None:
        self._names = [n for n, _, _ in scalars]
        self._width = len(self._names)
        self._units = {n: u for n, u, _ in scalars}
        self._plant = {n: p for n, _, p in scalars}
        self._n = flush_ticks
        self._t: list[int] = []
        # Every tick's values, row after row, as doubles: cheaper to extend than arrays, and
        # cheaper to turn into one than a list of rows.
        self._v = array("d")
        self._blocks: dict[str, tuple[str, list[np.ndarray], list[np.ndarray]]] = {
            n: (u, [], []) for n, u in blocks
        }
        self._emit = emit

    @property
    def names(self) -> list[str]:
        """Scalar channel names, in the order ``add`` takes their values."""
        return list(self._names)

    def add(self, t_ns: int, values: Sequence[float]) -> None:
        """One tick of every scalar channel, in ``names`` order."""
        if len(values) != self._width:
            raise ValueError(f"ChannelBuffer.add: {len(values)} values for {self._width} channels")
        self._t.append(t_ns)
        self._v.extend(values)
        if len(self._t) == self._n:
            self.flush()

    def add_block(self, name: str, t_ns: np.ndarray, values: np.ndarray) -> None:
        """Samples of a block channel that arrived this tick."""
        if t_ns.size:
            _, ts, vs = self._blocks[name]
            ts.append(t_ns)
            vs.append(values)

    def flush(self) -> None:
        """Send what has been gathered, one SignalBlock per channel."""
        if self._t:
            t = np.array(self._t, dtype=np.int64)
            # One row per channel, each row contiguous (the recorder keeps them).
            cols = np.frombuffer(self._v, dtype=np.float64).reshape(len(t), self._width).T.copy()
            for j, name in enumerate(self._names):
                self._emit(SignalBlock(name, self._units[name], t, cols[j], self._plant[name]))
            self._t = []
            self._v = array("d")
        for name, (unit, ts, vs) in self._blocks.items():
            if ts:
                self._emit(SignalBlock(name, unit, np.concatenate(ts), np.concatenate(vs)))
                ts.clear()
                vs.clear()
