"""Fit the unstated synchronizer values to thesis Tables 9.3 and 9.5 (and only to them).

    python -m tests.validation.fit_unstated [--points N] [--seed S] [--workers W]
    python -m tests.validation.fit_unstated --phases

The first form searches the geometry; --phases then scans each gear's prong alignment
(ring_phase_rad) over the rows that shift into that gear, the other values as in force.

Random (Latin hypercube) search, since the objective is not smooth: where a prong lands
decides its path through Table 9.1, and a small change in a value can switch the path.
Objective: mean over the 17 rows of log(peak_model / peak_thesis)^2 +
log(t_model / t_thesis)^2, a row that does not engage counting as a factor e^2 off.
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

from sim import ParameterError, Params
from tests.validation.tables import ROWS, run_row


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
    Factor("tip_offset_rad", 1e-4, 1e-2, log=True),
    Factor("chamfer_axial_m", 1e-5, 1e-3, log=True),
    Factor("ring_tooth_rad", 0.05, 0.5),
    Factor("ring_phase_frac", -1.0, 1.0),  # of the groove half-clearance, all gears
    Factor("precompression_rad", 1e-4, 1e-2, log=True),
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
    return row_error(ROWS, params)


def row_error(rows: list, params: Params) -> float:  # type: ignore[type-arg]
    """Mean squared log error of torque peak and engaging time over rows."""
    err = 0.0
    for row in rows:
        m = run_row(row, params)
        if not m.engaged:
            err += 2.0
            continue
        err += math.log(m.torque_peak_nm / row.peak) ** 2
        err += math.log(m.engaging_time_s / row.time_s) ** 2
    return err / len(rows)


def scan_phases(n: int = 41) -> list[float]:
    """Best alignment per gear, as a fraction of theta_clr / 2 (the gears are separable)."""
    base = Params()
    half = 0.5 * base.synchronizer.clearance_rad
    best = []
    for gear in (1, 2, 3):
        rows = [r for r in ROWS if r.gears[1] == gear]
        scores = []
        for frac in np.linspace(-1.0, 1.0, n):
            phases = list(base.synchronizer.ring_phase_rad)
            phases[gear - 1] = float(frac) * half
            scores.append(
                (
                    row_error(rows, base.replace(synchronizer={"ring_phase_rad": phases})),
                    float(frac),
                )
            )
        err, frac = min(scores)
        print(f"gear {gear}: best fraction {frac:+.2f} ({frac * half:+.4f} rad), error {err:.4f}")
        best.append(frac * half)
    return best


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
    args = ap.parse_args()
    if args.phases:
        print("ring_phase_rad =", [round(v, 4) for v in scan_phases()])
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
