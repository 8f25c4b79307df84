"""Summary PNGs of a sweep: each metric against each factor (matplotlib, headless)."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from bench.study import Study
from sim.params import parameter_unit

# Scatter plots of more points than this show nothing more and take long to draw.
MAX_PLOTTED = 20000


def _number(text: str) -> float:
    if text in ("true", "false"):
        return 1.0 if text == "true" else 0.0
    try:
        return float(text) if text else math.nan
    except ValueError:
        return math.nan


def plot_summary(study: Study, rows: list[dict[str, str]], folder: Path) -> list[Path]:
    """Write one PNG per metric, one panel per factor; return the files written."""
    if not rows:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    if len(rows) > MAX_PLOTTED:  # every k-th row: deterministic, spread over the study
        rows = rows[:: math.ceil(len(rows) / MAX_PLOTTED)]
    factors = study.factor_names
    engaged = np.array([r["status"] == "ok" for r in rows])
    written = []
    for metric in study.spec.outputs.metrics:
        y = np.array([_number(r[metric]) for r in rows])
        if not np.isfinite(y).any():
            continue  # never a number (max jerk or shifting time on the rig): nothing to draw
        n = len(factors)
        ncol = min(n, 3)
        nrow = math.ceil(n / ncol)
        fig, axes = plt.subplots(
            nrow, ncol, figsize=(4.5 * ncol, 3.4 * nrow), squeeze=False, constrained_layout=True
        )
        for ax, name in zip(axes.flat, factors, strict=False):
            texts = [r[name] for r in rows]
            x = np.array([_number(t) for t in texts])
            labels: list[str] = []
            if np.isnan(x).any():  # categorical: profile, gears, topology
                labels = sorted(set(texts), key=texts.index)
                x = np.array([labels.index(t) for t in texts], dtype=float)
            ax.plot(x[engaged], y[engaged], "o", ms=4, alpha=0.7, label="engaged")
            if (~engaged).any():
                yy = np.where(np.isnan(y[~engaged]), np.nanmin(y, initial=0.0), y[~engaged])
                ax.plot(x[~engaged], yy, "x", color="tab:red", label="not engaged / error")
                ax.legend(fontsize=7)
            if labels:
                ax.set_xticks(range(len(labels)), labels)
            ax.set_xlabel(_with_unit(name, parameter_unit(name)))
            ax.set_ylabel(_with_unit(metric))
            ax.grid(alpha=0.3)
        for ax in list(axes.flat)[n:]:
            ax.set_visible(False)
        fig.suptitle(f"{study.name}: {metric}")
        path = folder / f"{metric.replace('.', '_')}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        written.append(path)
    return written


_UNITS = {"_nm": "Nm", "_s": "s", "_mps3": "m/s³", "_rpm": "rpm", "_pct": "%"}


def _with_unit(key: str, unit: str = "") -> str:
    """The key with its unit, given or named by its suffix: torque_peak_nm [Nm]."""
    if not unit:
        unit = next((u for suffix, u in _UNITS.items() if key.endswith(suffix)), "")
    return f"{key} [{unit}]" if unit else key
