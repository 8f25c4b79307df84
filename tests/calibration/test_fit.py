"""The fit: Table 7.1, closed forms, numpy, coverage, reference uncertainty, hysteresis."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats

from calibration import CalPoint, PointsError, example_points_path, fit_points, read_points_csv
from calibration.fit import choose_model, reference_covariance
from tests.calibration.conftest import synthetic_points

THESIS_CSV = Path("/work/shared/reference/table-7-1-calibration.csv")
MASSES = [0, 1, 2, 3, 4, 5, 6.1]


def table_7_1() -> tuple[np.ndarray, np.ndarray]:
    pts = read_points_csv(example_points_path())
    return np.array([p.voltage_v for p in pts]), np.array([p.torque_nm for p in pts])


def test_table_7_1_matches_the_closed_form_least_squares() -> None:
    v, t = table_7_1()
    fit = fit_points(read_points_csv(example_points_path()))
    sxx = np.sum((v - v.mean()) ** 2)
    slope = np.sum((v - v.mean()) * (t - t.mean())) / sxx
    intercept = t.mean() - slope * v.mean()
    assert fit.coefficients[1] == pytest.approx(slope, abs=1e-9)
    assert abs(fit.coefficients[1] - 25.245) < 0.01  # the T = 25.245 V - 50.33
    assert fit.coefficients[0] == pytest.approx(-50.33, abs=0.005)
    assert fit.zero_v == pytest.approx(2.0, abs=0.01)
    np.testing.assert_allclose(fit.residuals_nm, t - (intercept + slope * v), atol=1e-9)
    reg = stats.linregress(v, t)
    assert fit.r_squared == pytest.approx(reg.rvalue**2, rel=1e-12)
    # No reference uncertainties given: the coefficient uncertainties are the textbook ones.
    assert fit.u_coefficients[1] == pytest.approx(reg.stderr, rel=1e-9)
    assert fit.u_coefficients[0] == pytest.approx(reg.intercept_stderr, rel=1e-9)
    s = math.sqrt(np.sum(np.square(fit.residuals_nm)) / (len(v) - 2))
    assert fit.residual_std_nm == pytest.approx(s, rel=1e-12)
    assert fit.nonlinearity_pct_fs == pytest.approx(
        100 * np.max(np.abs(fit.residuals_nm)) / 47.2262, rel=1e-9
    )
    assert fit.hysteresis is None and fit.zero_return is None
    assert fit.valid_range_v == (pytest.approx(-intercept / slope), 3.879)


def test_shipped_example_is_the_thesis_file() -> None:
    if not THESIS_CSV.exists():
        pytest.skip("thesis reference folder not available")
    ours = [p.to_dict() for p in read_points_csv(example_points_path())]
    theirs = [p.to_dict() for p in read_points_csv(THESIS_CSV)]
    assert ours == theirs


def test_table_7_1_model_choice_is_the_f_test() -> None:
    v, t = table_7_1()
    choice = choose_model(v, t)
    assert choice is not None
    rss1 = np.sum((t - np.polyval(np.polyfit(v, t, 1), v)) ** 2)
    rss2 = np.sum((t - np.polyval(np.polyfit(v, t, 2), v)) ** 2)
    f = (rss1 - rss2) / (rss2 / (len(v) - 3))
    assert choice.f_statistic == pytest.approx(f, rel=1e-9)
    assert choice.p_value == pytest.approx(stats.f.sf(f, 1, len(v) - 3), rel=1e-9)
    assert choice.suggested_order == 2  # p = 0.0056 < 0.05: the 5 kg point bends the line
    assert choice.aic_quadratic < choice.aic_linear


def test_straight_data_suggests_a_line() -> None:
    pts = synthetic_points(np.linspace(0, 6, 13), 25.0, 2.0, noise_v=0.002, seed=3)
    choice = fit_points(pts).model_choice
    assert choice is not None and choice.suggested_order == 1 and choice.p_value >= 0.05


@pytest.mark.parametrize("order", [1, 2, 3])
def test_polynomial_fit_matches_numpy_polyfit(order: int) -> None:
    masses = np.linspace(0, 6, 12)
    pts = synthetic_points(masses, 25.0, 2.0, noise_v=0.003, seed=order)
    # Bend the response a little so every order has something to fit.
    pts = [
        CalPoint(voltage_v=p.voltage_v + 0.002 * (p.voltage_v - 2) ** 2, mass_kg=p.mass_kg)
        for p in pts
    ]
    v = np.array([p.voltage_v for p in pts])
    t = np.array([p.torque_nm for p in pts])
    coef, cov = np.polyfit(v, t, order, cov=True)
    fit = fit_points(pts, order)
    np.testing.assert_allclose(fit.coefficients, coef[::-1], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(np.array(fit.covariance), cov[::-1, ::-1], rtol=1e-6)


def test_coverage_of_the_reported_uncertainty() -> None:
    """Gain and offset fall within k = 2 standard uncertainties in about 95 % of trials."""
    gain, zero = 25.2, 2.0
    masses = np.linspace(0, 6.1, 30)
    trials = 400
    hits = np.zeros(2)
    for seed in range(trials):
        fit = fit_points(synthetic_points(masses, gain, zero, noise_v=0.005, seed=seed))
        true = (-gain * zero, gain)
        hits += [abs(fit.coefficients[k] - true[k]) <= 2 * fit.u_coefficients[k] for k in (0, 1)]
    rate = hits / trials
    # Student t with 28 dof: P(|t| <= 2) = 0.945.
    assert np.all((rate > 0.92) & (rate < 0.975)), rate


def test_coverage_of_the_95_percent_intervals_with_few_points() -> None:
    """7 points, 5 dof: k = 2 covers about 90 %, the Student-t factor (2.57) about 95 %."""
    gain, zero = 25.2, 2.0
    masses = np.array([0.0, 1, 2, 3, 4, 5, 6.1])
    trials = 1000
    k2 = np.zeros(2)
    k95 = np.zeros(2)
    for seed in range(trials):
        fit = fit_points(synthetic_points(masses, gain, zero, noise_v=0.005, seed=seed))
        err = np.abs(np.array(fit.coefficients) - (-gain * zero, gain))
        u = np.array(fit.u_coefficients)
        k2 += err <= 2 * u
        k95 += err <= np.array(fit.k95_coefficients) * u
    assert fit.k95_coefficients == pytest.approx((2.5706, 2.5706), abs=1e-4)
    # Student t, 5 dof: P(|t| <= 2) = 0.898; binomial sd over 1000 trials ~0.01.
    assert np.all((k2 / trials > 0.87) & (k2 / trials < 0.93)), k2 / trials
    assert np.all((k95 / trials > 0.93) & (k95 / trials < 0.97)), k95 / trials


def test_coverage_factor_follows_welch_satterthwaite() -> None:
    from scipy import stats

    from calibration.fit import coverage_factor_95

    # All statistical: t at the fit's dof.
    assert coverage_factor_95(5, 1.0, 1.0) == pytest.approx(stats.t.ppf(0.975, 5))
    # Half the variance from known references: nu_eff = 5 * 2^2 = 20.
    assert coverage_factor_95(5, 2.0, 1.0) == pytest.approx(stats.t.ppf(0.975, 20))
    # Nothing statistical, or no dof: the normal factor.
    assert coverage_factor_95(5, 1.0, 0.0) == pytest.approx(1.959964, abs=1e-6)
    assert coverage_factor_95(0, 1.0, 1.0) == pytest.approx(1.959964, abs=1e-6)
    # More reference uncertainty never widens the factor.
    ks = [coverage_factor_95(5, 1.0 + r, 1.0) for r in (0.0, 0.5, 1.0, 5.0)]
    assert ks == sorted(ks, reverse=True)


@settings(max_examples=60, derandomize=True)
@given(
    gain=st.floats(5.0, 80.0),
    zero=st.floats(0.5, 4.0),
    noise=st.floats(0.0, 0.01),
    n=st.integers(10, 25),
    seed=st.integers(0, 2**31),
)
def test_synthetic_coefficients_are_recovered(
    gain: float, zero: float, noise: float, n: int, seed: int
) -> None:
    pts = synthetic_points(np.linspace(0, 6, n), gain, zero, noise_v=noise, seed=seed)
    fit = fit_points(pts)
    true = (-gain * zero, gain)
    for k in (0, 1):
        tol = 6 * fit.u_coefficients[k] + 1e-9 * (1 + abs(true[k]))
        assert abs(fit.coefficients[k] - true[k]) <= tol
    assert fit.zero_v == pytest.approx(zero, abs=6 * fit.u_zero_v + 1e-9)
    assert abs(sum(fit.residuals_nm)) < 1e-8 * n * max(1.0, fit.full_scale_nm)


def test_bar_length_uncertainty_scales_the_whole_curve() -> None:
    """u(L) is one bar for every point: a pure scale error, c_k u(L)/L, fully correlated."""
    u_l = 0.002
    pts = synthetic_points(MASSES, 25.2, 2.0, u_bar_length_m=u_l)
    fit = fit_points(pts)
    c = np.array(fit.coefficients)
    np.testing.assert_allclose(
        np.array(fit.covariance_ref), np.outer(c, c) * (u_l / 0.79) ** 2, rtol=1e-9
    )
    # Noise-free: all the uncertainty is the reference's.
    assert fit.residual_std_nm < 1e-9
    u_full = fit.expanded_uncertainty_nm(fit.valid_range_v[1])
    assert float(u_full) == pytest.approx(2 * 47.2262 * u_l / 0.79, rel=1e-6)


def test_mass_and_angle_uncertainty_enter_each_point() -> None:
    pts = synthetic_points([1.0, 2.0], 25.0, 2.0, u_mass_kg=0.001, u_bar_angle_deg=1.0)
    cov = reference_covariance(pts)
    u_th = math.radians(1.0)
    for i, m in enumerate([1.0, 2.0]):
        mgl = m * 9.8 * 0.79
        # At theta = 0 only the second-order angle term is left (GUM 5.1.2).
        assert cov[i, i] == pytest.approx((9.8 * 0.79 * 0.001) ** 2 + 0.5 * mgl**2 * u_th**4)
    assert cov[0, 1] == 0.0
    tilted = CalPoint(voltage_v=3.0, mass_kg=2.0, bar_angle_deg=10.0, u_bar_angle_deg=0.5)
    h = 1e-6
    dt_dth = (
        CalPoint(voltage_v=3.0, mass_kg=2.0, bar_angle_deg=10.0 + h).torque_nm
        - CalPoint(voltage_v=3.0, mass_kg=2.0, bar_angle_deg=10.0 - h).torque_nm
    ) / (2 * h)
    var = reference_covariance([tilted])[0, 0]
    first = (dt_dth * 0.5) ** 2
    assert var == pytest.approx(first, rel=0.01)


def test_expanded_uncertainty_formula() -> None:
    fit = fit_points(read_points_csv(example_points_path()), 2)
    v = np.array([2.1, 3.0, 3.8])
    x = np.vander(v, 3, increasing=True)
    u2 = np.einsum("ij,jk,ik->i", x, np.array(fit.covariance), x) + fit.residual_std_nm**2
    np.testing.assert_allclose(fit.expanded_uncertainty_nm(v), 2 * np.sqrt(u2), rtol=1e-12)


def test_hysteresis_and_zero_return_from_loading_and_unloading() -> None:
    gain = 25.0
    up = synthetic_points([0, 2, 4, 6], gain, 2.0, series="loading")
    # Unloading reads 10 mV high at every load and comes back 4 mV high at zero.
    down = synthetic_points(
        [6, 4, 2, 0], gain, 2.0, series="unloading", offset_v=[0.0, 0.01, 0.01, 0.004]
    )
    fit = fit_points(up + down)
    h = fit.hysteresis
    assert h is not None
    assert h.torque_nm == pytest.approx([0.0, 2 * 9.8 * 0.79, 4 * 9.8 * 0.79, 6 * 9.8 * 0.79])
    slope = fit.sensitivity_nm_per_v
    assert h.max_abs_nm == pytest.approx(0.01 * slope, rel=1e-9)
    assert h.max_pct_fs == pytest.approx(100 * 0.01 * slope / (6 * 9.8 * 0.79), rel=1e-9)
    z = fit.zero_return
    assert z is not None
    assert z.difference_v == pytest.approx(0.004, abs=1e-12)
    assert z.difference_nm == pytest.approx(0.004 * slope, rel=1e-9)


def test_a_fit_that_turns_inside_the_range_is_refused() -> None:
    # Monotonic points whose voltage runs away at high load: the quadratic through them
    # peaks at 3.56 V, inside the range, and would read two torques for one voltage.
    volts = [2.0, 2.1, 2.2, 2.3, 2.5, 3.0, 4.0]
    pts = [CalPoint(voltage_v=v, mass_kg=m) for m, v in enumerate(volts)]
    fit_points(pts, 1)
    with pytest.raises(PointsError, match=r"non-monotonic.*turns at 3\.56"):
        fit_points(pts, 2)
