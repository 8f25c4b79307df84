"""Contact laws of appendices A and B: step function, impact function, chamfer force."""

from __future__ import annotations

import math

from sim.jit import inline

# Numerical regularisation shared by both synchronizer variants (docs/model.md,
# "Regularisation"), not physical parameters:
# relative speed (rad/s) over which flat-face friction mu_sg F_a R_m reaches its full value
# (tanh(w / W_EPS): Coulomb friction without a sign jump at zero sliding speed);
W_EPS = 0.01
# axial speed (m/s) below which a chamfer contact counts as not sliding (App. B, V = 0).
V_EPS = 1e-5


@inline
def step(q: float, q0: float, q1: float, h0: float, h1: float) -> float:
    """Cubic step of App. A, eq. 10.2."""
    if q <= q0:
        return h0
    if q >= q1:
        return h1
    d = (q - q0) / (q1 - q0)
    return h0 + (h1 - h0) * d * d * (3.0 - 2.0 * d)


@inline
def impact(q: float, qdot: float, k: float, c_max: float, n: float, q1: float) -> float:
    """Contact torque magnitude of App. A, eq. 10.1, for penetration q > 0 (0 otherwise).

    Returned positive when the bodies are pushed apart; the damping term ramps in with the
    step function so the force is continuous at first touch, and the total never pulls
    the bodies together (a contact cannot stick).
    """
    if q <= 0.0:
        return 0.0
    if n == 1.5:
        elastic = k * q * math.sqrt(q)
    else:
        elastic = k * q**n
    f = elastic + c_max * qdot * step(q, 0.0, q1, 0.0, 1.0)
    return f if f > 0.0 else 0.0


@inline
def chamfer_force(
    f_a: float, c_a: float, xdot: float, mu: float, tan_b: float, v_eps: float
) -> float:
    """Tangential chamfer force F_t of App. B, eq. 10.3.

    xdot > 0: the prong slides down the chamfer (advancing), friction opposes the advance.
    xdot < 0: the prong is pushed back up the chamfer, friction opposes the retreat.
    |xdot| <= v_eps: no sliding (V = 0), F_t = F_a cot(beta).
    """
    p = f_a - c_a * xdot
    if xdot > v_eps:
        return p * (1.0 - mu * tan_b) / (tan_b + mu)
    if xdot < -v_eps:
        return p * (1.0 + mu * tan_b) / (tan_b - mu)
    return f_a / tan_b
