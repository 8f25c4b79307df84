"""Sobol sensitivity indices of a study's metrics over its factors (SALib).

SALib (an optional extra: it pulls in pandas) draws the Saltelli sample of the factor
ranges, N (D + 2) points for D factors and N = ``sampling.points`` base samples, and
estimates first-order (S1) and total (ST) indices with bootstrap confidence intervals.
The points run as any sweep's do (same table, resume, Dask); the indices go to
``sensitivity.csv``.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Any

import numpy as np

from bench.study import Point, Study, StudyFileError

CONF_LEVEL = 0.95
RESAMPLES = 200
INSTALL_HINT = 'pip install "harpoon-bench[sensitivity]"'


class SensitivityUnavailable(RuntimeError):
    """SALib is not installed."""


def require_salib() -> None:
    """Raise SensitivityUnavailable with the install command if SALib is missing."""
    try:
        import SALib  # noqa: F401
    except ImportError:
        raise SensitivityUnavailable(
            f"--sensitivity needs SALib, an optional extra: {INSTALL_HINT}"
        ) from None


def problem(study: Study) -> dict[str, Any]:
    """SALib's problem: every factor must be a range (log ranges sampled in log space)."""
    bounds = []
    for f in study.factors:
        if f.range is None:
            raise StudyFileError(
                f"{study.source}: factor {f.name}: --sensitivity needs a 'range' on every "
                "factor (Sobol indices are over continuous factors)"
            )
        lo, hi = f.range
        bounds.append([math.log(lo), math.log(hi)] if f.log else [lo, hi])
    return {"num_vars": len(bounds), "names": study.factor_names, "bounds": bounds}


def _base_samples(study: Study) -> int:
    n = int(study.spec.sampling.points or 0)
    if n < 2 or n & (n - 1):
        raise StudyFileError(
            f"{study.source}: sampling.points = {study.spec.sampling.points}: --sensitivity "
            "takes it as the Saltelli base sample N, which must be a power of 2 (>= 2)"
        )
    return n


def saltelli_points(study: Study) -> list[Point]:
    """The Saltelli sample as study points (N (D + 2) of them), seeded by the study."""
    require_salib()
    from SALib.sample import sobol as sobol_sample

    prob = problem(study)
    x = sobol_sample.sample(prob, _base_samples(study), calc_second_order=False, seed=study.seed)
    logs = [f.log for f in study.factors]
    return [
        Point(i, tuple(float(math.exp(v) if lg else v) for v, lg in zip(row, logs, strict=True)))
        for i, row in enumerate(x)
    ]


def _value(text: str) -> float:
    if text in ("true", "false"):
        return 1.0 if text == "true" else 0.0
    return float(text) if text else math.nan


def analyze(study: Study, rows: dict[int, dict[str, str]]) -> list[dict[str, Any]]:
    """S1, ST and their confidence half-widths of each metric for each factor.

    A metric with a missing value at any point (a point that failed or did not engage)
    cannot be analysed: its rows say how many points are missing.
    """
    require_salib()
    from SALib.analyze import sobol

    prob = problem(study)
    n_points = len(saltelli_points(study))
    out: list[dict[str, Any]] = []
    for metric in study.spec.outputs.metrics:
        y = np.array([_value(rows[i][metric]) if i in rows else math.nan for i in range(n_points)])
        missing = int(np.isnan(y).sum())
        if missing:
            for name in prob["names"]:
                out.append({"metric": metric, "factor": name, "missing_points": missing})
            continue
        si = sobol.analyze(
            prob,
            y,
            calc_second_order=False,
            num_resamples=RESAMPLES,
            conf_level=CONF_LEVEL,
            seed=study.seed,
        )
        for j, name in enumerate(prob["names"]):
            out.append(
                {
                    "metric": metric,
                    "factor": name,
                    "S1": float(si["S1"][j]),
                    "S1_conf": float(si["S1_conf"][j]),
                    "ST": float(si["ST"][j]),
                    "ST_conf": float(si["ST_conf"][j]),
                    "missing_points": 0,
                }
            )
    return out


SENS_COLUMNS = ("metric", "factor", "S1", "S1_conf", "ST", "ST_conf", "missing_points")


def analyze_to_file(study: Study, rows: dict[int, dict[str, str]], path: Path) -> Path:
    """Write the indices to a CSV (conf: half-width of the 95 % interval); return the path."""
    table = analyze(study, rows)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(SENS_COLUMNS)
        for r in table:
            w.writerow([_cell(r.get(c)) for c in SENS_COLUMNS])
    return path


def _cell(v: Any) -> str:
    if v is None:
        return ""
    return repr(v) if isinstance(v, float) else str(v)
