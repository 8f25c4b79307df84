"""Settle detection: a sample stream and operator steps become points, or reasons."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pytest

from calibration import PointsError, Step, fit_points, settle_points
from calibration.settle import read_marks_csv, read_samples_csv

RATE_HZ = 1000.0
GAIN, ZERO = 25.2, 2.005  # the hidden sensor
NOISE_V = 0.0005
TAU_S = 0.3  # the bar swings down to rest


def stream(
    masses: Sequence[float], step_s: float = 4.0, seed: int = 0, swing_v: float = 0.05
) -> tuple[np.ndarray, np.ndarray, list[Step]]:
    """Samples of a sensor stepped through the masses, each step settling exponentially."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, step_s * len(masses), 1.0 / RATE_HZ)
    v = np.empty_like(t)
    steps = []
    for i, m in enumerate(masses):
        t0 = i * step_s
        sel = (t >= t0) & (t < t0 + step_s)
        target = ZERO + m * 9.8 * 0.79 / GAIN
        tt = t[sel] - t0
        v[sel] = target + swing_v * np.exp(-tt / TAU_S) * np.cos(2 * np.pi * 3 * tt)
        steps.append(Step(t_s=t0, mass_kg=m))
    v += NOISE_V * rng.standard_normal(t.size)
    return t, v, steps


def test_settled_points_recover_the_hidden_sensor() -> None:
    masses = [0, 1, 2, 3, 4, 5, 6]
    t, v, steps = stream(masses)
    res = settle_points(t, v, steps, window_s=0.5, std_threshold_v=0.002)
    assert not res.rejected
    assert len(res.points) == 7
    for p, m in zip(res.points, masses, strict=True):
        assert p.voltage_v == pytest.approx(ZERO + m * 9.8 * 0.79 / GAIN, abs=2e-4)
        # The step's last window: by then the swing is gone and only the noise is left.
        assert p.voltage_std_v == pytest.approx(NOISE_V, rel=0.2)
        assert p.n_samples == 500
    # The swing dies out in about 1 s (50 mV * exp(-t / 0.3 s) below the threshold).
    assert all(0.3 < s < 2.5 for s in res.settle_time_s)
    fit = fit_points(list(res.points))
    assert abs(fit.coefficients[1] - GAIN) <= 2 * fit.u_coefficients[1]
    assert abs(fit.zero_v - ZERO) <= 2 * fit.u_zero_v + 1e-12


def test_unsettled_short_and_lost_steps_are_rejected_with_a_reason() -> None:
    t, v, steps = stream([0, 1, 2, 3])
    # Step 1 keeps swinging to its end; step 3 lost samples.
    sel1 = (t >= 4.0) & (t < 8.0)
    v[sel1] += 0.02 * np.sin(2 * np.pi * 2 * t[sel1])
    v[(t > 13.0) & (t < 13.1)] = np.nan
    steps = [*steps[:3], Step(t_s=11.8, mass_kg=2.5), Step(t_s=12.0, mass_kg=3)]
    res = settle_points(t, v, steps, window_s=0.5, std_threshold_v=0.002)
    reasons = {r.index: r.reason for r in res.rejected}
    assert set(reasons) == {1, 3, 4}
    assert reasons[1].startswith("not settled: the last 0.5 s window has std")
    assert "shorter than the 0.5 s settle window" in reasons[3]
    assert "non-finite samples" in reasons[4]
    assert [p.mass_kg for p in res.points] == [0, 2]


def test_unloading_steps_keep_their_series_and_known_torques_work() -> None:
    t, v, _ = stream([0, 2, 0])
    steps = [
        Step(t_s=0.0, mass_kg=0),
        Step(t_s=4.0, known_torque_nm=2 * 9.8 * 0.79, series="loading"),
        Step(t_s=8.0, mass_kg=0, series="unloading"),
    ]
    res = settle_points(t, v, steps, window_s=0.5)
    assert [p.series for p in res.points] == ["loading", "loading", "unloading"]
    assert res.points[1].known_torque_nm == pytest.approx(15.484)


@pytest.mark.parametrize(
    ("t", "v", "steps", "message"),
    [
        ([0.0, 1.0], [2.0], [Step(0.0, 0.0)], "must be 1-D, equal"),
        ([0.0, 0.0], [2.0, 2.0], [Step(0.0, 0.0)], "increase strictly"),
        ([0.0, 1.0], [2.0, 2.0], [Step(1.0, 0.0), Step(0.5, 1.0)], "marks' times"),
    ],
)
def test_bad_streams(t: list[float], v: list[float], steps: list[Step], message: str) -> None:
    with pytest.raises(PointsError, match=message):
        settle_points(t, v, steps)


def test_a_step_with_a_bad_mass_is_rejected_not_raised() -> None:
    t, v, _ = stream([0, 1])
    res = settle_points(t, v, [Step(0.0, 0.0), Step(4.0, -1.0)], window_s=0.5)
    assert len(res.points) == 1
    assert "negative" in res.rejected[0].reason


def test_samples_and_marks_files(tmp_path: Path) -> None:
    s, m = tmp_path / "s.csv", tmp_path / "m.csv"
    s.write_text("# stream\nt_s,voltage_v\n0,2.0\n0.001,nan\n0.002,2.1\n")
    t, v = read_samples_csv(s)
    assert t.tolist() == [0.0, 0.001, 0.002] and np.isnan(v[1])
    m.write_text("t_s,mass_kg,torque_nm,series\n0,0,,\n1,,10,unloading\n")
    steps = read_marks_csv(m)
    assert steps == [Step(0.0, 0.0), Step(1.0, None, 10.0, "unloading")]
    for text, message in (
        ("t_s,mass_kg,torque_nm\n0,1,2\n", "give exactly one"),
        ("t_s,mass_kg\n,1\n", "column t_s: empty"),
        ("t_s,mass_kg,series\n0,1,up\n", "column series"),
        ("t_s\n0\n", "need a mass_kg or torque_nm column"),
        ("t_s,mass_kg\n2,0\n1,1\n", r"m\.csv row 3, column t_s: 1 s is not after the mark"),
    ):
        m.write_text(text)
        with pytest.raises(PointsError, match=message):
            read_marks_csv(m)
