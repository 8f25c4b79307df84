"""The output speed the bench sets and measures the speed difference with (bench/dspeed.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench.dspeed import WindowSpeed
from bench.run import run_sequence
from drivers.base import ENCODER_CPR
from recordings import EventKind, read

NS = 1_000_000_000


def _counts(rpm: float, t_s: float) -> int:
    """Whole counts a shaft at rpm has turned by t_s (as the encoder reports them)."""
    return math.floor(rpm / 60.0 * ENCODER_CPR * t_s)


def test_window_speed_resolves_a_fraction_of_the_drivers_count() -> None:
    w = WindowSpeed(0.05, ENCODER_CPR)
    assert math.isnan(w.rpm)
    rpm = 495.8  # between two of the 10 ms window's 1.46 rpm levels (495.12, 496.58)
    for k in range(200):  # 1 ms ticks
        w.update(k * 1_000_000, _counts(rpm, k * 1e-3))
    # One count over the 50 ms window is 60 / (4096 x 0.05) = 0.29 rpm.
    assert w.rpm == pytest.approx(rpm, abs=60.0 / (ENCODER_CPR * 0.05))
    # It keeps the window only: a step in speed is read in full once it fills.
    t0, c0 = 0.2, _counts(rpm, 0.2)
    for k in range(1, 80):
        t = t0 + k * 1e-3
        w.update(round(t * NS), c0 + _counts(480.0, t - t0))
    assert w.rpm == pytest.approx(480.0, abs=0.3)
    with pytest.raises(ValueError, match="both > 0"):
        WindowSpeed(0.0, ENCODER_CPR)


SEQ = """
[sequence]
name = "dspeed"
[steps]
stable_settle_s = 0.1
hold_s = 0.2
cool_down_s = 0.05
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [25.0, 35.0, 55.0]
"""


def test_the_valve_fires_at_the_speed_difference_asked(tmp_path: Path) -> None:
    seq = tmp_path / "seq.toml"
    seq.write_text(SEQ, encoding="utf-8")
    res = run_sequence(seq, "sim", out=tmp_path / "run.mcap", notify=[].append)
    assert res.outcome.exit_code == 0, res.outcome.status
    rec = read(tmp_path / "run.mcap")
    fires = [e.t_ns for e in rec.events if e.kind is EventKind.step and e.name == "fire"]
    sleeve, dog = rec.plant["sleeve_speed_rpm"], rec.plant["dog_speed_rpm"]
    rows = sorted(rec.results, key=lambda r: r.t_ns)
    assert len(rows) == len(fires) == 3
    for row, t_fire in zip(rows, fires, strict=True):
        asked = row.values["dspeed_rpm"]
        # What the bench measured at firing, and what the plant really had: both within
        # 0.5 rpm of the difference asked (following the 10 ms encoder speed, the drive's
        # setpoint flipped by its 1.46 rpm count and the valve fired 1.0-1.1 rpm off).
        assert abs(row.values["dspeed_at_fire_rpm"] - asked) < 0.5, row.values
        i = int(np.searchsorted(sleeve.t_ns, t_fire))
        true = sleeve.values[i] - dog.values[i]
        assert abs(true - asked) < 0.5, (asked, true)
