"""Calibration files: a fit, its uncertainty, range, provenance and raw points, as JSON.

JSON, not TOML: the standard library writes it as well as reads it (tomllib only reads),
floats survive a round trip exactly (shortest repr), and one canonical serialisation
(sorted keys, no spaces) gives a content hash that does not depend on formatting. The
file's ``id`` is ``sha256:`` + the first 16 hex digits of that hash over every field but
``id`` itself; loading a file whose content no longer matches its id is an error.
"""

from __future__ import annotations

import datetime as dt
import hashlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from calibration import poly
from calibration.fit import COVERAGE_K, FitResult
from calibration.points import CalPoint, PointsError

FloatArray = npt.NDArray[np.float64]

FORMAT = "harpoon-bench/torque-calibration"
FORMAT_VERSION = 1
DEFAULT_MAX_AGE_DAYS = 365.0


class CalibrationFileError(ValueError):
    """A calibration file that cannot be used; the message names the file and field."""


@dataclass(frozen=True, slots=True)
class CalibrationFile:
    """A stored calibration; implements calibration.transfer.Calibration."""

    sensor_id: str
    operator: str
    created: str  # ISO 8601 date-time with offset
    order: int
    coefficients: tuple[float, ...]  # ascending powers of voltage, T in Nm
    covariance: tuple[tuple[float, ...], ...]
    residual_std_nm: float
    dof: int
    range_v: tuple[float, float]
    points: tuple[CalPoint, ...]
    summary: dict[str, Any]  # the report's numbers (R^2, non-linearity, hysteresis, ...)
    source: str = ""  # where the points came from

    def __post_init__(self) -> None:
        if len(self.coefficients) != self.order + 1:
            raise CalibrationFileError(
                f"coefficients: {len(self.coefficients)} values for order {self.order}"
            )
        lo, hi = self.range_v
        if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
            raise CalibrationFileError(f"valid_range_v = {self.range_v!r}: need low < high")
        if poly.turning_points(self.coefficients, self.range_v):
            raise CalibrationFileError("coefficients: the curve is not monotonic over its range")

    @property
    def id(self) -> str:
        """Content hash of the file: sha256 over the canonical JSON of every other field."""
        return content_id(self._content())

    @property
    def valid_range_v(self) -> tuple[float, float]:
        """Voltages covered by the calibration points."""
        return self.range_v

    def torque_nm(self, voltage_v: FloatArray) -> FloatArray:
        """Torque for each voltage through the fitted curve (no range check)."""
        return poly.evaluate(self.coefficients, voltage_v)

    def voltage_v(self, torque_nm: FloatArray) -> FloatArray:
        """Voltage for each torque: the monotonic inverse of the curve."""
        return poly.inverse(self.coefficients, torque_nm, self.range_v)

    def expanded_uncertainty_nm(
        self, voltage_v: npt.ArrayLike, k: float = COVERAGE_K
    ) -> FloatArray:
        """Expanded uncertainty U = k u of a torque read at each voltage."""
        return poly.expanded_uncertainty_nm(
            self.coefficients, self.covariance, self.residual_std_nm, voltage_v, k
        )

    def created_at(self) -> dt.datetime:
        """Return the creation time as an aware datetime."""
        return dt.datetime.fromisoformat(self.created)

    def _content(self) -> dict[str, Any]:
        return {
            "format": FORMAT,
            "format_version": FORMAT_VERSION,
            "sensor_id": self.sensor_id,
            "operator": self.operator,
            "created": self.created,
            "source": self.source,
            "model": {
                "kind": "polynomial",
                "order": self.order,
                "coefficients": list(self.coefficients),
                "coefficients_note": "torque_nm = sum(c[k] * voltage_v**k)",
                "covariance": [list(r) for r in self.covariance],
                "residual_std_nm": self.residual_std_nm,
                "dof": self.dof,
            },
            "valid_range_v": list(self.range_v),
            "summary": self.summary,
            "points": [p.to_dict() for p in self.points],
        }

    def to_json(self) -> str:
        """Return the file text: the content plus its id, indented for reading."""
        return json.dumps({"id": self.id, **self._content()}, indent=2) + "\n"

    def save(self, path: Path | str) -> None:
        """Write the file (``to_json``)."""
        Path(path).write_text(self.to_json(), encoding="utf-8")


def content_id(content: dict[str, Any]) -> str:
    """Return the id of a calibration's content: sha256 of its canonical JSON, 16 hex digits."""
    canon = json.dumps(content, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return "sha256:" + hashlib.sha256(canon.encode("utf-8")).hexdigest()[:16]


def from_fit(
    fit: FitResult,
    points: Sequence[CalPoint],
    *,
    sensor_id: str,
    operator: str,
    created: dt.datetime | None = None,
    source: str = "",
) -> CalibrationFile:
    """Make a calibration file from a fit and the points it was made from."""
    when = created or dt.datetime.now(dt.UTC)
    if when.tzinfo is None:
        when = when.replace(tzinfo=dt.UTC)
    return CalibrationFile(
        sensor_id=sensor_id,
        operator=operator,
        created=when.isoformat(timespec="seconds"),
        order=fit.order,
        coefficients=fit.coefficients,
        covariance=fit.covariance,
        residual_std_nm=fit.residual_std_nm,
        dof=fit.dof,
        range_v=fit.valid_range_v,
        points=tuple(points),
        summary=fit_summary(fit),
        source=source,
    )


def _u95(fit: FitResult, voltage_v: float) -> float:
    return float(fit.expanded_uncertainty_nm(voltage_v, k=fit.k95_reading(voltage_v)))


def fit_summary(fit: FitResult) -> dict[str, Any]:
    """Return the report's numbers as plain JSON values (the CLI's --json prints these)."""
    h, z, m = fit.hysteresis, fit.zero_return, fit.model_choice
    return {
        "order": fit.order,
        "coefficients": list(fit.coefficients),
        "u_coefficients": list(fit.u_coefficients),
        "covariance": [list(r) for r in fit.covariance],
        "covariance_stat": [list(r) for r in fit.covariance_stat],
        "covariance_ref": [list(r) for r in fit.covariance_ref],
        "r_squared": fit.r_squared,
        "residual_std_nm": fit.residual_std_nm,
        "dof": fit.dof,
        "residuals_nm": list(fit.residuals_nm),
        "full_scale_nm": fit.full_scale_nm,
        "nonlinearity_pct_fs": fit.nonlinearity_pct_fs,
        "max_residual_pct_fs": fit.max_residual_pct_fs,
        "zero_v": fit.zero_v,
        "u_zero_v": fit.u_zero_v,
        "sensitivity_nm_per_v": fit.sensitivity_nm_per_v,
        "expanded_uncertainty_k2_nm": {
            "at_zero": float(fit.expanded_uncertainty_nm(fit.zero_v)),
            "at_full_scale": float(fit.expanded_uncertainty_nm(fit.valid_range_v[1])),
        },
        # 95 % intervals with Student-t factors at the effective dof (GUM G.4): with few
        # points these are wider than k = 2.
        "k95_coefficients": list(fit.k95_coefficients),
        "k95_zero_v": fit.k95_zero_v,
        "expanded_uncertainty_95_nm": {
            "at_zero": _u95(fit, fit.zero_v),
            "at_full_scale": _u95(fit, fit.valid_range_v[1]),
            "k_at_zero": fit.k95_reading(fit.zero_v),
            "k_at_full_scale": fit.k95_reading(fit.valid_range_v[1]),
        },
        "valid_range_v": list(fit.valid_range_v),
        "hysteresis": None
        if h is None
        else {
            "torque_nm": list(h.torque_nm),
            "difference_nm": list(h.difference_nm),
            "max_abs_nm": h.max_abs_nm,
            "max_pct_fs": h.max_pct_fs,
        },
        "zero_return": None
        if z is None
        else {"difference_v": z.difference_v, "difference_nm": z.difference_nm, "pct_fs": z.pct_fs},
        "model_choice": None
        if m is None
        else {
            "suggested_order": m.suggested_order,
            "test": "F-test on the quadratic term",
            "f_statistic": _json_float(m.f_statistic),
            "p_value": m.p_value,
            "alpha": m.alpha,
            "aic_linear": _json_float(m.aic_linear),
            "aic_quadratic": _json_float(m.aic_quadratic),
            "reason": m.reason,
        },
    }


def _json_float(x: float) -> float | str:
    return x if math.isfinite(x) else str(x)


def load_calibration(path: Path | str) -> CalibrationFile:
    """Read a calibration file; raise CalibrationFileError naming the file and field."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise CalibrationFileError(f"{path}: cannot read ({exc.strerror})") from None
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise CalibrationFileError(f"{path}: not a JSON calibration file ({exc})") from None
    return parse_calibration(data, str(path))


def parse_calibration(data: Any, where: str = "calibration") -> CalibrationFile:
    """Build a CalibrationFile from parsed JSON (e.g. an attachment in a recording)."""
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise CalibrationFileError(f"{where}: field format: expected {FORMAT!r}")
    if data.get("format_version") != FORMAT_VERSION:
        raise CalibrationFileError(
            f"{where}: field format_version = {data.get('format_version')!r}; "
            f"this version reads {FORMAT_VERSION}"
        )
    try:
        model = data["model"]
        points = tuple(
            CalPoint.from_dict(p, origin=f"{where} points[{i}]")
            for i, p in enumerate(data["points"])
        )
        cal = CalibrationFile(
            sensor_id=str(data["sensor_id"]),
            operator=str(data["operator"]),
            created=str(data["created"]),
            order=int(model["order"]),
            coefficients=tuple(float(c) for c in model["coefficients"]),
            covariance=tuple(tuple(float(x) for x in row) for row in model["covariance"]),
            residual_std_nm=float(model["residual_std_nm"]),
            dof=int(model["dof"]),
            range_v=(float(data["valid_range_v"][0]), float(data["valid_range_v"][1])),
            points=points,
            summary=dict(data["summary"]),
            source=str(data.get("source", "")),
        )
        cal.created_at()
    except KeyError as exc:
        raise CalibrationFileError(f"{where}: missing field {exc.args[0]!r}") from None
    except (TypeError, IndexError, PointsError, CalibrationFileError, ValueError) as exc:
        raise CalibrationFileError(f"{where}: {exc}") from None
    stored = data.get("id")
    if stored != cal.id:
        raise CalibrationFileError(
            f"{where}: field id = {stored!r} does not match the content ({cal.id}); "
            "the file was edited after it was written"
        )
    return cal


def age_warning(
    cal: CalibrationFile,
    max_age_days: float = DEFAULT_MAX_AGE_DAYS,
    now: dt.datetime | None = None,
) -> str | None:
    """Return a warning text if the calibration is older than ``max_age_days``, else None.

    Callers decide how to show it (the CLI prints it; a recording stores it).
    """
    now = now or dt.datetime.now(dt.UTC)
    age = now - cal.created_at()
    days = age.total_seconds() / 86400.0
    if days > max_age_days:
        return (
            f"calibration {cal.id} of sensor {cal.sensor_id} is {days:.0f} "
            f"day{'' if round(days) == 1 else 's'} old "
            f"(created {cal.created}); the limit is {max_age_days:g} days: recalibrate"
        )
    if days < 0:
        return f"calibration {cal.id} is dated in the future ({cal.created})"
    return None
