"""Least-squares fit of torque against voltage, with uncertainty and the sensor's errors.

Formulas (docs/calibration.md has them with their reasons):

- fit: T_i = sum_k c_k V_i^k + e_i by ordinary least squares (numpy.linalg.lstsq).
- statistical covariance C_stat = s^2 (X^T X)^-1, s^2 = RSS / (n - p).
- reference covariance C_ref = A S_T A^T, A = (X^T X)^-1 X^T, where S_T is the covariance
  of the applied torques T_i = m_i g L cos(theta_i): mass and angle independent per point,
  bar length and g shared by all points (one bar, one site), so fully correlated.
- reading: u^2(T(V)) = x^T (C_stat + C_ref) x + s^2, U = k u with k = 2.
- 95 % interval (GUM G.4): the statistical part has n - p degrees of freedom, the
  reference part is taken as exactly known in its distribution (infinite), so
  nu_eff = (n - p) (u^2 / u_stat^2)^2 (Welch-Satterthwaite) and U95 = t_0.975(nu_eff) u.
  With few points k = 2 covers less than 95 % (about 90 % at 5 dof); U95 says how much.
- non-linearity: max |residual of the straight line| / full scale * 100.
- model choice: F = (RSS_1 - RSS_2) / (RSS_2 / (n - 3)), quadratic if p < 0.05.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from calibration import poly
from calibration.points import CalPoint, PointsError, check_points

FloatArray = npt.NDArray[np.float64]

COVERAGE_K = 2.0
F_TEST_ALPHA = 0.05


@dataclass(frozen=True, slots=True)
class Hysteresis:
    """Unloading minus loading, read as torque through the fit, at torques both series hold."""

    torque_nm: tuple[float, ...]
    difference_nm: tuple[float, ...]
    max_abs_nm: float
    max_pct_fs: float


@dataclass(frozen=True, slots=True)
class ZeroReturn:
    """Last zero-torque reading minus the first (in point order), as voltage and torque."""

    difference_v: float
    difference_nm: float
    pct_fs: float


@dataclass(frozen=True, slots=True)
class ModelChoice:
    """Linear against quadratic by an F-test on the extra term (with AIC for reference)."""

    suggested_order: int
    f_statistic: float
    p_value: float
    alpha: float
    aic_linear: float
    aic_quadratic: float
    reason: str


@dataclass(frozen=True, slots=True)
class FitResult:
    """A fitted torque(voltage) curve with its uncertainty and the calibration's errors."""

    order: int
    coefficients: tuple[float, ...]  # ascending powers of voltage
    covariance: tuple[tuple[float, ...], ...]  # statistical + reference
    covariance_stat: tuple[tuple[float, ...], ...]
    covariance_ref: tuple[tuple[float, ...], ...]
    residual_std_nm: float  # standard error of estimate
    dof: int
    r_squared: float
    voltages_v: tuple[float, ...]
    torques_nm: tuple[float, ...]
    residuals_nm: tuple[float, ...]
    u_torques_nm: tuple[float, ...]  # standard uncertainty of each applied torque
    full_scale_nm: float
    nonlinearity_pct_fs: float  # of the best straight line, whatever the order
    max_residual_pct_fs: float  # of this fit
    zero_v: float
    u_zero_v: float
    sensitivity_nm_per_v: float  # dT/dV at zero torque
    valid_range_v: tuple[float, float]
    hysteresis: Hysteresis | None
    zero_return: ZeroReturn | None
    model_choice: ModelChoice | None

    @property
    def u_coefficients(self) -> tuple[float, ...]:
        """Standard uncertainty of each coefficient (square roots of the diagonal)."""
        return tuple(math.sqrt(self.covariance[i][i]) for i in range(len(self.coefficients)))

    def torque_nm(self, voltage_v: npt.ArrayLike) -> FloatArray:
        """Torque for each voltage through the fitted curve."""
        return poly.evaluate(self.coefficients, voltage_v)

    def expanded_uncertainty_nm(
        self, voltage_v: npt.ArrayLike, k: float = COVERAGE_K
    ) -> FloatArray:
        """Expanded uncertainty U = k u of a torque read at each voltage."""
        return poly.expanded_uncertainty_nm(
            self.coefficients, self.covariance, self.residual_std_nm, voltage_v, k
        )

    @property
    def k95_coefficients(self) -> tuple[float, ...]:
        """Coverage factor of a 95 % interval for each coefficient (Student t, nu_eff)."""
        return tuple(
            coverage_factor_95(self.dof, self.covariance[i][i], self.covariance_stat[i][i])
            for i in range(len(self.coefficients))
        )

    @property
    def k95_zero_v(self) -> float:
        """Coverage factor of a 95 % interval for the zero voltage."""
        x0 = np.vander([self.zero_v], self.order + 1, increasing=True)[0]
        tot = float(x0 @ np.array(self.covariance) @ x0)
        return coverage_factor_95(self.dof, tot, float(x0 @ np.array(self.covariance_stat) @ x0))

    def k95_reading(self, voltage_v: float) -> float:
        """Coverage factor of a 95 % interval for a torque read at this voltage."""
        c, s = self.coefficients, self.residual_std_nm  # s^2 shares the fit's dof
        tot = float(poly.reading_variance_nm2(c, self.covariance, s, voltage_v))
        stat = float(poly.reading_variance_nm2(c, self.covariance_stat, s, voltage_v))
        return coverage_factor_95(self.dof, tot, stat)


def coverage_factor_95(dof: int, var_total: float, var_stat: float) -> float:
    """t_0.975 at the Welch-Satterthwaite degrees of freedom (GUM G.4.1).

    Only the statistical part of the variance (``var_stat``, from the fit's residuals)
    carries the fit's ``dof``; the rest counts as infinitely well known.
    """
    from scipy import stats  # here: scipy.stats costs ~0.5 s to import, drivers need none

    if dof <= 0 or var_stat <= 0.0:
        return 1.959963984540054  # all from the reference: normal
    nu = dof * (var_total / var_stat) ** 2 if var_total > 0 else float(dof)
    return float(stats.t.ppf(0.975, nu))


def fit_points(points: Sequence[CalPoint], order: int = 1, source: str = "points") -> FitResult:
    """Fit torque against voltage by least squares; raise PointsError for unusable points."""
    check_points(points, order, source)
    v = np.array([p.voltage_v for p in points])
    t = np.array([p.torque_nm for p in points])
    coef, rss, resid, s, xtx_inv, dof = _least_squares(v, t, order)
    turns = poly.turning_points(coef, (float(v.min()), float(v.max())))
    if turns:
        raise PointsError(
            f"{source}: non-monotonic response: the order-{order} curve turns at "
            f"{turns[0]:.4g} V inside the calibrated range; fit a lower order"
        )
    x = np.vander(v, order + 1, increasing=True)
    a = xtx_inv @ x.T
    s_t = reference_covariance(points)
    cov_stat = s**2 * xtx_inv
    cov_ref = a @ s_t @ a.T
    cov = cov_stat + cov_ref
    tss = float(np.sum((t - t.mean()) ** 2))
    full_scale = float(t.max() - t.min())
    _, _, lin_resid, *_ = _least_squares(v, t, 1)
    range_v = valid_range(coef, v, t)
    zero_v = float(poly.inverse(coef, 0.0, range_v))
    der = np.polynomial.polynomial.polyder(coef)
    sens = float(np.polynomial.polynomial.polyval(zero_v, der))
    x0 = np.vander([zero_v], order + 1, increasing=True)[0]
    u_zero_v = math.sqrt(float(x0 @ cov @ x0)) / abs(sens)
    return FitResult(
        order=order,
        coefficients=tuple(float(c) for c in coef),
        covariance=_tuple2(cov),
        covariance_stat=_tuple2(cov_stat),
        covariance_ref=_tuple2(cov_ref),
        residual_std_nm=s,
        dof=dof,
        r_squared=1.0 - rss / tss if tss > 0 else math.nan,
        voltages_v=tuple(float(x) for x in v),
        torques_nm=tuple(float(x) for x in t),
        residuals_nm=tuple(float(x) for x in resid),
        u_torques_nm=tuple(float(math.sqrt(x)) for x in np.diag(s_t)),
        full_scale_nm=full_scale,
        nonlinearity_pct_fs=100.0 * float(np.max(np.abs(lin_resid))) / full_scale,
        max_residual_pct_fs=100.0 * float(np.max(np.abs(resid))) / full_scale,
        zero_v=zero_v,
        u_zero_v=u_zero_v,
        sensitivity_nm_per_v=sens,
        valid_range_v=range_v,
        hysteresis=_hysteresis(points, coef, full_scale),
        zero_return=_zero_return(points, coef, full_scale),
        model_choice=choose_model(v, t),
    )


def _least_squares(
    v: FloatArray, t: FloatArray, order: int
) -> tuple[FloatArray, float, FloatArray, float, FloatArray, int]:
    x = np.vander(v, order + 1, increasing=True)
    coef, _, rank, sv = np.linalg.lstsq(x, t, rcond=None)
    if rank < order + 1:
        raise PointsError(
            f"order-{order} fit: the voltages do not determine {order + 1} coefficients"
        )
    resid = t - x @ coef
    rss = float(resid @ resid)
    dof = len(v) - (order + 1)
    # (X^T X)^-1 from the SVD X = U S V^T: V S^-2 V^T, better conditioned than inverting X^T X.
    _, sv, vt = np.linalg.svd(x, full_matrices=False)
    xtx_inv = (vt.T / sv**2) @ vt
    return (
        np.asarray(coef, dtype=np.float64),
        rss,
        resid,
        math.sqrt(rss / dof),
        np.asarray(xtx_inv, dtype=np.float64),
        dof,
    )


def valid_range(coef: FloatArray, v: FloatArray, t: FloatArray) -> tuple[float, float]:
    """Return the voltages a fit is valid over: the points' span and the applied torques'.

    Torques between the smallest and largest applied are interpolation, so the fitted
    voltages of those two torques belong to the range even where they fall a little
    outside the measured voltages (Table 7.1's line reads 0 Nm at 1.994 V, the zero point
    was measured at 2.005 V). Nothing beyond the applied torques is.
    """
    span = (float(v.min()), float(v.max()))
    width = span[1] - span[0]
    search = (span[0] - 0.1 * width, span[1] + 0.1 * width)
    if poly.turning_points(coef, search):
        return span
    ends = poly.inverse(coef, np.array([t.min(), t.max()]), search)
    lo, hi = min(span[0], float(ends.min())), max(span[1], float(ends.max()))
    return (lo, hi) if search[0] <= lo and hi <= search[1] else span


def reference_covariance(points: Sequence[CalPoint]) -> FloatArray:
    """Covariance of the applied torques from the mass, bar length, angle and g uncertainties.

    T = m g L cos(theta). Mass and angle are independent per point; bar length and g are
    one bar and one site for the whole calibration, so their terms are fully correlated.
    At theta = 0 the first-order angle term vanishes; the second-order term
    (m g L)^2 cos^2(theta) u_theta^4 / 2 (GUM 5.1.2, a normal angle) is kept.
    """
    n = len(points)
    var = np.zeros(n)
    rel_l = np.zeros(n)
    rel_g = np.zeros(n)
    for i, p in enumerate(points):
        if p.mass_kg is None:
            var[i] = p.u_known_torque_nm**2
            continue
        th = math.radians(p.bar_angle_deg)
        u_th = math.radians(p.u_bar_angle_deg)
        mgl = p.mass_kg * p.g_mps2 * p.bar_length_m
        var[i] = (p.g_mps2 * p.bar_length_m * math.cos(th) * p.u_mass_kg) ** 2 + mgl**2 * (
            math.sin(th) ** 2 * u_th**2 + 0.5 * math.cos(th) ** 2 * u_th**4
        )
        rel_l[i] = p.torque_nm * p.u_bar_length_m / p.bar_length_m
        rel_g[i] = p.torque_nm * p.u_g_mps2 / p.g_mps2
    return np.diag(var) + np.outer(rel_l, rel_l) + np.outer(rel_g, rel_g)


def choose_model(v: FloatArray, t: FloatArray, alpha: float = F_TEST_ALPHA) -> ModelChoice | None:
    """Suggest linear or quadratic by an F-test on the quadratic term (None below 4 points)."""
    n = len(v)
    if n < 4 or len(np.unique(v)) < 3:
        return None
    _, rss1, *_ = _least_squares(v, t, 1)
    _, rss2, *_ = _least_squares(v, t, 2)
    dof2 = n - 3
    if rss2 <= 0.0:
        f_stat, p_value = math.inf, 0.0
    else:
        f_stat = max(0.0, (rss1 - rss2) / (rss2 / dof2))
        from scipy import stats  # here: scipy.stats costs ~0.5 s to import, drivers need none

        p_value = float(stats.f.sf(f_stat, 1, dof2))
    order = 2 if p_value < alpha else 1
    reason = (
        f"F-test on the quadratic term: F = {f_stat:.3g} (1, {dof2} dof), p = {p_value:.3g} "
        f"{'<' if order == 2 else '>='} {alpha:g}: "
        + ("the curvature is significant" if order == 2 else "a straight line suffices")
    )
    return ModelChoice(
        suggested_order=order,
        f_statistic=f_stat,
        p_value=p_value,
        alpha=alpha,
        aic_linear=_aic(rss1, n, 2),
        aic_quadratic=_aic(rss2, n, 3),
        reason=reason,
    )


def _aic(rss: float, n: int, k: int) -> float:
    # Gaussian AIC up to a constant; -inf for a perfect fit.
    return n * math.log(rss / n) + 2 * k if rss > 0 else -math.inf


def _hysteresis(
    points: Sequence[CalPoint], coef: FloatArray, full_scale: float
) -> Hysteresis | None:
    def levels(series: str) -> dict[float, float]:
        by: dict[float, list[float]] = {}
        for p in points:
            if p.series == series:
                by.setdefault(round(p.torque_nm, 9), []).append(p.voltage_v)
        return {k: sum(vs) / len(vs) for k, vs in by.items()}

    up, down = levels("loading"), levels("unloading")
    common = sorted(set(up) & set(down))
    if not common:
        return None
    diff = [float(poly.evaluate(coef, down[k])) - float(poly.evaluate(coef, up[k])) for k in common]
    worst = max(abs(d) for d in diff)
    return Hysteresis(
        torque_nm=tuple(common),
        difference_nm=tuple(diff),
        max_abs_nm=worst,
        max_pct_fs=100.0 * worst / full_scale,
    )


def _zero_return(
    points: Sequence[CalPoint], coef: FloatArray, full_scale: float
) -> ZeroReturn | None:
    zeros = [p for p in points if p.torque_nm == 0.0]
    if len(zeros) < 2:
        return None
    dv = zeros[-1].voltage_v - zeros[0].voltage_v
    dt = float(poly.evaluate(coef, zeros[-1].voltage_v)) - float(
        poly.evaluate(coef, zeros[0].voltage_v)
    )
    return ZeroReturn(difference_v=dv, difference_nm=dt, pct_fs=100.0 * abs(dt) / full_scale)


def _tuple2(a: FloatArray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(x) for x in row) for row in a)
