"""Fit the unstated synchronizer values to thesis Tables 9.3 and 9.5 (and only to them).

    python -m tests.validation.fit_unstated [--points N] [--seed S] [--workers W]
    python -m tests.validation.fit_unstated --phases [--span groove|pitch] [--values N]

The first form searches the geometry; --phases then scans each gear's prong alignment
(ring_phase_rad) over the rows that shift into that gear, the other values as in force.

Random (Latin hypercube) search, since the objective is not smooth: where a prong lands
decides its path through Table 9.1, and a small change in a value can switch the path.
Objective: mean over the 17 rows of log(peak_model / peak_thesis)^2 +
log(t_model / t_thesis)^2, a row that does not engage counting as a factor e^2 off, plus
0.25 for every ordering of tables.FIT_ORDERINGS the model breaks (by its sign).
Prints the best points and writes them to the JSON file given with --out.
"""

from __future__ import annotations

import argparse
import json
import math
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.stats import qmc

from sim import ParameterError, Params, Scenario, simulate
from tests.validation.tables import FIT_ORDERINGS, ORDERINGS, row_within, run_all, run_row


@dataclass(frozen=True)
class Factor:
    """One fitted value and its search range (log-spaced when log is set)."""

    name: str
    lo: float
    hi: float
    log: bool = False

    def value(self, u: float) -> float:
        """Map u in [0, 1] onto the range."""
        if self.log:
            return math.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)


FACTORS = (
    Factor("tip_offset_rad", 1e-5, 1e-2, log=True),
    # Below about 0.01 mm a chamfer is crossed in a few 20 us steps and the result
    # depends on the step (the step-halving test fails): that is the lower bound.
    Factor("chamfer_axial_m", 1e-5, 1e-3, log=True),
    Factor("ring_tooth_rad", 0.05, 0.5),
    Factor("ring_phase_frac", -1.0, 1.0),  # of the groove half-clearance, all gears
    Factor("precompression_rad", 1e-5, 1e-2, log=True),
)


def params_for(values: dict[str, float]) -> Params:
    """Params with the fitted values set (ring_phase given as a fraction of theta_clr / 2)."""
    sync = {k: v for k, v in values.items() if not k.startswith("ring_phase_frac")}
    p = Params().replace(synchronizer=sync)
    half = 0.5 * p.synchronizer.clearance_rad
    fracs = [
        values.get(f"ring_phase_frac_{g}", values.get("ring_phase_frac", 0.0)) for g in (1, 2, 3)
    ]
    return p.replace(synchronizer={"ring_phase_rad": [f * half for f in fracs]})


def objective(values: dict[str, float]) -> float:
    """Mean squared log error over all rows (inf if the values are invalid)."""
    try:
        params = params_for(values)
    except ParameterError:
        return math.inf
    results = run_all(params)
    return _error(results) + 0.25 * sum(not fit(results) for fit in FIT_ORDERINGS)


def _error(results: dict) -> float:  # type: ignore[type-arg]
    err = 0.0
    for row, m in results.items():
        if not m.engaged:
            err += 2.0
            continue
        err += math.log(m.torque_peak_nm / row.peak) ** 2
        err += math.log(m.engaging_time_s / row.time_s) ** 2
    return err / len(results)


def _checks(params: Params, results: dict) -> list[bool]:  # type: ignore[type-arg]
    """The issue's other checks on these values: step halving in every Table 9.3 row, and
    the Fig. 9.5 upshift's shifting time near 0.85 s (the tests assert the same)."""
    fine = params.replace(numerics={"dt_s": 0.5 * params.numerics.dt_s})
    oks = []
    for row, m in results.items():
        if row.table != "9.3":
            continue
        h = run_row(row, fine)
        oks.append(
            m.engaged
            and h.engaged
            and abs(m.torque_peak_nm - h.torque_peak_nm) < 0.01 * h.torque_peak_nm
            and abs(m.engaging_time_s - h.engaging_time_s) < 1e-3
        )
    fig_9_5 = simulate(Scenario(gears=(1, 2), motor_rpm=1800.0, params=params)).shifts[0]
    oks.append(fig_9_5.engaged and abs(fig_9_5.shift_time_s - 0.85) <= 0.1)
    return oks


def scan_phases(n: int = 41, *, span: str = "groove") -> list[float]:
    """Best alignment per gear by one pass of coordinate search over the full objective.

    Each gear's value moves over n fractions of theta_clr / 2 (span "groove": the prong
    starts within the groove window and passes the ring untouched) or of half the tooth
    pitch (span "pitch": every angle, including those on the ring tooth, where the prong
    meets the ring chamfer in stage 2 as the thesis's 2->1 engagement does, point A of
    Fig. 9.7a) with the others held. A ring is only met by shifts into its own gear, but
    the orderings compare gears, so every step scores all rows. The score adds 0.25 for
    each check of _checks that fails, so the alignment chosen also keeps the step-size
    convergence and the Fig. 9.5 shifting time.
    """
    base = Params()
    sy = base.synchronizer
    if span not in ("groove", "pitch"):
        raise ValueError(f"span = {span!r}: must be 'groove' or 'pitch'")
    half = 0.5 * (sy.clearance_rad if span == "groove" else sy.pitch_rad)
    fracs = np.linspace(-1.0, 1.0, n)
    if span == "pitch":
        fracs = fracs[:-1]  # over a pitch, -half and +half are one angle
    phases = list(sy.ring_phase_rad)
    for gear in (1, 2, 3):
        scores = []
        for frac in fracs:
            trial = list(phases)
            trial[gear - 1] = float(frac) * half
            params = base.replace(synchronizer={"ring_phase_rad": trial})
            results = run_all(params)
            score = _error(results) + 0.25 * sum(not fit(results) for fit in FIT_ORDERINGS)
            score += 0.25 * sum(not ok for ok in _checks(params, results))
            scores.append((score, float(frac)))
        err, frac = min(scores)
        print(
            f"gear {gear}: best fraction {frac:+.2f} ({frac * half:+.4f} rad), objective {err:.4f}"
        )
        phases[gear - 1] = frac * half
    return phases


def _summary(params: Params) -> str:
    """Rows within both tolerances, orderings and checks held, and the log error."""
    results = run_all(params)
    both = sum(row_within(r, m) for r, m in results.items())
    held = sum(o.holds(results) for o in ORDERINGS)
    fit_held = sum(fit(results) for fit in FIT_ORDERINGS)
    checks = _checks(params, results)
    return (
        f"{both} of {len(results)} rows within both tolerances; orderings held "
        f"{held} of {len(ORDERINGS)} with the margin, the fit's {fit_held} of "
        f"{len(FIT_ORDERINGS)} by sign; checks passed {sum(checks)} of {len(checks)}; "
        f"mean squared log error {_error(results):.4f}"
    )


def _eval(u: np.ndarray) -> tuple[float, dict[str, float]]:
    values = {f.name: f.value(float(x)) for f, x in zip(FACTORS, u, strict=True)}
    return objective(values), values


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=256)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", default="fit-unstated.json")
    ap.add_argument("--phases", action="store_true", help="scan the per-gear alignment only")
    ap.add_argument(
        "--span",
        choices=("groove", "pitch"),
        default="groove",
        help="--phases over the groove window (the fit in force) or a whole tooth pitch",
    )
    ap.add_argument("--values", type=int, default=41, help="--phases: values per gear")
    args = ap.parse_args()
    if args.phases:
        found = scan_phases(args.values, span=args.span)
        print("ring_phase_rad =", [round(v, 4) for v in found])
        report = _summary(Params().replace(synchronizer={"ring_phase_rad": found}))
        print(report)
        return
    sample = qmc.LatinHypercube(d=len(FACTORS), seed=args.seed).random(args.points)
    results = []
    with ProcessPoolExecutor(args.workers) as pool:
        for i, (err, values) in enumerate(pool.map(_eval, sample, chunksize=4)):
            results.append((err, values))
            if (i + 1) % 32 == 0:
                best = min(results, key=lambda r: r[0])
                print(f"{i + 1}/{args.points} best {best[0]:.4f} {best[1]}", flush=True)
    results.sort(key=lambda r: r[0])
    for err, values in results[:5]:
        print(f"{err:.4f} {values}")
    with open(args.out, "w", encoding="utf-8") as fh:
        json.dump([{"objective": e, **v} for e, v in results[:20]], fh, indent=1)


if __name__ == "__main__":
    main()
