"""Helpers for the calibration tests: synthetic dead-weight points."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import numpy.typing as npt

from calibration import CalPoint
from calibration.points import Series


def synthetic_points(
    masses_kg: npt.ArrayLike,
    gain_nm_per_v: float,
    zero_v: float,
    noise_v: float = 0.0,
    seed: int = 0,
    series: Series = "loading",
    offset_v: Sequence[float] | None = None,
    **reference: float,
) -> list[CalPoint]:
    """Points of a linear sensor T = gain (V - zero) loaded with masses on the 0.79 m bar."""
    rng = np.random.default_rng(seed)
    masses = [float(m) for m in np.asarray(masses_kg, dtype=np.float64)]
    extra = np.zeros(len(masses)) if offset_v is None else np.asarray(offset_v)
    out = []
    for i, m in enumerate(masses):
        p = CalPoint(voltage_v=0.0, mass_kg=m, series=series, **reference)  # type: ignore[arg-type]
        v = zero_v + p.torque_nm / gain_nm_per_v + noise_v * rng.standard_normal() + extra[i]
        out.append(
            CalPoint(
                voltage_v=float(v),
                mass_kg=m,
                series=series,
                origin=f"synthetic {series} {i}",
                **reference,  # type: ignore[arg-type]
            )
        )
    return out
