"""docs/validation.png: model over thesis for every held number, against the tolerance band.

One marker per number the report holds (torque peak, engaging time) and, hollow, the
jerk it only shows; the shaded band is the tolerance. A model that matched the thesis
would sit on the line at 1. Written by `python -m tests.validation.report`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import matplotlib.ticker

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from sim import ShiftMetrics
from tests.validation import unilateral as uni
from tests.validation.tables import PEAK_TOL, ROWS, TIME_TOL, Row

_TOL = {"torque_peak_nm": PEAK_TOL, "engaging_time_s": TIME_TOL}
_LABEL = {
    "torque_peak_nm": "torque peak",
    "engaging_time_s": "engaging time",
    "max_jerk_mps3": "max jerk",
}
_TICKS = (0.2, 0.25, 0.33, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 10.0, 15.0)
_STYLE = {
    "torque_peak_nm": ("o", "C0"),
    "engaging_time_s": ("s", "C1"),
    "max_jerk_mps3": ("^", "C2"),
}


@dataclass(frozen=True)
class Point:
    """One model-over-thesis ratio of the figure."""

    label: str  # the row, as on the x axis
    metric: str  # ShiftMetrics attribute
    ratio: float  # model / thesis (nan if the model did not engage)
    tol: float | None  # the row's tolerance, None for a number only shown

    @property
    def within(self) -> bool | None:
        """Whether the ratio lies in the band (None for a number only shown)."""
        if self.tol is None:
            return None
        return math.isfinite(self.ratio) and abs(self.ratio - 1.0) <= self.tol


def _ratio(model: float, thesis: float) -> float:
    return model / thesis if math.isfinite(model) and thesis else math.nan


def bilateral_points(results: dict[Row, ShiftMetrics]) -> list[Point]:
    """Tables 9.3 and 9.5, row by row: peak and engaging time held, jerk shown."""
    pts = []
    for row in ROWS:
        m = results[row]
        label = f"{row.table} {row.gears[0]}->{row.gears[1]} k{row.k_rg:g}"
        for metric, thesis in (
            ("torque_peak_nm", row.peak),
            ("engaging_time_s", row.time_s),
            ("max_jerk_mps3", row.jerk),
        ):
            model = float(getattr(m, metric)) if m.engaged else math.nan
            pts.append(Point(label, metric, _ratio(model, thesis), _TOL.get(metric)))
    return pts


def unilateral_points() -> list[Point]:
    """Tables 6.1 and 6.2, as the report lists them."""
    pts = []
    for row in uni.ROWS:
        label = f"{row.table} {row.shift[0]}->{row.shift[1]} {row.springs[:3]}"
        pts.append(
            Point(label, row.metric, _ratio(uni.model_value(row), row.thesis), uni.tolerance(row))
        )
    return pts


def draw(bilateral: list[Point], unilateral: list[Point], out: Path) -> None:
    """Write the two-panel PNG (bilateral above, unilateral below)."""
    fig, axes = plt.subplots(2, 1, figsize=(12, 8.5), layout="constrained")
    panels = (
        (axes[0], bilateral, "Bilateral, thesis Tables 9.3 and 9.5"),
        (axes[1], unilateral, "Unilateral, thesis Tables 6.1 and 6.2 (1->2->3->2->1)"),
    )
    for ax, pts, title in panels:
        labels = list(dict.fromkeys(p.label for p in pts))
        x_of = {lab: i for i, lab in enumerate(labels)}
        tol = max((p.tol for p in pts if p.tol is not None), default=0.25)
        ax.axhspan(1.0 - tol, 1.0 + tol, color="0.88", label=f"tolerance +-{tol:.0%}")
        ax.axhline(1.0, color="0.4", lw=0.8)
        for metric, (marker, color) in _STYLE.items():
            sel = [p for p in pts if p.metric == metric and math.isfinite(p.ratio)]
            if not sel:
                continue
            shown = sel[0].tol is None
            ax.scatter(
                [x_of[p.label] for p in sel],
                [p.ratio for p in sel],
                marker=marker,
                s=36,
                facecolors="none" if shown else color,
                edgecolors=color,
                label=_LABEL[metric] + (" (shown, not held)" if shown else ""),
                zorder=3,
            )
        held = [p for p in pts if p.within is not None]
        n_ok = sum(bool(p.within) for p in held)
        ax.set_title(f"{title}: {n_ok} of {len(held)} held numbers within tolerance")
        ax.set_yscale("log")
        ratios = [p.ratio for p in pts if math.isfinite(p.ratio)]
        ticks = [
            t
            for t in _TICKS
            if min(ratios, default=1.0) / 1.3 <= t <= max(ratios, default=1.0) * 1.3
        ]
        ax.set_yticks(ticks, [f"{t:g}" for t in ticks])
        ax.yaxis.set_minor_locator(matplotlib.ticker.NullLocator())
        ax.set_ylabel("model / thesis (log)")
        ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=8)
        ax.grid(axis="y", which="both", alpha=0.3)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.0, 1.0))
    fig.savefig(out, dpi=110)
    plt.close(fig)
