"""Thesis Tables 9.3 and 9.5 and the model runs that reproduce their conditions.

Used by the validation tests and by ``python -m tests.validation.report``, which writes
docs/validation.md, so the document and the tests show the same numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from sim import Params, Scenario, ShiftMetrics, simulate


@dataclass(frozen=True)
class Row:
    """One thesis row: conditions and the thesis's numbers."""

    table: str
    gears: tuple[int, int]
    motor_rpm: float
    dspeed_rpm: float
    k_rg: float
    jerk: float
    peak: float
    time_s: float


# Table 9.3: 1500 rpm, 10 rpm, motor torque zero after engagement. 1st-gear rows are the
# 2->1 downshift (Fig. 9.7a); 2nd and 3rd taken as the 1->2 and 2->3 upshifts.
_T93 = {
    (2, 1): [(1500, 1.93, 22.20, 0.1972), (2000, 1.84, 22.34, 0.1985), (2500, 1.73, 23.08, 0.1997),
             (3000, 1.67, 23.43, 0.2007), (3500, 1.66, 23.30, 0.2015)],
    (1, 2): [(1500, 1.68, 12.69, 0.1985), (2000, 1.63, 13.26, 0.2023), (2500, 1.32, 11.13, 0.2129),
             (3000, 2.08, 11.81, 0.3817), (3500, 2.19, 12.40, 0.4391)],
    (2, 3): [(1500, 1.26, 7.47, 0.1764), (2000, 1.30, 7.22, 0.1765), (2500, 1.27, 7.57, 0.1936),
             (3000, 1.34, 8.49, 0.2131), (3500, 1.70, 9.29, 0.2519)],
}  # fmt: skip
ROWS: list[Row] = [
    Row("9.3", g, 1500.0, 10.0, k, j, pk, te) for g, rows in _T93.items() for k, j, pk, te in rows
] + [
    Row("9.5", (2, 1), 2000.0, 30.0, 100.0, 9.77, 91.66, 0.1883),
    Row("9.5", (2, 1), 2000.0, 30.0, 2500.0, 2.13, 24.27, 0.2561),
]

PEAK_TOL = 0.25
TIME_TOL = 0.25


def run_row(row: Row, params: Params | None = None) -> ShiftMetrics:
    """Simulate one row's conditions with the spring stiffness on every gear."""
    base = params or Params()
    p = base.replace(synchronizer={"k_rg": [row.k_rg] * 3}, control={"dspeed_rpm": row.dspeed_rpm})
    res = simulate(Scenario(gears=row.gears, motor_rpm=row.motor_rpm, restore=False, params=p))
    return res.shifts[0]


def within(model: float, thesis: float, tol: float) -> bool:
    """Relative agreement within tol."""
    return abs(model - thesis) <= tol * abs(thesis)


def row_within(row: Row, m: ShiftMetrics) -> bool:
    """The model engages and meets the row's torque peak and engaging time, both in tolerance."""
    return bool(
        m.engaged
        and within(m.torque_peak_nm, row.peak, PEAK_TOL)
        and within(m.engaging_time_s, row.time_s, TIME_TOL)
    )


@dataclass(frozen=True)
class Ordering:
    """A comparison the thesis reports, checked on the model's results."""

    name: str
    holds: Callable[[dict[Row, ShiftMetrics]], bool]  # with the margins below
    # What the fit's objective scores (tests/validation/fit_unstated.py): the same
    # comparison by its sign, as the fit was made; None for the orderings added after the
    # fit, which the report shows and the tests check all the same (docs/model.md says
    # what the margins would do to the fit).
    fit: Callable[[dict[Row, ShiftMetrics]], bool] | None = None


def _pick(
    results: dict[Row, ShiftMetrics], key: tuple[str, tuple[int, int], float]
) -> ShiftMetrics:
    return next(m for r, m in results.items() if (r.table, r.gears, r.k_rg) == key)


# An ordering holds only with a margin (docs/decisions.md): the thesis's differences are
# several-fold in peak and jerk and tens of ms in time; a few percent either way, or a
# millisecond, is the model's noise. The unilateral orderings use the same margins.
MARGIN = 0.9  # the lower value below MARGIN times the higher
TIME_MARGIN_S = 0.005  # the shorter time at least this much below the longer

Key = tuple[str, tuple[int, int], float]


def _lower(
    res: dict[Row, ShiftMetrics], metric: str, low: Key, high: Key, margin: bool = True
) -> bool:
    a = float(getattr(_pick(res, low), metric))
    b = float(getattr(_pick(res, high), metric))
    if not margin:
        return a < b
    if metric == "engaging_time_s":
        return a < b - TIME_MARGIN_S
    return a < MARGIN * b


def _less(
    metric: str, low: Key, high: Key, margin: bool = True
) -> Callable[[dict[Row, ShiftMetrics]], bool]:
    """The model's metric in row `low` is below that in row `high` (by the margin)."""
    return lambda res: _lower(res, metric, low, high, margin)


def _fitted(name: str, metric: str, low: Key, high: Key) -> Ordering:
    """An ordering the fit scores by its sign and the report holds to the margin."""
    return Ordering(name, _less(metric, low, high), _less(metric, low, high, margin=False))


def _gear_values(res: dict[Row, ShiftMetrics], gears: tuple[int, int], metric: str) -> list[float]:
    """A Table 9.3 gear's metric over its five springs, stiffness ascending."""
    rows = sorted((r for r in res if r.table == "9.3" and r.gears == gears), key=lambda r: r.k_rg)
    return [float(getattr(res[r], metric)) for r in rows]


def _spread(res: dict[Row, ShiftMetrics], gears: tuple[int, int]) -> float:
    """Max over min of a Table 9.3 gear's jerk over its five springs, less one."""
    j = _gear_values(res, gears, "max_jerk_mps3")
    return max(j) / min(j) - 1.0


def _peaks_above(
    high: tuple[int, int], low: tuple[int, int], margin: bool = True
) -> Callable[[dict[Row, ShiftMetrics]], bool]:
    """Every Table 9.3 torque peak of gear `high` above every one of gear `low`."""

    def holds(res: dict[Row, ShiftMetrics]) -> bool:
        top = max(_gear_values(res, low, "torque_peak_nm"))
        return top < (MARGIN if margin else 1.0) * min(_gear_values(res, high, "torque_peak_nm"))

    return holds


def _within_factor(a: float, b: float, factor: float) -> bool:
    """a and b differ by less than the factor, either way."""
    return max(a, b) < factor * min(a, b)


def _least_jerk_at(
    gears: tuple[int, int], k_rg: float
) -> Callable[[dict[Row, ShiftMetrics]], bool]:
    """k_rg gives the gear's smallest jerk, below every other spring's by the margin."""

    def holds(res: dict[Row, ShiftMetrics]) -> bool:
        key = ("9.3", gears, k_rg)
        return all(
            _lower(res, "max_jerk_mps3", key, ("9.3", gears, r.k_rg))
            for r in res
            if r.table == "9.3" and r.gears == gears and r.k_rg != k_rg
        )

    return holds


# The comparisons ch. 9.5.3-9.5.4 states, in its own words where it has them, and the gear
# order of Table 9.3's peaks; where it says "significantly", "almost the same" or "no great
# difference" the test is written beside the name (10 % for "significantly" on a time, a
# relative one, since the thesis's is 2.2x). Each must hold on the thesis's own numbers
# (thesis_results(), tested), and one statement is left out for that reason: "2500 N/m
# generates the minimum jerk in the 2nd and 3rd gear" holds for 2nd gear, but Table 9.3's
# 3rd gear has its least jerk at 1500 (1.26 against 1.27 m/s3).
ORDERINGS: list[Ordering] = [
    _fitted(
        "Table 9.5: the 100 Nm/rad spring gives a larger torque peak than 2500",
        "torque_peak_nm",
        ("9.5", (2, 1), 2500.0),
        ("9.5", (2, 1), 100.0),
    ),
    Ordering(
        "Table 9.5: the 100 Nm/rad spring gives a larger max jerk than 2500",
        _less("max_jerk_mps3", ("9.5", (2, 1), 2500.0), ("9.5", (2, 1), 100.0)),
    ),
    _fitted(
        "Table 9.5: the 100 Nm/rad spring engages sooner than 2500",
        "engaging_time_s",
        ("9.5", (2, 1), 100.0),
        ("9.5", (2, 1), 2500.0),
    ),
    Ordering(
        "Table 9.3: every 1st-gear torque peak exceeds every 3rd-gear one",
        _peaks_above((2, 1), (2, 3)),
        _peaks_above((2, 1), (2, 3), margin=False),
    ),
    Ordering(
        "Table 9.3: the torque peaks fall from gear to gear: every 1st-gear one above every"
        " 2nd-gear one, and every 2nd-gear one above every 3rd-gear one",
        lambda res: _peaks_above((2, 1), (1, 2))(res) and _peaks_above((1, 2), (2, 3))(res),
    ),
    _fitted(
        "Table 9.3: the 2nd-gear engaging time grows from 2500 to 3500 Nm/rad",
        "engaging_time_s",
        ("9.3", (1, 2), 2500.0),
        ("9.3", (1, 2), 3500.0),
    ),
    Ordering(
        "ch. 9.5.3: the 2nd-gear engaging time 'significantly extends' from 1500 to 3500"
        " Nm/rad (by 10 % or more; thesis 2.2x)",
        lambda res: (
            _gear_values(res, (1, 2), "engaging_time_s")[-1]
            >= 1.1 * _gear_values(res, (1, 2), "engaging_time_s")[0]
        ),
    ),
    _fitted(
        "Table 9.3: the 3rd-gear engaging time grows from 1500 to 3500 Nm/rad",
        "engaging_time_s",
        ("9.3", (2, 3), 1500.0),
        ("9.3", (2, 3), 3500.0),
    ),
    Ordering(
        "ch. 9.5.3: 2500 Nm/rad gives the least jerk in 2nd gear",
        _least_jerk_at((1, 2), 2500.0),
    ),
    Ordering(
        "ch. 9.5.3: the 1st-gear jerks are 'almost the same' over the springs, unlike the"
        " other gears' (their spread, max/min - 1, below the margin times the 2nd's and the"
        " 3rd's; thesis 0.16 against 0.66 and 0.35)",
        lambda res: _spread(res, (2, 1)) < MARGIN * min(_spread(res, (1, 2)), _spread(res, (2, 3))),
    ),
    Ordering(
        "ch. 9.5.4: the 1st-gear jerk with 2500 Nm/rad differs little between 30 and 10 rpm"
        " (the larger below 1.5x the smaller; thesis 2.13 against 1.73)",
        lambda res: _within_factor(
            _pick(res, ("9.5", (2, 1), 2500.0)).max_jerk_mps3,
            _pick(res, ("9.3", (2, 1), 2500.0)).max_jerk_mps3,
            1.5,
        ),
    ),
]


# What the fit's objective scores: 0.25 for each that fails.
FIT_ORDERINGS = [o.fit for o in ORDERINGS if o.fit is not None]


def thesis_results() -> dict[Row, ShiftMetrics]:
    """The thesis's own numbers in the shape of run_all()'s, to check the orderings on."""
    nan = float("nan")
    return {
        r: ShiftMetrics(
            from_gear=r.gears[0],
            to_gear=r.gears[1],
            engaged=True,
            start_s=0.0,
            engage_start_s=0.0,
            lock_s=r.time_s,
            end_s=nan,
            torque_peak_nm=r.peak,
            max_jerk_mps3=r.jerk,
            phases=(),
        )
        for r in ROWS
    }


def run_all(params: Params | None = None) -> dict[Row, ShiftMetrics]:
    """Every row's model result."""
    return {row: run_row(row, params) for row in ROWS}


# Starting angles per tooth pitch for alignment_span().
ALIGNMENT_STEPS = 40


@dataclass(frozen=True)
class Span:
    """A row's engaging time and torque peak over the prong alignment the thesis leaves out.

    The fitted model starts every engagement into a gear at one angle (ring_phase_rad);
    the thesis's runs each had their own, unstated. Over one tooth pitch of starting
    angles the engaging time sweeps a sawtooth, so a thesis time inside [t_min, t_max] is
    one some alignment gives. The peak is not continuous in the angle: it is checked angle
    by angle.
    """

    times: tuple[float, ...]  # engaging time at each starting angle that engaged
    peaks: tuple[float, ...]  # torque peak at the same angles
    steps: int  # starting angles tried

    @property
    def engaged(self) -> int:
        return len(self.times)

    @property
    def t_min(self) -> float:
        return min(self.times, default=math.nan)

    @property
    def t_max(self) -> float:
        return max(self.times, default=math.nan)

    @property
    def peak_min(self) -> float:
        return min(self.peaks, default=math.nan)

    @property
    def peak_max(self) -> float:
        return max(self.peaks, default=math.nan)

    def holds_time(self, t: float) -> bool:
        """The thesis's time t lies between the shortest and longest engagement."""
        return self.t_min <= t <= self.t_max

    def peak_reachable(self, peak: float, tol: float) -> bool:
        """Some starting angle puts the torque peak within tol of the thesis's."""
        return any(within(p, peak, tol) for p in self.peaks)

    def angles_within(self, peak: float, time_s: float) -> int:
        """Starting angles at which both the torque peak and the engaging time are within
        PEAK_TOL / TIME_TOL of these."""
        return sum(
            within(p, peak, PEAK_TOL) and within(t, time_s, TIME_TOL)
            for t, p in zip(self.times, self.peaks, strict=True)
        )


@cache
def alignment_span(row: Row, steps: int = ALIGNMENT_STEPS) -> Span:
    """The row run with the target gear's starting angle stepped over one tooth pitch, the
    other values as in force (Params())."""
    base = Params()
    sy = base.synchronizer
    gear = row.gears[1]
    times, peaks = [], []
    for frac in np.linspace(-1.0, 1.0, steps, endpoint=False):
        phases = list(sy.ring_phase_rad)
        phases[gear - 1] = float(frac) * 0.5 * sy.pitch_rad
        m = run_row(row, base.replace(synchronizer={"ring_phase_rad": phases}))
        if m.engaged:
            times.append(m.engaging_time_s)
            peaks.append(m.torque_peak_nm)
    return Span(tuple(times), tuple(peaks), steps)
