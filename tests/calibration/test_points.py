"""Points CSV reader and the checks on points: every bad input names its row and problem."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from calibration import (
    CalPoint,
    PointDefaults,
    PointsError,
    example_points_path,
    fit_points,
    read_points_csv,
)
from calibration.points import write_points_csv

GOOD = "mass_kg,voltage_v\n0,2.0\n1,2.3\n2,2.6\n3,2.9\n"


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "points.csv"
    path.write_text(text)
    return path


def test_example_reads_as_a_loading_series_on_the_0_79_m_bar() -> None:
    pts = read_points_csv(example_points_path())
    assert len(pts) == 7
    assert {p.series for p in pts} == {"loading"}
    assert pts[-1].mass_kg == 6.1
    assert pts[-1].torque_nm == pytest.approx(6.1 * 9.8 * 0.79)
    assert pts[0].origin.endswith("table-7-1.csv row 4")  # after two comments and a header


def test_optional_columns_and_defaults(tmp_path: Path) -> None:
    text = (
        "# a comment\n"
        "mass_kg,voltage_v,voltage_std_v,n_samples,series,bar_angle_deg,u_mass_kg\n"
        "0,2.0,0.001,1000,loading,,\n"
        "2,2.6,0.001,1000,loading,5,0.002\n"
        "2,2.61,0.001,1000,unloading,5,\n"
        "0,2.002,,,unloading,,\n"
    )
    pts = read_points_csv(write(tmp_path, text), PointDefaults(bar_length_m=1.0, u_mass_kg=0.01))
    assert [p.series for p in pts] == ["loading", "loading", "unloading", "unloading"]
    assert pts[1].torque_nm == pytest.approx(2 * 9.8 * 1.0 * math.cos(math.radians(5)))
    assert pts[1].u_mass_kg == 0.002 and pts[2].u_mass_kg == 0.01
    assert pts[0].n_samples == 1000 and pts[3].voltage_std_v is None


def test_a_byte_order_mark_is_not_part_of_the_first_column(tmp_path: Path) -> None:
    # Excel's "CSV UTF-8" starts the file with one.
    path = tmp_path / "bom.csv"
    path.write_bytes("\ufefftorque_nm,voltage_v\n0,2\n10,2.4\n".encode())
    pts = read_points_csv(path, PointDefaults(bar_length_m=1.0))
    assert [p.torque_nm for p in pts] == [0.0, 10.0]


def test_known_torque_column_alone(tmp_path: Path) -> None:
    pts = read_points_csv(
        write(tmp_path, "torque_nm,voltage_v,u_torque_nm\n0,2,0.01\n10,2.4,0.01\n")
    )
    assert pts[1].torque_nm == 10.0 and pts[1].mass_kg is None
    assert pts[1].u_known_torque_nm == 0.01


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("mass_kg,volts\n0,2\n", r"line 1: unknown column 'volts'"),
        ("mass_kg\n0\n", r"need a voltage_v column"),
        ("mass_kg,voltage_v\n0,2\n1,\n", r"row 3, column voltage_v: empty"),
        ("mass_kg,voltage_v\n0,2\n1,nan\n", r"row 3, column voltage_v: 'nan' is not a finite"),
        ("mass_kg,voltage_v\n0,2\n1,2.3x\n", r"row 3, column voltage_v: '2.3x' is not a number"),
        ("mass_kg,voltage_v\n0,2\n-1,2.3\n", r"row 3, column mass_kg: -1 is negative"),
        ("mass_kg,voltage_v,bar_angle_deg\n0,2,0\n1,2.3,90\n", r"row 3, column bar_angle_deg"),
        ("mass_kg,voltage_v\n0,2\n1,2.3,7\n", r"row 3: 3 fields, the header has 2"),
        ("mass_kg,voltage_v,series\n0,2,up\n", r"row 2, column series: 'up'"),
        ("mass_kg,voltage_v,n_samples\n0,2,1.5\n", r"row 2, column n_samples"),
        ("mass_kg,torque_nm,voltage_v\n1,7.8,2.3\n", r"row 2, column torque_nm: 7.8 Nm, but m g L"),
        ("# only a comment\n", r"no header row"),
        ("mass_kg,voltage_v\n", r"no data rows"),
    ],
)
def test_bad_csv_names_row_and_column(tmp_path: Path, text: str, message: str) -> None:
    path = write(tmp_path, text)
    with pytest.raises(PointsError, match=message) as info:
        read_points_csv(path)
    assert str(path) in str(info.value)


def test_thesis_torque_column_is_checked_against_m_g_l(tmp_path: Path) -> None:
    text = example_points_path().read_text().replace("38.7100", "38.9100")
    with pytest.raises(PointsError, match=r"row 9, column torque_nm: 38.91 Nm"):
        read_points_csv(write(tmp_path, text))


@pytest.mark.parametrize(
    ("text", "order", "message"),
    [
        ("mass_kg,voltage_v\n0,2.0\n1,2.3\n", 1, r"2 points; an order-1 fit needs at least 3"),
        (GOOD, 3, r"4 points; an order-3 fit needs at least 5"),
        ("mass_kg,voltage_v\n0,2.0\n0,2.01\n0,2.02\n", 1, r"1 distinct torques"),
        ("mass_kg,voltage_v\n0,2.0\n1,2.3\n2,2.3\n", 1, r"row 4: voltage 2.3 V also at .*row 3"),
        (
            "mass_kg,voltage_v\n0,2.0\n1,2.3\n2,2.2\n3,2.9\n",
            1,
            r"row 4: non-monotonic response: 15.484 Nm gives 2.2 V",
        ),
        (GOOD, 0, r"fit order 0"),
    ],
)
def test_points_that_cannot_carry_the_fit(
    tmp_path: Path, text: str, order: int, message: str
) -> None:
    with pytest.raises(PointsError, match=message):
        fit_points(read_points_csv(write(tmp_path, text)), order)


def test_repeated_torques_may_scatter_without_being_non_monotonic(tmp_path: Path) -> None:
    text = "mass_kg,voltage_v\n0,2.0\n1,2.3\n1,2.29\n2,2.6\n2,2.61\n"
    fit = fit_points(read_points_csv(write(tmp_path, text)))
    assert fit.coefficients[1] > 0


def test_unloading_is_checked_on_its_own(tmp_path: Path) -> None:
    # Unloading reads a little high (hysteresis), which mixed with loading is not monotonic
    # point by point, but each series on its own is.
    text = (
        "mass_kg,voltage_v,series\n0,2.0,loading\n1,2.3,loading\n2,2.6,loading\n"
        "2,2.601,unloading\n1,2.305,unloading\n0,2.003,unloading\n"
    )
    assert fit_points(read_points_csv(write(tmp_path, text))).hysteresis is not None


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"mass_kg": 1.0, "known_torque_nm": 2.0}, "exactly one of"),
        ({"mass_kg": 1.0, "bar_angle_deg": -90.0}, "outside"),
        ({"mass_kg": 1.0, "bar_length_m": 0.0}, "bar_length_m"),
        ({"mass_kg": 1.0, "u_mass_kg": -1.0}, "u_mass_kg"),
        ({"mass_kg": float("nan")}, "not a finite number"),
    ],
)
def test_point_validation(kwargs: dict[str, float], message: str) -> None:
    with pytest.raises(PointsError, match=message):
        CalPoint(voltage_v=2.0, **kwargs)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"bar_angle_deg": 90.0}, "bar_angle_deg = 90 is outside (-90, 90) degrees"),
        ({"bar_length_m": -0.79}, "--bar = -0.79 must be > 0"),
        ({"g_mps2": 0.0}, "g_mps2 = 0 must be > 0"),
        ({"u_bar_angle_deg": -0.5}, "u_bar_angle_deg = -0.5 must be >= 0"),
        ({"u_g_mps2": math.inf}, "u_g_mps2 = inf is not a finite number"),
    ],
)
def test_defaults_are_checked_by_their_own_names(kwargs: dict[str, float], message: str) -> None:
    # The same rules as a point's, but the message names the default (or its option).
    with pytest.raises(PointsError) as err:
        PointDefaults(**kwargs).check({"bar_length_m": "--bar"})
    assert str(err.value) == message
    PointDefaults().check()


def test_point_dict_round_trip() -> None:
    p = CalPoint(voltage_v=2.5, mass_kg=1.0, series="unloading", voltage_std_v=0.001, n_samples=9)
    assert CalPoint.from_dict(p.to_dict()) == p
    with pytest.raises(PointsError, match="unknown point fields"):
        CalPoint.from_dict({**p.to_dict(), "colour": 1})


def test_points_csv_round_trip(tmp_path: Path) -> None:
    pts = [
        *read_points_csv(example_points_path(), PointDefaults(u_mass_kg=0.001)),
        CalPoint(voltage_v=4.0, known_torque_nm=50.0, u_known_torque_nm=0.1, series="unloading"),
    ]
    path = tmp_path / "out.csv"
    write_points_csv(pts, path, comment="two\nlines")
    assert path.read_text().startswith("# two\n# lines\n")
    assert [p.to_dict() for p in read_points_csv(path)] == [p.to_dict() for p in pts]
    # Without the reference columns the reader's defaults supply the bar.
    write_points_csv(pts, path, with_reference=False)
    back = read_points_csv(path, PointDefaults(bar_length_m=1.0))
    assert back[1].torque_nm == pytest.approx(9.8) and back[-1].torque_nm == 50.0
