"""Thesis Tables 6.1 and 6.2 (unilateral Harpoon shift) and the runs that reproduce them.

Both tables come from the multi-shift of Figs. 6.4-6.8, 1->2->3->2->1, once with the
'non-optimized' 1000 Nm/rad springs on every gear and once with the optimized ones of
Table 6.1 (10000 / 4000 / 2500). Table 6.1's gear rows are the engagements into that
gear: 1st from 2->1 (the text names it), 2nd from 1->2 and 3rd from 2->3 (our reading).

The thesis does not state the motor speed or the threshold of ch. 6.3-6.4; the runs use
1500 rpm and 30 rpm (the threshold of ch. 6.5's studies) with the ch. 5 control
(T = 100 Nm, t_q1 = 0.3 s, t'_q1 = 0.15 s), torque restoration on (Fig. 6.7).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache

import numpy as np

from sim import Params, Scenario, ShiftMetrics, simulate
from tests.validation.tables import ALIGNMENT_STEPS, MARGIN, TIME_MARGIN_S, Span

PATH = (1, 2, 3, 2, 1)
SPRINGS = {"non-optimized": (1000.0, 1000.0, 1000.0), "optimized": (10000.0, 4000.0, 2500.0)}
MOTOR_RPM = 1500.0
DSPEED_RPM = 30.0
CONTROL = {"demand_torque_nm": 100.0, "torque_phase_s": 0.3, "speed_phase_s": 0.15}


@dataclass(frozen=True)
class Row:
    """One thesis number: which table, which engagement, which spring set, which metric."""

    table: str
    shift: tuple[int, int]
    springs: str
    metric: str  # ShiftMetrics attribute
    thesis: float
    unit: str


# Table 6.1: engaging duration (ms) and |jerk| at the engagement point, per target gear.
_T61 = {(2, 1): (366.02, 408.60, 13.09, 1.86), (1, 2): (305.16, 343.12, 8.76, 1.69),
        (2, 3): (274.68, 323.14, 7.06, 1.76)}  # fmt: skip
# Table 6.2: |max jerk| (m/s3) and |torque peak| (Nm) at the engaging point.
_T62 = {(1, 2): (9.66, 1.39, 69.77, 14.92), (2, 3): (6.71, 1.29, 40.05, 10.36),
        (3, 2): (10.47, 1.80, 74.01, 26.85), (2, 1): (12.76, 1.44, 103.3, 28.26)}  # fmt: skip

ROWS: list[Row] = []
for _shift, (_dn, _do, _jn, _jo) in _T61.items():
    ROWS += [
        Row("6.1", _shift, "non-optimized", "engaging_time_s", _dn / 1e3, "s"),
        Row("6.1", _shift, "optimized", "engaging_time_s", _do / 1e3, "s"),
        Row("6.1", _shift, "non-optimized", "max_jerk_mps3", _jn, "m/s3"),
        Row("6.1", _shift, "optimized", "max_jerk_mps3", _jo, "m/s3"),
    ]
for _shift, (_jn, _jo, _pn, _po) in _T62.items():
    ROWS += [
        Row("6.2", _shift, "non-optimized", "max_jerk_mps3", _jn, "m/s3"),
        Row("6.2", _shift, "optimized", "max_jerk_mps3", _jo, "m/s3"),
        Row("6.2", _shift, "non-optimized", "torque_peak_nm", _pn, "Nm"),
        Row("6.2", _shift, "optimized", "torque_peak_nm", _po, "Nm"),
    ]

PEAK_TOL = 0.25
TIME_TOL = 0.25


def params(springs: str, base: Params | None = None) -> Params:
    """The parameters of one spring set."""
    return (base or Params()).replace(
        unilateral={"k_rg": list(SPRINGS[springs])},
        control={**CONTROL, "dspeed_rpm": DSPEED_RPM},
    )


@cache
def run_path(springs: str) -> tuple[ShiftMetrics, ...]:
    """The multi-shift with one spring set: one ShiftMetrics per shift, in path order."""
    res = simulate(
        Scenario(gears=PATH, motor_rpm=MOTOR_RPM, synchronizer="unilateral", params=params(springs))
    )
    return tuple(res.shifts)


@cache
def alignment_spans(springs: str, steps: int = ALIGNMENT_STEPS) -> dict[tuple[int, int], Span]:
    """Each shift of the multi-shift with the prong's starting angle (unilateral
    ring_phase_rad, every gear) stepped over one tooth pitch: its engaging times and peaks."""
    pitch = Params().synchronizer.pitch_rad
    times: dict[tuple[int, int], list[float]] = {}
    peaks: dict[tuple[int, int], list[float]] = {}
    for a in np.linspace(0.0, pitch, steps, endpoint=False):
        p = params(springs).replace(unilateral={"ring_phase_rad": float(a)})
        res = simulate(
            Scenario(gears=PATH, motor_rpm=MOTOR_RPM, synchronizer="unilateral", params=p)
        )
        for s in res.shifts:
            key = (s.from_gear, s.to_gear)
            times.setdefault(key, [])
            peaks.setdefault(key, [])
            if s.engaged:
                times[key].append(s.engaging_time_s)
                peaks[key].append(s.torque_peak_nm)
    return {k: Span(tuple(times[k]), tuple(peaks[k]), steps) for k in times}


def thesis_time_and_peak(shift: tuple[int, int], springs: str) -> tuple[float, float]:
    """Table 6.1's engaging time (s) and Table 6.2's torque peak (Nm) for a shift (nan where
    the table has none)."""
    opt = springs == "optimized"
    t61, t62 = _T61.get(shift), _T62.get(shift)
    time_s = (t61[1] if opt else t61[0]) / 1e3 if t61 else float("nan")
    peak = (t62[3] if opt else t62[2]) if t62 else float("nan")
    return time_s, peak


def model_value(row: Row) -> float:
    """The model's number for a row."""
    return model_values(row.shift, row.springs, row.metric)


def tolerance(row: Row) -> float | None:
    """Relative tolerance the row is held to (jerk is shown, not held: see validation.md)."""
    return {"torque_peak_nm": PEAK_TOL, "engaging_time_s": TIME_TOL}.get(row.metric)


# A number of the study: (shift, spring set, ShiftMetrics attribute) -> value.
Values = Callable[[tuple[int, int], str, str], float]


@dataclass(frozen=True)
class Ordering:
    """A comparison the thesis reports, checked on the model's results (or on the thesis's
    own numbers, to show the criterion is one its tables meet)."""

    name: str
    holds: Callable[[Values], bool]
    # False for a statement of the text that the tables carry no numbers for: it is checked
    # on the model only (its holds() ignores the value source).
    from_tables: bool = True

    def on(self, values: Values) -> bool:
        """Whether it holds on these values (model_values or thesis_values)."""
        if not self.from_tables and values is not model_values:
            raise ValueError(f"{self.name!r} states no table numbers: it is checked on the model")
        return self.holds(values)


def model_values(shift: tuple[int, int], springs: str, metric: str) -> float:
    """The model's number for one shift of the multi-shift."""
    m = next(s for s in run_path(springs) if (s.from_gear, s.to_gear) == shift)
    return float(getattr(m, metric))


def thesis_values(shift: tuple[int, int], springs: str, metric: str) -> float:
    """The thesis's number: Table 6.1's time, Table 6.2's peak and jerk (nan where none)."""
    time_s, peak = thesis_time_and_peak(shift, springs)
    if metric == "engaging_time_s":
        return time_s
    if metric == "torque_peak_nm":
        return peak
    t62 = _T62.get(shift)
    return (t62[1] if springs == "optimized" else t62[0]) if t62 else float("nan")


def _lower_optimized(shift: tuple[int, int], metric: str) -> Callable[[Values], bool]:
    return lambda v: v(shift, "optimized", metric) < MARGIN * v(shift, "non-optimized", metric)


def _close(a: float, b: float) -> bool:
    """a within the margin (10 %) of b: the thesis's 'no significant difference'."""
    return abs(a - b) < (1.0 - MARGIN) * b


def _longer_optimized(shift: tuple[int, int]) -> Callable[[Values], bool]:
    return lambda v: (
        v(shift, "optimized", "engaging_time_s")
        > v(shift, "non-optimized", "engaging_time_s") + TIME_MARGIN_S
    )


@cache
def first_gear_shift(k_rg: float) -> ShiftMetrics:
    """The 2->1 downshift of the study (Fig. 6.3) with k_rg on the 1st gear."""
    p = params("optimized").replace(unilateral={"k_rg": [k_rg, 4000.0, 2500.0]})
    res = simulate(Scenario(gears=(2, 1), motor_rpm=MOTOR_RPM, synchronizer="unilateral", params=p))
    return res.shifts[0]


@cache
def rig_shift(motor_rpm: float, dspeed_rpm: float) -> ShiftMetrics:
    """One engagement on the rig topology (ch. 7.2-7.3, the unilateral prototype)."""
    p = Params().replace(control={"dspeed_rpm": dspeed_rpm})
    res = simulate(
        Scenario(topology="rig", synchronizer="unilateral", motor_rpm=motor_rpm, params=p)
    )
    return res.shifts[0]


def first_gear_engages(k_rg: float) -> bool:
    """Whether the 2->1 downshift of the study engages with k_rg on the 1st gear."""
    return first_gear_shift(k_rg).engaged


ORDERINGS: list[Ordering] = [
    *[
        Ordering(
            f"Table 6.2: {a}->{b} torque peak >= 10 % lower with the optimized springs",
            _lower_optimized((a, b), "torque_peak_nm"),
        )
        for a, b in _T62
    ],
    *[
        Ordering(
            f"Table 6.2: {a}->{b} max jerk >= 10 % lower with the optimized springs",
            _lower_optimized((a, b), "max_jerk_mps3"),
        )
        for a, b in _T62
    ],
    *[
        Ordering(
            f"Table 6.1: engaging into gear {b} takes >= 5 ms longer with the optimized spring",
            _longer_optimized((a, b)),
        )
        for a, b in _T61
    ],
    Ordering(
        "Table 6.1: non-optimized engaging time falls from 1st to 2nd to 3rd gear",
        lambda v: (
            v((2, 1), "non-optimized", "engaging_time_s")
            > v((1, 2), "non-optimized", "engaging_time_s")
            > v((2, 3), "non-optimized", "engaging_time_s")
        ),
    ),
    Ordering(
        "ch. 6.3 (Fig. 6.3): the 2->1 torque peak with 1000 Nm/rad is >= 10 % above that with"
        " 10000 (thesis 105.5 against about 40 Nm)",
        lambda v: (
            first_gear_shift(10000.0).torque_peak_nm
            < MARGIN * first_gear_shift(1000.0).torque_peak_nm
        ),
        from_tables=False,
    ),
    Ordering(
        "ch. 6.3 (Fig. 6.3): the 2->1 torque peaks with 10000 and 13000 Nm/rad differ by less"
        " than 10 % (thesis 'no significant difference', about 40 Nm)",
        lambda v: _close(
            first_gear_shift(13000.0).torque_peak_nm, first_gear_shift(10000.0).torque_peak_nm
        ),
        from_tables=False,
    ),
    Ordering(
        "ch. 6.3 (Fig. 6.3): the 2->1 engagement takes >= 5 ms longer with 10000 Nm/rad than"
        " with 1000 ('the engaging duration increases')",
        lambda v: (
            first_gear_shift(10000.0).engaging_time_s
            > first_gear_shift(1000.0).engaging_time_s + TIME_MARGIN_S
        ),
        from_tables=False,
    ),
    Ordering(
        "ch. 7.3 (Fig. 7.10): on the rig at 35 rpm the torque peaks at 200 and 300 rpm differ"
        " by less than 10 % ('no significant difference')",
        lambda v: _close(
            rig_shift(300.0, 35.0).torque_peak_nm, rig_shift(200.0, 35.0).torque_peak_nm
        ),
        from_tables=False,
    ),
    Ordering(
        "ch. 6.3: the 1st gear engages with 13000 Nm/rad (its critical stiffness)",
        lambda v: first_gear_engages(13000.0),
        from_tables=False,
    ),
    Ordering(
        "ch. 6.3: the 1st gear does not engage well above 13000 Nm/rad (20000)",
        lambda v: not first_gear_engages(20000.0),
        from_tables=False,
    ),
]
