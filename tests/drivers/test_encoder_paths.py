"""The encoder's one-sample read (every tick) and its block read agree, glitches included."""

from __future__ import annotations

import numpy as np

from drivers.base import ENCODER_CPR, Encoder


class _Scripted(Encoder):
    """Counts from a script, handed over in chunks of a given size."""

    def __init__(self, t: np.ndarray, c: np.ndarray, chunk: int) -> None:
        super().__init__("enc", lambda: int(t[-1]), sample_period_s=1e-3)
        self._t, self._c, self._chunk, self._i = t, c, chunk, 0

    def _read_counts(self) -> tuple[np.ndarray, np.ndarray]:
        i, j = self._i, self._i + self._chunk
        self._i = j
        return self._t[i:j].copy(), self._c[i:j].copy()


def _script() -> tuple[np.ndarray, np.ndarray]:
    t = np.arange(1, 201, dtype=np.int64) * 1_000_000  # 1 kHz
    rpm = 600.0
    c = np.floor(t * 1e-9 * rpm / 60.0 * ENCODER_CPR).astype(np.int64)
    c[120:] += 5000  # a burst of noise pulses: more counts than 1 ms allows
    return t, c


def _drain(enc: _Scripted, n: int) -> tuple[list[np.ndarray], list[float]]:
    blocks, speeds = [], []
    while enc._i < n:
        b = enc.read()
        blocks.append(b.values)
        speeds.append(enc.speed_rpm)
    return blocks, speeds


def test_one_sample_reads_agree_with_block_reads() -> None:
    t, c = _script()
    one = _Scripted(t, c, 1)
    ten = _Scripted(t, c, 10)
    b1, s1 = _drain(one, t.size)
    b10, s10 = _drain(ten, t.size)
    assert np.array_equal(np.concatenate(b1), np.concatenate(b10))
    assert np.array_equal(np.concatenate(b1), c.astype(np.float64))
    # After each 10-sample block both have seen the same counts: the same speed.
    assert s1[9::10] == s10
    assert s1[-1] > 0.0
    h1, h10 = one.health(), ten.health()
    assert h1.glitch_count == h10.glitch_count == 1
    assert h1.samples == h10.samples == t.size
    assert one.counts == ten.counts == int(c[-1])
