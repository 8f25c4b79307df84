"""Polynomial torque(voltage) curves: evaluation, a monotonic inverse, reading uncertainty.

Coefficients are in ascending powers of voltage: T = c0 + c1 V + c2 V^2 + ...
Shared by a fresh fit and a loaded calibration file, so both read torques the same way.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from numpy.polynomial import polynomial as P

FloatArray = npt.NDArray[np.float64]

# Newton steps after the table lookup; the table error is already ~1e-7 of the span.
_NEWTON_STEPS = 3
_TABLE_POINTS = 1025


def evaluate(coefficients: npt.ArrayLike, voltage_v: npt.ArrayLike) -> FloatArray:
    """Return the torque for each voltage."""
    c = np.asarray(coefficients, dtype=np.float64)
    v = np.asarray(voltage_v, dtype=np.float64)
    return np.asarray(P.polyval(v, c), dtype=np.float64)


def turning_points(coefficients: npt.ArrayLike, range_v: tuple[float, float]) -> list[float]:
    """Return the voltages inside ``range_v`` where dT/dV changes sign (none if monotonic)."""
    c = np.asarray(coefficients, dtype=np.float64)
    if c.size <= 2:
        return []
    der = P.polyder(c)
    roots = P.polyroots(der)
    lo, hi = range_v
    real = roots[np.abs(roots.imag) <= 1e-12 * max(1.0, float(np.max(np.abs(roots))))].real
    inside = [float(r) for r in real if lo < r < hi]
    # A double root touches zero without a sign change: the curve stays monotonic.
    return [
        r
        for r in inside
        if np.sign(P.polyval(r - 1e-9 * (hi - lo), der))
        != np.sign(P.polyval(r + 1e-9 * (hi - lo), der))
    ]


def inverse(
    coefficients: npt.ArrayLike, torque_nm: npt.ArrayLike, range_v: tuple[float, float]
) -> FloatArray:
    """Return the voltage giving each torque, for a curve monotonic over ``range_v``.

    Inside the range: a lookup in a dense table of the curve, refined by Newton steps kept
    inside the table cell, so the answer cannot jump to another branch of the polynomial.
    Beyond the range the curve is continued as a straight line with the end slope (what a
    simulated sensor needs to produce an out-of-range voltage the driver then flags).
    """
    t = np.asarray(torque_nm, dtype=np.float64)
    c = np.asarray(coefficients, dtype=np.float64)
    if c.size == 2:
        return np.asarray((t - c[0]) / c[1])
    lo, hi = range_v
    grid = np.linspace(lo, hi, _TABLE_POINTS)
    curve = evaluate(c, grid)
    rising = curve[-1] > curve[0]
    table_t, table_v = (curve, grid) if rising else (curve[::-1], grid[::-1])
    v = np.interp(t, table_t, table_v)
    cell = np.clip(np.searchsorted(table_t, t), 1, _TABLE_POINTS - 1)
    v_a, v_b = table_v[cell - 1], table_v[cell]
    v_min, v_max = np.minimum(v_a, v_b), np.maximum(v_a, v_b)
    der = P.polyder(c)
    inside = (t >= table_t[0]) & (t <= table_t[-1])
    for _ in range(_NEWTON_STEPS):
        step = (evaluate(c, v) - t) / P.polyval(v, der)
        v = np.where(inside, np.clip(v - step, v_min, v_max), v)
    below, above = t < table_t[0], t > table_t[-1]
    for mask, end_v in ((below, table_v[0]), (above, table_v[-1])):
        if np.any(mask):
            slope = float(P.polyval(end_v, der))
            end_t = float(evaluate(c, end_v))
            v = np.where(mask, end_v + (t - end_t) / slope, v)
    return np.asarray(v)


def reading_variance_nm2(
    coefficients: npt.ArrayLike,
    covariance: npt.ArrayLike,
    residual_std_nm: float,
    voltage_v: npt.ArrayLike,
) -> FloatArray:
    """Return u^2 of a torque read through the curve at each voltage.

    u^2(T(V)) = x^T C x + s^2 with x = (1, V, V^2, ...): the curve's own uncertainty
    (C, the coefficient covariance including the reference torques') plus the scatter of
    one reading about the curve (s, the standard error of estimate).
    """
    v = np.atleast_1d(np.asarray(voltage_v, dtype=np.float64))
    x = np.vander(v, np.size(coefficients), increasing=True)
    cov = np.asarray(covariance, dtype=np.float64)
    curve_var = np.einsum("ij,jk,ik->i", x, cov, x)
    out = curve_var + residual_std_nm**2
    return out.reshape(np.shape(voltage_v))


def expanded_uncertainty_nm(
    coefficients: npt.ArrayLike,
    covariance: npt.ArrayLike,
    residual_std_nm: float,
    voltage_v: npt.ArrayLike,
    k: float,
) -> FloatArray:
    """Return U = k u of a torque read at each voltage (u from ``reading_variance_nm2``)."""
    var = reading_variance_nm2(coefficients, covariance, residual_std_nm, voltage_v)
    return np.asarray(k * np.sqrt(var))
