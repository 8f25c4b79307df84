"""EV powertrain of thesis ch. 4.2: shaft torques, road load, jerk (eqs. 4.1-4.5, 4.34)."""

from __future__ import annotations

import math

from sim.jit import inline
from sim.layout import (
    AF,
    BRK_C,
    BRK_T,
    BRK_W,
    C1,
    C2,
    C3,
    C4,
    CD,
    FR,
    GD,
    GRAV,
    J_H,
    J_V,
    K1,
    K2,
    K3,
    K4,
    M_V,
    RHO,
    RW,
    SIN_INC,
    TH_DOUT,
    TH_GIN,
    TH_H,
    TH_M,
    TH_S,
    TH_V,
    VEPS,
    W_DOUT,
    W_GIN,
    W_H,
    W_M,
    W_S,
    W_V,
)  # fmt: skip


@inline
def t_input(y, p) -> float:
    """T_gin, motor output shaft torque (eq. 9.7)."""
    return p[K1] * (y[TH_M] - y[TH_GIN]) + p[C1] * (y[W_M] - y[W_GIN])


@inline
def t_output(y, p) -> float:
    """T_slout, transmission output shaft torque at the sleeve (eq. 9.5, gamma_d per erratum)."""
    return p[K2] * (y[TH_S] - p[GD] * y[TH_DOUT]) + p[C2] * (y[W_S] - p[GD] * y[W_DOUT])


@inline
def t_halfshaft(y, p) -> float:
    """T_dout, half-shaft torque (k_3, c_3 terms of eqs. 4.2-4.3)."""
    return p[K3] * (y[TH_DOUT] - y[TH_H]) + p[C3] * (y[W_DOUT] - y[W_H])


@inline
def t_tire(y, p) -> float:
    """T_hv, tyre sidewall torque (k_4, c_4 terms of eqs. 4.3-4.4)."""
    return p[K4] * (y[TH_H] - y[TH_V]) + p[C4] * (y[W_H] - y[W_V])


@inline
def road_load(w_v: float, p) -> float:
    """T_load of eq. 4.5; rolling resistance takes the sign of the speed, smoothed by tanh."""
    v = p[RW] * w_v
    mg = p[M_V] * p[GRAV]
    f = (
        mg * p[SIN_INC]
        + p[FR] * mg * math.tanh(v / p[VEPS])
        + 0.5 * p[CD] * p[AF] * p[RHO] * v * abs(v)
    )
    return f * p[RW]


@inline
def brake_torque(w: float, p) -> float:
    """Eddy-current brake torque on the rig (ch. 7.2); zero in the vehicle topology.

    Near zero at standstill, rising with speed to a peak at w_peak, and with the square of
    the field current (in BRK_T): the usual eddy-current curve 2 T_pk x / (1 + x^2),
    x = w / w_peak, plus bearing drag. The thesis states only its shape.
    """
    x = w / p[BRK_W] if p[BRK_W] > 0.0 else 0.0
    return 2.0 * p[BRK_T] * x / (1.0 + x * x) + p[BRK_C] * w


@inline
def jerk(y, p) -> float:
    """Jerk r_w d2(w_v)/dt2 of eq. 4.34, by differentiating eq. 4.4 analytically."""
    t_hv = t_tire(y, p)
    t_load = road_load(y[W_V], p)
    a_h = (t_halfshaft(y, p) - t_hv) / p[J_H]
    a_v = (t_hv - t_load) / p[J_V]
    v = p[RW] * y[W_V]
    th = math.tanh(v / p[VEPS])
    mg = p[M_V] * p[GRAV]
    # d/dt of T_load (eq. 4.5): sech^2 written as 1 - tanh^2, which cannot overflow.
    dload = (
        p[RW]
        * p[RW]
        * a_v
        * (p[FR] * mg * (1.0 - th * th) / p[VEPS] + p[CD] * p[AF] * p[RHO] * abs(v))
    )
    dt_hv = p[K4] * (y[W_H] - y[W_V]) + p[C4] * (a_h - a_v)
    return p[RW] * (dt_hv - dload) / p[J_V]
