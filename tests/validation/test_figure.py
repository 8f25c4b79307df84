"""docs/validation.png shows what the tables hold: the same ratios, the same verdicts."""

from __future__ import annotations

import math
from pathlib import Path

from tests.validation import unilateral as uni
from tests.validation.figure import Point, bilateral_points, draw, unilateral_points
from tests.validation.tables import PEAK_TOL, ROWS, TIME_TOL, run_all, within


def test_bilateral_points_agree_with_the_table_verdicts() -> None:
    results = run_all()
    pts = bilateral_points(results)
    assert len(pts) == 3 * len(ROWS)  # peak, time and jerk of every row
    for i, row in enumerate(ROWS):
        m = results[row]
        peak, time, jerk = pts[3 * i : 3 * i + 3]
        if m.engaged:
            assert peak.ratio == m.torque_peak_nm / row.peak
        else:  # drawn as missing, and never within
            assert math.isnan(peak.ratio) and math.isnan(time.ratio)
        assert peak.within == (m.engaged and within(m.torque_peak_nm, row.peak, PEAK_TOL))
        assert time.within == (m.engaged and within(m.engaging_time_s, row.time_s, TIME_TOL))
        assert jerk.tol is None and jerk.within is None  # shown, not held


def test_unilateral_points_hold_what_the_report_holds() -> None:
    pts = unilateral_points()
    assert [p.tol for p in pts] == [uni.tolerance(r) for r in uni.ROWS]
    for p, row in zip(pts, uni.ROWS, strict=True):
        assert math.isclose(p.ratio, uni.model_value(row) / row.thesis)


def test_a_ratio_outside_the_band_or_missing_is_not_within() -> None:
    assert Point("r", "torque_peak_nm", 1.25, 0.25).within
    assert not Point("r", "torque_peak_nm", 1.26, 0.25).within
    assert not Point("r", "torque_peak_nm", 0.74, 0.25).within
    assert not Point("r", "engaging_time_s", math.nan, 0.25).within  # did not engage


def test_draw_writes_a_png(tmp_path: Path) -> None:
    out = tmp_path / "v.png"
    pts = [Point("a", "torque_peak_nm", 1.1, 0.25), Point("a", "max_jerk_mps3", 3.0, None)]
    draw(pts, [Point("b", "engaging_time_s", math.nan, 0.25)], out)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert out.stat().st_size > 10_000
