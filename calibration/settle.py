"""The live procedure's core: raw voltage samples plus operator steps -> settled points.

The operator marks each step when the load is on (a time, the mass or known torque, and
the series). A step lasts until the next mark or the end of the samples. Within a step
the voltage is settled from the first sample after which every window of ``window_s``
has a standard deviation at or below ``std_threshold_v``; the point is the mean of the
step's last window (the operator changes the load after it). A step that never settles
is rejected with the reason, not averaged.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from calibration.points import (
    CalPoint,
    PointDefaults,
    PointsError,
    Series,
    float_fields,
    parse_series,
    read_csv_rows,
)

# Assumed defaults (the thesis states none): 1 s windows, 2 mV (about 0.05 Nm at 25 Nm/V).
DEFAULT_WINDOW_S = 1.0
DEFAULT_STD_THRESHOLD_V = 0.002


@dataclass(frozen=True, slots=True)
class Step:
    """An operator mark: from ``t_s`` on, the bar carries ``mass_kg`` (or a known torque)."""

    t_s: float
    mass_kg: float | None = None
    known_torque_nm: float | None = None
    series: Series = "loading"


@dataclass(frozen=True, slots=True)
class RejectedStep:
    """A step that gave no point, and why."""

    index: int
    step: Step
    reason: str


@dataclass(frozen=True, slots=True)
class SettleResult:
    """Settled points (in step order), the steps rejected, and each point's settle time."""

    points: tuple[CalPoint, ...]
    rejected: tuple[RejectedStep, ...]
    settle_time_s: tuple[float, ...]


def settle_points(
    t_s: npt.ArrayLike,
    voltage_v: npt.ArrayLike,
    steps: Sequence[Step],
    *,
    window_s: float = DEFAULT_WINDOW_S,
    std_threshold_v: float = DEFAULT_STD_THRESHOLD_V,
    defaults: PointDefaults | None = None,
) -> SettleResult:
    """Turn a sample stream and the operator's steps into settled calibration points."""
    t = np.asarray(t_s, dtype=np.float64)
    v = np.asarray(voltage_v, dtype=np.float64)
    if t.shape != v.shape or t.ndim != 1:
        raise PointsError(f"samples: t_s {t.shape} and voltage_v {v.shape} must be 1-D, equal")
    if t.size > 1 and np.any(np.diff(t) <= 0):
        raise PointsError("samples: t_s must increase strictly")
    if not (window_s > 0 and std_threshold_v > 0):
        raise PointsError(
            f"window_s = {window_s:g}, std_threshold_v = {std_threshold_v:g}: must be > 0"
        )
    marks = [s.t_s for s in steps]
    if any(b <= a for a, b in itertools.pairwise(marks)):
        raise PointsError("steps: the marks' times must increase strictly")
    d = defaults or PointDefaults()
    points: list[CalPoint] = []
    rejected: list[RejectedStep] = []
    settle_times: list[float] = []
    ends = [*marks[1:], math.inf]
    for i, (step, end) in enumerate(zip(steps, ends, strict=True)):
        sel = (t >= step.t_s) & (t < end)
        seg_t, seg_v = t[sel], v[sel]
        outcome = _settle(seg_t, seg_v, window_s, std_threshold_v)
        if isinstance(outcome, str):
            rejected.append(RejectedStep(i, step, outcome))
            continue
        start, mean, std, n = outcome
        try:
            point = _point(step, mean, std, n, d, f"step {i} at {step.t_s:g} s")
        except PointsError as exc:
            rejected.append(RejectedStep(i, step, str(exc)))
            continue
        points.append(point)
        settle_times.append(float(seg_t[start] - step.t_s))
    return SettleResult(tuple(points), tuple(rejected), tuple(settle_times))


def _settle(
    t: npt.NDArray[np.float64], v: npt.NDArray[np.float64], window_s: float, threshold: float
) -> tuple[int, float, float, int] | str:
    if t.size < 2:
        return f"{t.size} samples in the step; need at least one settle window"
    if not np.all(np.isfinite(v)):
        return f"{int(np.sum(~np.isfinite(v)))} non-finite samples (stale or lost data)"
    dt = float(np.median(np.diff(t)))
    w = max(2, round(window_s / dt))
    if t.size < w:
        return f"step lasts {t[-1] - t[0]:.3g} s, shorter than the {window_s:g} s settle window"
    std = _rolling_std(v, w)
    bad = np.flatnonzero(std > threshold)
    first = 0 if bad.size == 0 else int(bad[-1]) + 1
    if first >= std.size:
        return (
            f"not settled: the last {window_s:g} s window has std {std[-1] * 1e3:.3g} mV "
            f"> threshold {threshold * 1e3:.3g} mV"
        )
    # The last window, not everything since the settle start: the tail of the approach is
    # within the threshold yet biases a longer mean toward the previous load, which reads
    # as hysteresis between loading and unloading.
    last = v[-w:]
    return first, float(last.mean()), float(last.std(ddof=1)), int(last.size)


def _rolling_std(v: npt.NDArray[np.float64], w: int) -> npt.NDArray[np.float64]:
    # Sums over windows from cumulative sums, offset by the mean against cancellation.
    x = v - v.mean()
    c1 = np.concatenate(([0.0], np.cumsum(x)))
    c2 = np.concatenate(([0.0], np.cumsum(x * x)))
    s1 = c1[w:] - c1[:-w]
    s2 = c2[w:] - c2[:-w]
    var = np.maximum(s2 - s1 * s1 / w, 0.0) / (w - 1)
    return np.asarray(np.sqrt(var))


def _point(step: Step, mean: float, std: float, n: int, d: PointDefaults, where: str) -> CalPoint:
    return d.point(
        voltage_v=mean,
        mass_kg=step.mass_kg,
        known_torque_nm=step.known_torque_nm,
        series=step.series,
        voltage_std_v=std,
        n_samples=n,
        origin=where,
    )


SAMPLE_COLUMNS = ("t_s", "voltage_v")
MARK_COLUMNS = ("t_s", "mass_kg", "torque_nm", "series")


def read_samples_csv(path: Path | str) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """Read a raw sample stream: columns ``t_s`` and ``voltage_v`` (NaN marks lost samples)."""
    path, rows = read_csv_rows(path, SAMPLE_COLUMNS, SAMPLE_COLUMNS)
    t = np.empty(len(rows))
    v = np.empty(len(rows))
    for i, (where, raw) in enumerate(rows):
        if raw["voltage_v"].strip().lower() == "nan":
            raw = {**raw, "voltage_v": ""}
        values = float_fields(raw, where, skip=())
        if "t_s" not in values:
            raise PointsError(f"{where}, column t_s: empty")
        t[i] = values["t_s"]
        v[i] = values.get("voltage_v", math.nan)
    return t, v


def read_marks_csv(path: Path | str) -> list[Step]:
    """Read the operator's marks: ``t_s``, ``mass_kg`` or ``torque_nm``, optional ``series``."""
    path, rows = read_csv_rows(path, MARK_COLUMNS, ("t_s", ("mass_kg", "torque_nm")))
    steps: list[Step] = []
    for where, raw in rows:
        values = float_fields(raw, where, skip=("series",))
        if "t_s" not in values:
            raise PointsError(f"{where}, column t_s: empty")
        if steps and values["t_s"] <= steps[-1].t_s:  # named here, where the file is known
            raise PointsError(
                f"{where}, column t_s: {values['t_s']:g} s is not after the mark before it "
                f"({steps[-1].t_s:g} s); the marks' times must increase strictly"
            )
        if ("mass_kg" in values) == ("torque_nm" in values):
            raise PointsError(f"{where}, columns mass_kg/torque_nm: give exactly one")
        steps.append(
            Step(
                t_s=values["t_s"],
                mass_kg=values.get("mass_kg"),
                known_torque_nm=values.get("torque_nm"),
                series=parse_series(raw, where),
            )
        )
    return steps
