"""Calibration files: round trip, content hash, the Calibration protocol, range, age."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from calibration import (
    Calibration,
    CalibrationFile,
    CalibrationFileError,
    LinearCalibration,
    age_warning,
    checked_torque_nm,
    example_points_path,
    fit_points,
    from_fit,
    load_calibration,
    read_points_csv,
)

WHEN = dt.datetime(2026, 3, 1, 12, 0, tzinfo=dt.UTC)


def make(order: int = 1, operator: str = "op", when: dt.datetime = WHEN) -> CalibrationFile:
    pts = read_points_csv(example_points_path())
    return from_fit(
        fit_points(pts, order), pts, sensor_id="ati-2000", operator=operator, created=when
    )


@pytest.mark.parametrize("order", [1, 2])
def test_round_trip_keeps_content_and_id(tmp_path: Path, order: int) -> None:
    cal = make(order)
    path = tmp_path / "cal.json"
    cal.save(path)
    back = load_calibration(path)
    assert back == cal
    assert back.id == cal.id
    assert back.id.startswith("sha256:") and len(back.id) == len("sha256:") + 16
    data = json.loads(path.read_text())
    assert data["id"] == cal.id
    assert data["model"]["coefficients"] == list(cal.coefficients)
    assert len(data["points"]) == 7
    assert data["valid_range_v"] == list(cal.valid_range_v)
    back.save(tmp_path / "again.json")
    assert (tmp_path / "again.json").read_text() == path.read_text()


def test_id_is_stable_and_changes_with_content() -> None:
    assert make().id == make().id
    assert make(operator="someone else").id != make().id
    assert make(when=WHEN + dt.timedelta(days=1)).id != make().id
    assert make(order=2).id != make().id


def test_edited_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "cal.json"
    make().save(path)
    data = json.loads(path.read_text())
    data["points"][3]["voltage_v"] = 2.95
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFileError, match=r"field id .* does not match the content"):
        load_calibration(path)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("sensor_id"), "missing field 'sensor_id'"),
        (lambda d: d.update(format="other"), "field format"),
        (lambda d: d.update(format_version=99), "format_version"),
        (lambda d: d["model"].update(coefficients=[1.0]), "coefficients"),
        (lambda d: d.update(valid_range_v=[3.0, 2.0]), "valid_range_v"),
        (lambda d: d["points"][0].update(mass_kg=-1.0), "negative"),
    ],
)
def test_bad_files_name_the_field(tmp_path: Path, edit, message: str) -> None:
    data = json.loads(make().to_json())
    edit(data)
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(data))
    with pytest.raises(CalibrationFileError, match=message) as info:
        load_calibration(path)
    assert str(path) in str(info.value)


def test_not_json(tmp_path: Path) -> None:
    path = tmp_path / "x.json"
    path.write_text("not json")
    with pytest.raises(CalibrationFileError, match="not a JSON calibration file"):
        load_calibration(path)
    with pytest.raises(CalibrationFileError, match="cannot read"):
        load_calibration(tmp_path / "missing.json")


def test_file_implements_the_driver_protocol() -> None:
    cal = make()
    assert isinstance(cal, Calibration)
    v = np.array([2.005, 3.0, 3.879])
    np.testing.assert_allclose(cal.torque_nm(v), 25.245077 * v - 50.332142, atol=2e-6)
    np.testing.assert_allclose(cal.voltage_v(cal.torque_nm(v)), v, rtol=1e-12)
    # The points span 2.005-3.879 V; the line reads 0 Nm, an applied torque, at 1.9937 V.
    assert cal.valid_range_v == (pytest.approx(50.332142 / 25.245077), 3.879)
    assert cal.voltage_v(np.array([0.0]))[0] == pytest.approx(cal.valid_range_v[0])


@settings(max_examples=50, derandomize=True)
@given(torque=st.floats(-20.0, 70.0))
def test_quadratic_inverse_is_monotonic_and_exact(torque: float) -> None:
    cal = make(order=2)
    v = cal.voltage_v(np.array([torque]))
    lo_t, hi_t = cal.torque_nm(np.array(cal.valid_range_v))
    if lo_t <= torque <= hi_t:
        assert cal.torque_nm(v)[0] == pytest.approx(torque, abs=1e-9)
        assert cal.valid_range_v[0] <= v[0] <= cal.valid_range_v[1]
    else:  # continued as a line with the end slope: outside the range, on the right side
        assert (v[0] < cal.valid_range_v[0]) == (torque < lo_t)


def test_quadratic_inverse_is_increasing() -> None:
    cal = make(order=2)
    v = cal.voltage_v(np.linspace(-30, 80, 500))
    assert np.all(np.diff(v) > 0)


def test_out_of_range_readings_are_flagged_not_extrapolated() -> None:
    for cal in (make(), make(order=2), LinearCalibration(range_v=(2.0, 4.0))):
        lo, hi = cal.valid_range_v
        v = np.array([lo - 0.01, lo, (lo + hi) / 2, hi, hi + 0.01, np.nan])
        got = checked_torque_nm(cal, v)
        assert got.out_of_range.tolist() == [True, False, False, False, True, True]
        assert got.any_out_of_range
        assert np.all(np.isnan(got.torque_nm[got.out_of_range]))
        np.testing.assert_allclose(got.torque_nm[1:4], cal.torque_nm(v[1:4]))
    inside = checked_torque_nm(make(), np.array([2.5, 3.0]))
    assert not inside.any_out_of_range


def test_age_warning() -> None:
    cal = make()
    assert age_warning(cal, max_age_days=365, now=WHEN + dt.timedelta(days=10)) is None
    text = age_warning(cal, max_age_days=365, now=WHEN + dt.timedelta(days=400))
    assert text is not None and "400 days old" in text and cal.id in text
    assert age_warning(cal, max_age_days=5, now=WHEN + dt.timedelta(days=10)) is not None
    future = age_warning(cal, now=WHEN - dt.timedelta(days=1))
    assert future is not None and "future" in future


def test_file_reports_the_reading_uncertainty_of_its_fit() -> None:
    pts = read_points_csv(example_points_path())
    fit = fit_points(pts)
    cal = from_fit(fit, pts, sensor_id="s", operator="o", created=WHEN)
    v = np.array([2.1, 3.5])
    np.testing.assert_allclose(cal.expanded_uncertainty_nm(v), fit.expanded_uncertainty_nm(v))
    assert cal.summary["coefficients"] == list(fit.coefficients)
