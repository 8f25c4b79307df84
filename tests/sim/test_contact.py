"""Contact laws and the ring spring against closed forms (App. A, App. B, eqs. 9.6, 9.9)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from sim import Params
from sim import layout as L
from sim.contact import chamfer_force, impact, step
from sim.synchronizer import ring_spring


@given(st.floats(0.0, 1.0))
def test_step_is_the_cubic_of_eq_10_2(frac: float) -> None:
    q0, q1, h0, h1 = 0.2, 1.7, -1.0, 3.0
    q = q0 + frac * (q1 - q0)
    expected = h0 + (h1 - h0) * frac**2 * (3 - 2 * frac)
    assert math.isclose(step(q, q0, q1, h0, h1), expected, rel_tol=1e-12, abs_tol=1e-12)


def test_step_outside_and_at_the_ends() -> None:
    assert step(-5.0, 0.0, 1.0, 0.0, 1.0) == 0.0
    assert step(5.0, 0.0, 1.0, 0.0, 1.0) == 1.0
    assert step(0.5, 0.0, 1.0, 0.0, 1.0) == 0.5


@given(st.floats(1e-7, 1e-2), st.floats(-5.0, 5.0))
def test_impact_is_eq_10_1(q: float, qdot: float) -> None:
    k, c, n, q1 = 1e6, 0.9604, 1.5, 1e-4
    d = min(q / q1, 1.0)
    expected = max(0.0, k * q**n + c * qdot * d * d * (3 - 2 * d))
    assert math.isclose(impact(q, qdot, k, c, n, q1), expected, rel_tol=1e-9, abs_tol=1e-12)


def test_impact_is_zero_without_penetration_and_never_pulls() -> None:
    assert impact(0.0, 10.0, 1e6, 1.0, 1.5, 1e-4) == 0.0
    assert impact(-1e-3, -10.0, 1e6, 1.0, 1.5, 1e-4) == 0.0
    assert impact(1e-9, -1e3, 1e6, 1.0, 1.5, 1e-4) == 0.0


def test_chamfer_force_three_cases_of_eq_10_3() -> None:
    fa, ca, mu, beta = 38.0, 85.0, 0.05, math.radians(60.0)
    tb = math.tan(beta)
    xd = 0.02
    down = (fa - ca * xd) * (1 - mu * tb) / (tb + mu)
    up = (fa + ca * xd) * (1 + mu * tb) / (tb - mu)
    assert math.isclose(chamfer_force(fa, ca, xd, mu, tb, 1e-5), down)
    assert math.isclose(chamfer_force(fa, ca, -xd, mu, tb, 1e-5), up)
    assert math.isclose(chamfer_force(fa, ca, 0.0, mu, tb, 1e-5), fa / tb)
    # Friction always resists the sliding: pushing the prong back needs more force.
    assert up > fa / tb > down
    # Without friction both sliding cases reduce to P cot(beta).
    assert math.isclose(chamfer_force(fa, 0.0, xd, 0.0, tb, 1e-5), fa / tb)


@pytest.mark.parametrize("frac", [-3.0, -1.0, -0.5, 0.0, 0.3, 0.5, 1.0, 3.0])
def test_ring_spring_is_eq_9_6_plus_the_preload_d_of_eq_9_9(frac: float) -> None:
    # T = k_rg delta + c_rg delta' + D T_pre, D = sign(delta) Step(|delta|, 0, theta_q1, 0, 1),
    # T_pre = k_rg theta_rg0; inside the travel limit, so no stop contact.
    prm = Params()
    p = L.pack(prm)
    sy = prm.synchronizer
    g = 1
    delta = frac * sy.preload_ramp_rad
    assert abs(delta) < sy.ring_travel_rad
    y = np.zeros(L.NX)
    y[L.TH_GIN], y[L.W_GIN] = 0.3, 50.0
    ig = p[L.IG1 + g]
    y[L.TH_R + g] = y[L.TH_GIN] * ig + delta
    y[L.W_R + g] = y[L.W_GIN] * ig + 0.2
    k = sy.k_rg[g]
    d = math.copysign(step(abs(delta), 0.0, sy.preload_ramp_rad, 0.0, 1.0), delta)
    expected = k * delta + sy.c_rg * 0.2 + d * k * sy.precompression_rad
    assert ring_spring(y, p, g) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_ring_spring_adds_the_travel_stop_beyond_the_limit() -> None:
    prm = Params()
    p = L.pack(prm)
    sy = prm.synchronizer
    y = np.zeros(L.NX)
    q = 1e-4
    y[L.TH_R] = sy.ring_travel_rad + q  # gear 1, the input shaft at rest at 0
    k = sy.k_rg[0]
    spring = k * y[L.TH_R] + k * sy.precompression_rad
    stop = impact(q, 0.0, sy.k_sr, sy.c_sr, sy.n_exp, sy.q_1)
    assert stop > 0.0
    assert ring_spring(y, p, 0) == pytest.approx(spring + stop, rel=1e-9)
