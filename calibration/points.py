"""Dead-weight calibration points and the CSV files that hold them.

A point is a torque applied to the sensor shaft (a mass hung on a bar, or a known torque)
and the telemetry voltage it produced, averaged over a settle window. The torque of a hung
mass is T = m g L cos(theta_bar) (thesis ch. 7.2.1). Loading and unloading points are kept
apart by their ``series`` so hysteresis and zero return can be read from them.
"""

from __future__ import annotations

import csv
import itertools
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Literal

Series = Literal["loading", "unloading"]
SERIES: tuple[Series, ...] = ("loading", "unloading")

# Table 7.1's rig: a 0.79 m bar, level, g = 9.8 m/s2 (thesis ch. 7.2.1).
TABLE_7_1_BAR_LENGTH_M = 0.79
TABLE_7_1_G_MPS2 = 9.8

# A stated torque must agree with m g L cos(theta) to this (Table 7.1 rounds to 0.1 mNm).
TORQUE_CHECK_ABS_NM = 1e-3
TORQUE_CHECK_REL = 1e-4


# The fields of a hung mass's reference besides the mass: the bar, g, and uncertainties.
_REFERENCE_FIELDS = (
    "bar_length_m",
    "bar_angle_deg",
    "g_mps2",
    "u_mass_kg",
    "u_bar_length_m",
    "u_bar_angle_deg",
    "u_g_mps2",
)


class PointsError(ValueError):
    """Calibration points that cannot be used; the message names the source, row and field."""


@dataclass(frozen=True, slots=True)
class CalPoint:
    """One settled dead-weight step: the applied torque and the voltage it produced.

    Either ``mass_kg`` (hung on a bar of ``bar_length_m`` at ``bar_angle_deg`` from level,
    under local ``g_mps2``) or ``known_torque_nm`` gives the torque. ``voltage_std_v`` is
    the standard deviation of the samples averaged into ``voltage_v`` (``n_samples`` of
    them). The ``u_*`` fields are standard uncertainties of the reference.
    """

    voltage_v: float
    mass_kg: float | None = None
    known_torque_nm: float | None = None
    bar_length_m: float = TABLE_7_1_BAR_LENGTH_M
    bar_angle_deg: float = 0.0
    g_mps2: float = TABLE_7_1_G_MPS2
    series: Series = "loading"
    voltage_std_v: float | None = None
    n_samples: int | None = None
    u_mass_kg: float = 0.0
    u_bar_length_m: float = 0.0
    u_bar_angle_deg: float = 0.0
    u_g_mps2: float = 0.0
    u_known_torque_nm: float = 0.0
    # Where the point came from, for messages ("points.csv row 5"); not part of equality.
    origin: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        where = self.origin or "calibration point"
        if (self.mass_kg is None) == (self.known_torque_nm is None):
            raise PointsError(f"{where}: give exactly one of mass_kg and known_torque_nm")
        for name in ("voltage_v", *_REFERENCE_FIELDS, "u_known_torque_nm"):
            _check_finite(where, name, getattr(self, name))
        for name in ("mass_kg", "known_torque_nm", "voltage_std_v"):
            value = getattr(self, name)
            if value is not None:
                _check_finite(where, name, value)
        if self.mass_kg is not None and self.mass_kg < 0.0:
            raise PointsError(f"{where}: mass_kg = {self.mass_kg:g} is negative (allowed: >= 0)")
        for name in _REFERENCE_FIELDS:
            problem = reference_problem(name, getattr(self, name))
            if problem:
                raise PointsError(f"{where}: {name} = {getattr(self, name):g} {problem}")
        if self.u_known_torque_nm < 0.0:
            raise PointsError(f"{where}: u_known_torque_nm must be >= 0")
        if self.voltage_std_v is not None and self.voltage_std_v < 0.0:
            raise PointsError(f"{where}: voltage_std_v = {self.voltage_std_v:g} must be >= 0")
        if self.n_samples is not None and self.n_samples < 1:
            raise PointsError(f"{where}: n_samples = {self.n_samples} must be >= 1")
        if self.series not in SERIES:
            raise PointsError(f"{where}: series = {self.series!r}; allowed: {', '.join(SERIES)}")

    @property
    def torque_nm(self) -> float:
        """Torque applied at this step: m g L cos(theta_bar), or the known torque."""
        if self.known_torque_nm is not None:
            return self.known_torque_nm
        assert self.mass_kg is not None
        # T_s = G L_bar cos(theta_bar), thesis ch. 7.2.1
        return (
            self.mass_kg
            * self.g_mps2
            * self.bar_length_m
            * math.cos(math.radians(self.bar_angle_deg))
        )

    def to_dict(self) -> dict[str, object]:
        """Return the point's fields as plain values (for calibration files)."""
        return {
            name: getattr(self, name)
            for name in _FIELDS
            if name != "origin" and getattr(self, name) is not None
        }

    @classmethod
    def from_dict(cls, data: dict[str, object], origin: str = "") -> CalPoint:
        """Build a point from ``to_dict`` output; unknown keys are an error."""
        unknown = set(data) - set(_FIELDS)
        if unknown:
            raise PointsError(f"{origin}: unknown point fields {sorted(unknown)}")
        return cls(**data, origin=origin)  # type: ignore[arg-type]


_FIELDS = tuple(CalPoint.__dataclass_fields__)


def _check_finite(where: str, name: str, value: object) -> None:
    if not isinstance(value, int | float) or isinstance(value, bool) or not math.isfinite(value):
        raise PointsError(f"{where}: {name} = {value!r} is not a finite number")


def reference_problem(name: str, value: float) -> str | None:
    """Say what is wrong with a bar, angle, g or uncertainty value (one of _REFERENCE_FIELDS).

    None when the value is usable: a finite bar length and g > 0, a bar angle inside
    (-90, 90) degrees, uncertainties >= 0.
    """
    if not math.isfinite(value):
        return "is not a finite number"
    if name == "bar_angle_deg" and not -90.0 < value < 90.0:
        return "is outside (-90, 90) degrees"
    if name in ("bar_length_m", "g_mps2") and value <= 0.0:
        return "must be > 0"
    if name.startswith("u_") and value < 0.0:
        return "must be >= 0"
    return None


@dataclass(frozen=True, slots=True)
class PointDefaults:
    """Values for the columns a points file leaves out (Table 7.1's rig by default)."""

    bar_length_m: float = TABLE_7_1_BAR_LENGTH_M
    bar_angle_deg: float = 0.0
    g_mps2: float = TABLE_7_1_G_MPS2
    u_mass_kg: float = 0.0
    u_bar_length_m: float = 0.0
    u_bar_angle_deg: float = 0.0
    u_g_mps2: float = 0.0

    def check(self, names: Mapping[str, str] | None = None) -> None:
        """Raise PointsError for a value no point could take, before any point is made.

        ``names`` maps a field to what the message calls it (a command-line option); a
        bad default would otherwise be reported at the first point that uses it.
        """
        for name in _REFERENCE_FIELDS:
            value = getattr(self, name)
            problem = reference_problem(name, value)
            if problem:
                raise PointsError(f"{(names or {}).get(name, name)} = {value:g} {problem}")

    def point(
        self,
        *,
        voltage_v: float,
        mass_kg: float | None = None,
        known_torque_nm: float | None = None,
        series: Series = "loading",
        voltage_std_v: float | None = None,
        n_samples: int | None = None,
        origin: str = "",
        overrides: dict[str, float] | None = None,
    ) -> CalPoint:
        """Make a point, taking the bar, g and uncertainties from these defaults.

        ``overrides`` holds per-point values by CSV column name (``u_torque_nm`` is the
        known torque's uncertainty).
        """
        o = overrides or {}
        common = {
            "voltage_v": voltage_v,
            "series": series,
            "voltage_std_v": voltage_std_v,
            "n_samples": n_samples,
            "origin": origin,
        }
        if mass_kg is None:
            return CalPoint(
                known_torque_nm=known_torque_nm,
                u_known_torque_nm=o.get("u_torque_nm", 0.0),
                **common,  # type: ignore[arg-type]
            )
        return CalPoint(
            mass_kg=mass_kg,
            **{k: o.get(k, getattr(self, k)) for k in _REFERENCE_FIELDS},
            **common,  # type: ignore[arg-type]
        )


# Columns that may override a PointDefaults value row by row.
_PER_ROW = (*_REFERENCE_FIELDS, "u_torque_nm")

# Columns of a points CSV. voltage_v and one of mass_kg / torque_nm are required.
FLOAT_COLUMNS = (
    "mass_kg",
    "torque_nm",
    "voltage_v",
    "voltage_std_v",
    "bar_length_m",
    "bar_angle_deg",
    "g_mps2",
    "u_mass_kg",
    "u_torque_nm",
    "u_bar_length_m",
    "u_bar_angle_deg",
    "u_g_mps2",
)
COLUMNS = (*FLOAT_COLUMNS, "n_samples", "series")


def example_points_path() -> Path:
    """Return the path of the shipped example: thesis Table 7.1 (a loading series)."""
    return Path(str(resources.files("calibration") / "data" / "table-7-1.csv"))


def read_points_csv(path: Path | str, defaults: PointDefaults | None = None) -> list[CalPoint]:
    """Read a points CSV; lines starting with '#' are comments.

    Columns (header row, any order): ``voltage_v`` and at least one of ``mass_kg`` /
    ``torque_nm``; optional ``voltage_std_v``, ``n_samples``, ``series``
    (loading | unloading, default loading), ``bar_length_m``, ``bar_angle_deg``,
    ``g_mps2`` and the standard uncertainties ``u_mass_kg``, ``u_torque_nm``,
    ``u_bar_length_m``, ``u_bar_angle_deg``, ``u_g_mps2``. An empty optional field takes
    the default. With both mass and torque given, the torque must equal m g L cos(theta).
    """
    defaults = defaults or PointDefaults()
    path, rows = read_csv_rows(path, COLUMNS, ("voltage_v", ("mass_kg", "torque_nm")))
    return [_parse_row(raw, where, defaults) for where, raw in rows]


def read_csv_rows(
    path: Path | str, columns: Sequence[str], required: Sequence[str | tuple[str, ...]]
) -> tuple[Path, list[tuple[str, dict[str, str]]]]:
    """Read a CSV with a header row into (where, {column: text}) per data row.

    Lines starting with '#' and blank lines are skipped; ``where`` is "FILE row LINE".
    Every column must be one of ``columns``; each entry of ``required`` is a column or a
    tuple of which at least one must be present.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a BOM (Excel's "CSV UTF-8") dropped
    except OSError as exc:
        raise PointsError(f"{path}: cannot read ({exc.strerror})") from None
    except UnicodeDecodeError:
        raise PointsError(f"{path}: not a UTF-8 text file") from None
    numbered = [
        (i, line)
        for i, line in enumerate(text.splitlines(), 1)
        if line.strip() and not line.startswith("#")
    ]
    if not numbered:
        raise PointsError(f"{path}: no header row (expected columns {', '.join(columns)})")
    rows = list(csv.reader(line for _, line in numbered))
    header = [h.strip() for h in rows[0]]
    head = f"{path} line {numbered[0][0]}"
    unknown = [h for h in header if h not in columns]
    if unknown:
        raise PointsError(f"{head}: unknown column {unknown[0]!r}; allowed: {', '.join(columns)}")
    if len(set(header)) != len(header):
        raise PointsError(f"{head}: a column appears twice")
    for need in required:
        options = (need,) if isinstance(need, str) else need
        if not set(options) & set(header):
            raise PointsError(f"{head}: need a {' or '.join(options)} column")
    out = []
    for (line_no, _), row in zip(numbered[1:], rows[1:], strict=True):
        where = f"{path} row {line_no}"
        if len(row) != len(header):
            raise PointsError(f"{where}: {len(row)} fields, the header has {len(header)}")
        out.append((where, dict(zip(header, row, strict=True))))
    if not out:
        raise PointsError(f"{path}: no data rows")
    return path, out


def float_fields(
    raw: dict[str, str], where: str, skip: Sequence[str] = ("series", "n_samples")
) -> dict[str, float]:
    """Parse the non-empty fields of a row as finite floats; errors name row and column."""
    values: dict[str, float] = {}
    for col, text in raw.items():
        text = text.strip()
        if col in skip or not text:
            continue
        try:
            v = float(text)
        except ValueError:
            raise PointsError(f"{where}, column {col}: {text!r} is not a number") from None
        if not math.isfinite(v):
            raise PointsError(f"{where}, column {col}: {text!r} is not a finite number")
        values[col] = v
    return values


def parse_series(raw: dict[str, str], where: str) -> Series:
    """Return the row's series (default loading); an unknown name is an error."""
    series = raw.get("series", "").strip() or "loading"
    if series not in SERIES:
        raise PointsError(f"{where}, column series: {series!r}; allowed: {', '.join(SERIES)}")
    return series


def _parse_row(raw: dict[str, str], where: str, d: PointDefaults) -> CalPoint:
    values = float_fields(raw, where)
    if "voltage_v" not in values:
        raise PointsError(f"{where}, column voltage_v: empty")
    if "mass_kg" not in values and "torque_nm" not in values:
        raise PointsError(f"{where}, columns mass_kg/torque_nm: both empty")
    if values.get("mass_kg", 0.0) < 0.0:
        raise PointsError(f"{where}, column mass_kg: {values['mass_kg']:g} is negative")
    angle = values.get("bar_angle_deg", d.bar_angle_deg)
    if not -90.0 < angle < 90.0:
        raise PointsError(f"{where}, column bar_angle_deg: {angle:g} is outside (-90, 90) degrees")
    series = parse_series(raw, where)
    n_text = raw.get("n_samples", "").strip()
    try:
        n_samples = int(n_text) if n_text else None
    except ValueError:
        raise PointsError(f"{where}, column n_samples: {n_text!r} is not an integer") from None
    point = d.point(
        voltage_v=values["voltage_v"],
        mass_kg=values.get("mass_kg"),
        known_torque_nm=None if "mass_kg" in values else values["torque_nm"],
        series=series,
        voltage_std_v=values.get("voltage_std_v"),
        n_samples=n_samples,
        origin=where,
        overrides={k: values[k] for k in _PER_ROW if k in values},
    )
    if "torque_nm" in values and point.mass_kg is not None:
        stated, computed = values["torque_nm"], point.torque_nm
        if abs(stated - computed) > TORQUE_CHECK_ABS_NM + TORQUE_CHECK_REL * abs(computed):
            raise PointsError(
                f"{where}, column torque_nm: {stated:g} Nm, but m g L cos(theta) = "
                f"{computed:.6g} Nm (m = {point.mass_kg:g} kg, g = {point.g_mps2:g} m/s2, "
                f"L = {point.bar_length_m:g} m, theta = {point.bar_angle_deg:g} deg)"
            )
    return point


def check_points(points: Sequence[CalPoint], order: int, source: str = "points") -> None:
    """Raise PointsError if the points cannot carry a fit of ``order``.

    Checks: enough points (order + 2, so one degree of freedom is left for the scatter),
    enough distinct torques (order + 1), no voltage repeated with another torque, and a
    monotonic response within each series.
    """
    if order < 1:
        raise PointsError(f"{source}: fit order {order}; allowed: 1 or more")
    need = order + 2
    if len(points) < need:
        raise PointsError(
            f"{source}: {len(points)} points; an order-{order} fit needs at least {need}"
        )
    torques = {round(p.torque_nm, 9) for p in points}
    if len(torques) < order + 1:
        raise PointsError(
            f"{source}: {len(torques)} distinct torques; an order-{order} fit needs "
            f"at least {order + 1}"
        )
    by_voltage: dict[float, CalPoint] = {}
    for p in points:
        other = by_voltage.setdefault(p.voltage_v, p)
        if other is not p and not math.isclose(other.torque_nm, p.torque_nm, abs_tol=1e-9):
            raise PointsError(
                f"{p.origin or source}: voltage {p.voltage_v:g} V also at "
                f"{other.origin or 'another point'} with a different torque "
                f"({other.torque_nm:g} Nm against {p.torque_nm:g} Nm)"
            )
    for series in SERIES:
        _check_monotonic([p for p in points if p.series == series], source)


def _check_monotonic(points: Iterable[CalPoint], source: str) -> None:
    # Repeats of one torque are averaged first: a monotonic sensor may scatter within a level.
    levels: dict[float, list[CalPoint]] = {}
    for p in points:
        levels.setdefault(round(p.torque_nm, 9), []).append(p)
    ordered = sorted(levels.items())
    means = [sum(p.voltage_v for p in ps) / len(ps) for _, ps in ordered]
    steps = [b - a for a, b in itertools.pairwise(means)]
    if not steps:
        return
    sign = 1.0 if sum(steps) > 0 else -1.0
    for (_, ps), step in zip(ordered[1:], steps, strict=True):
        if step * sign <= 0.0:
            p = ps[0]
            raise PointsError(
                f"{p.origin or source}: non-monotonic response: {p.torque_nm:g} Nm gives "
                f"{p.voltage_v:g} V, not {'above' if sign > 0 else 'below'} the voltage of "
                f"the next lower torque ({p.series} series)"
            )


def write_points_csv(
    points: Iterable[CalPoint], path: Path | str, comment: str = "", with_reference: bool = True
) -> None:
    """Write points in the format ``read_points_csv`` reads (exact floats).

    Without ``with_reference`` the bar, g and uncertainty columns are left out, so the
    reader's defaults (``calibrate fit`` options) supply them.
    """
    points = list(points)
    base: tuple[str, ...] = ("mass_kg", "voltage_v", "voltage_std_v", "n_samples", "series")
    if not with_reference:
        if any(p.mass_kg is None for p in points):
            base = ("torque_nm", *base)
        cols: tuple[str, ...] = base
    else:
        cols = ("mass_kg", "torque_nm", *base[1:], *_REFERENCE_FIELDS, "u_torque_nm")
    lines = [f"# {line}" for line in comment.splitlines()] + [",".join(cols)]
    for p in points:
        row: dict[str, object] = {
            **{k: getattr(p, k) for k in ("mass_kg", "voltage_v", "voltage_std_v", "n_samples")},
            # A mass's torque depends on the bar: without the bar columns it is left out.
            "torque_nm": p.torque_nm if with_reference or p.mass_kg is None else None,
            "series": p.series,
        }
        if p.mass_kg is not None:
            row.update({k: getattr(p, k) for k in _REFERENCE_FIELDS})
        else:
            row["u_torque_nm"] = p.u_known_torque_nm
        lines.append(",".join(_cell(row.get(c)) for c in cols))
    Path(path).write_text("\n".join(lines) + "\n", encoding="utf-8")


def _cell(value: object) -> str:
    # repr: the shortest text that reads back as the same float.
    return "" if value is None else value if isinstance(value, str) else repr(value)
