"""Step, impact and chamfer force against their closed forms (App. A, App. B)."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from sim.contact import chamfer_force, impact, step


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
