"""Unilateral Harpoon-shift synchronizer of thesis ch. 3 and 4.3 (phases 1-7).

Configuration space, as docs/model.md draws it. phi is the sleeve prong's angle from the
leading (flat) flank of the guide-ring tooth it is passing, counted in the direction the
prong must move (sleeve faster than the dog gear); u = phi + delta its angle in the dog
gear's frame, delta = theta_r - theta_g >= 0 the ring's deflection on its springs.

Per tooth pitch P, in the ring's frame: the ring's flat front face (at x_1) over
[0, theta_1 - w_rc), its beta_1 chamfer down to the dog-gear head face (x_2) over
[theta_1 - w_rc, theta_1), then the gap, and the next tooth's flat flank at phi = P.
In the dog gear's frame: head face (x_2) up to u = P + g0, the beta_2 chamfer to
x_2 + Delta L_2 over w_dc, then the groove with its far flank at P + g0 + w_dc + clr.
At rest (delta = 0) the ring tooth covers the groove; only a prong that pushes the ring
on by g0 (phase 4), compressing the springs, reaches the dog-gear chamfer (phase 5).

A sleeve slower than the dog gear moves the other way: up the ring chamfer, across the
ring face and over the gap, never against the flank that opens the groove. It never
engages (ch. 3.2), and nothing here makes it.
"""

from __future__ import annotations

import math

from sim.contact import V_EPS, W_EPS, chamfer_force, impact, step
from sim.jit import inline
from sim.layout import (
    CA,
    CA2,
    CA3,
    COT_D,
    COT_R,
    CRG,
    CSG,
    CSR,
    D_FDIR,
    D_GEAR,
    D_KG,
    D_LOCK,
    D_MODE,
    D_PHI0,
    D_SIDE,
    FA,
    IG1,
    KRG1,
    KSG,
    KSR,
    M_BOTTOM,
    M_DCHAM,
    M_DHEAD,
    M_FREE,
    M_NEUTRAL,
    M_RCHAM,
    M_RHEAD,
    MUS,
    MUS2,
    MUSG,
    NEXP,
    PITCH,
    Q1,
    RING_PHASE,
    RM,
    RTRAV,
    TAN_BD,
    TAN_BR,
    TH_GIN,
    TH_R,
    TH_S,
    TPRE1,
    TQ1,
    U_CLR,
    U_DL2,
    U_G0,
    U_TH1,
    U_TOP,
    U_WDC,
    V_S,
    W_GIN,
    W_R,
    W_S,
    X1,
    X2,
    X_S,
    XMAX,
)  # fmt: skip

# The stage channel holds the phase number for this variant: 1-7, 0 in neutral.
PHASE_LOCKED = 7


@inline
def ring_spring_u(y, p, g: int) -> float:
    """Torque of the springs and stops on ring g: eqs. 4.8 / 4.33 with the pre-load T_p0.

    The springs push the ring back onto its stop in the dog gear (delta = 0, Fig. 6.2)
    with T_p0 = k_rg theta_rg0; the pre-load ramps in over a small regularisation width
    (u_preload_ramp_rad, p[TQ1]) so the torque is continuous at the stop. The stop and the
    travel limit are App. A contacts.
    """
    ig = p[IG1 + g]
    delta = y[TH_R + g] - y[TH_GIN] * ig
    ddelta = y[W_R + g] - y[W_GIN] * ig
    torque = p[CRG] * ddelta
    if delta > 0.0:
        torque += p[KRG1 + g] * delta + p[TPRE1 + g] * step(delta, 0.0, p[TQ1], 0.0, 1.0)
        q = delta - p[RTRAV]
        if q > 0.0:
            torque += impact(q, ddelta, p[KSR], p[CSR], p[NEXP], p[Q1])
    else:
        torque -= impact(-delta, -ddelta, p[KSR], p[CSR], p[NEXP], p[Q1])
    return torque


@inline
def angles_u(y, d, p, g: int):
    """Return (phi, dphi, u, du) of the prong against ring g and its dog gear."""
    ig = p[IG1 + g]
    phi = y[TH_S] - y[TH_R + g] - d[D_PHI0 + g] - d[D_KG] * p[PITCH]
    dphi = y[W_S] - y[W_R + g]
    u = phi + y[TH_R + g] - y[TH_GIN] * ig
    du = y[W_S] - y[W_GIN] * ig
    return phi, dphi, u, du


@inline
def sync_torques_u(y, d, p):
    """Contact torques (on sleeve, on target ring, on target dog gear), eqs. 4.12-4.31."""
    g = int(d[D_GEAR])
    mode = int(d[D_MODE])
    if g < 0 or d[D_LOCK] > 0.0 or (y[X_S] <= p[X1] and mode != M_RHEAD):
        return 0.0, 0.0, 0.0
    x = y[X_S]
    phi, dphi, u, du = angles_u(y, d, p, g)
    fa = p[FA] * d[D_FDIR] if d[D_FDIR] > 0.0 else 0.0
    ts = 0.0
    tr = 0.0
    tg = 0.0
    if mode == M_RCHAM:
        # Phase 2, eqs. 4.12 / 4.14; constraint of eq. 4.15.
        ft = chamfer_force(fa, p[CA], p[COT_R] * dphi, p[MUS], p[TAN_BR], V_EPS) * p[RM]
        ts += ft
        tr -= ft
    elif mode == M_RHEAD:
        # Pressed on the ring's front face (end of phase 1): friction as on the dog gear.
        fr = p[MUSG] * fa * p[RM] * math.tanh(dphi / W_EPS)
        ts -= fr
        tr += fr
    elif mode == M_DHEAD:
        # Phases 3-4 on the dog-gear head face, eqs. 4.16-4.17 / 4.19-4.20 (mu_sg, erratum).
        fr = p[MUSG] * fa * p[RM] * math.tanh(du / W_EPS)
        ts -= fr
        tg += fr
    elif mode == M_DCHAM:
        # Phase 5, eqs. 4.23-4.24 with c_x1 + c_x2; constraint of eq. 4.26.
        ft = chamfer_force(fa, p[CA2], p[COT_D] * du, p[MUS2], p[TAN_BD], V_EPS) * p[RM]
        ts += ft
        tg -= ft
    # Phases 4-6: the prong on the next ring tooth's flat flank, T_sr of eq. 4.22.
    q = phi - p[PITCH]
    if q > 0.0:
        t_sr = impact(q, dphi, p[KSR], p[CSR], p[NEXP], p[Q1])
        ts -= t_sr
        tr += t_sr
    if x > p[X2] + p[U_DL2]:
        # Phase 6: in the groove, T_sg of eq. 4.31 on its far flank (and its near one).
        entry = p[PITCH] + p[U_G0] + p[U_WDC]
        q = u - (entry + p[U_CLR])
        if q > 0.0:
            t_sg = impact(q, du, p[KSG], p[CSG], p[NEXP], p[Q1])
            ts -= t_sg
            tg += t_sg
        q = entry - u
        if q > 0.0:
            t_sg = impact(q, -du, p[KSG], p[CSG], p[NEXP], p[Q1])
            ts += t_sg
            tg -= t_sg
    return ts, tr, tg


@inline
def axial_damping_u(y, p) -> float:
    """c_x of the sleeve's axial motion: c_x1, + c_x2 past the dog chamfer, + c_x3 (eq. 4.30)."""
    x = y[X_S]
    if x <= p[X2]:
        return p[CA]
    if x <= p[X2] + p[U_DL2]:
        return p[CA2]
    return p[CA3]


@inline
def begin_engagement_u(y, d, p, g: int) -> None:
    """Place the prong ring_phase_rad ahead of a ring tooth's leading flank (transition 0->1).

    The teeth are placed in the dog gear's frame (the ring at rest on its stop), so u is the
    prong's angle from the dog gear's own teeth and phi = u - delta (angles_u).
    """
    d[D_PHI0 + g] = y[TH_S] - y[TH_GIN] * p[IG1 + g] - p[RING_PHASE + g]
    d[D_KG] = 0.0
    d[D_SIDE] = 1.0
    d[D_MODE] = M_FREE


@inline
def _surface(p, phi: float, u: float):
    """Return (depth, mode) of the first surface the prong meets at (phi, u)."""
    if 0.0 <= phi < p[U_TOP]:
        return p[X1], M_RHEAD
    if p[U_TOP] <= phi < p[U_TH1]:
        return p[X1] + (phi - p[U_TOP]) * p[COT_R], M_RCHAM
    start = p[PITCH] + p[U_G0]
    if u < start:
        return p[X2], M_DHEAD
    if u < start + p[U_WDC]:
        return p[X2] + (u - start) * p[COT_D], M_DCHAM
    return p[XMAX], M_BOTTOM


@inline
def _rate(p, surf: int, dphi: float, du: float) -> float:
    """Axial speed of a prong held on surface surf: eqs. 4.15 and 4.26 on the chamfers."""
    if surf == M_RCHAM:
        return p[COT_R] * dphi
    if surf == M_DCHAM:
        return p[COT_D] * du
    return 0.0


@inline
def axial_u(y, d, p, fa: float) -> int:
    """Advance the sleeve's axial mode at a step boundary (phases 1-6); return the mode."""
    g = int(d[D_GEAR])
    pitch = p[PITCH]
    mode = int(d[D_MODE])
    x = y[X_S]
    if mode == M_NEUTRAL:
        mode = M_FREE
    if x <= p[X1] and (mode == M_FREE or mode == M_RHEAD):
        # Ahead of the ring (phase 1): count pitches from the tooth behind the prong.
        raw = y[TH_S] - y[TH_R + g] - d[D_PHI0 + g]
        d[D_KG] = math.floor(raw / pitch)
    phi, dphi, u, du = angles_u(y, d, p, g)
    if phi < 0.0 and (mode == M_FREE or mode == M_RHEAD or mode == M_DHEAD):
        # Moved back past the leading flank (a slower sleeve): the previous tooth's gap.
        d[D_KG] -= 1.0
        phi += pitch
        u += pitch
        if mode == M_RHEAD:
            mode = M_FREE
    v = y[V_S]
    depth, surf = _surface(p, phi, u)
    if mode == M_FREE:
        if x >= p[XMAX]:
            x, v, mode = p[XMAX], 0.0, M_BOTTOM
        elif x > p[X2] + p[U_DL2]:
            pass  # in the groove (phase 6): only its flanks and bottom hold the prong
        elif x > p[X1] and x >= depth:
            # Landed (z1.x): on the ring face, its chamfer, the dog head or its chamfer.
            x, mode, v = depth, surf, _rate(p, surf, dphi, du)
    elif mode == M_RHEAD:
        if surf == M_RCHAM:
            x, mode, v = depth, surf, p[COT_R] * dphi
        elif surf != M_RHEAD:
            mode, v = M_FREE, 0.0  # off the ring face into a gap: it falls from x_1
    elif mode == M_RCHAM or mode == M_DCHAM:
        rate = _rate(p, mode, dphi, du)
        damp = p[CA] if mode == M_RCHAM else p[CA2]
        if surf == M_BOTTOM:
            # Off the dog chamfer into the groove: free flight to the bottom (phase 6).
            x, mode, v = p[X2] + p[U_DL2], M_FREE, max(rate, 0.0)
        elif surf != mode:
            x, mode, v = depth, surf, _rate(p, surf, dphi, du)
        elif fa - damp * rate <= 0.0 and rate > 0.0:
            mode = M_FREE  # the chamfer runs away faster than the prong can follow
            v = fa / damp
        else:
            x, v = depth, rate
    elif mode == M_DHEAD:
        if surf == M_RCHAM or surf == M_DCHAM:
            # Onto the dog chamfer (phase 5), or pushed back up the ring chamfer (slower).
            x, mode, v = depth, surf, _rate(p, surf, dphi, du)
        elif surf != M_DHEAD:
            x, mode, v = p[X2], M_FREE, 0.0
    y[X_S] = x
    y[V_S] = v
    d[D_MODE] = mode
    return mode


@inline
def label_u(y, d, p):
    """Phase 1-7 of ch. 4.3 for the present state (sub-state 0: the variant has none)."""
    x = y[X_S]
    if d[D_LOCK] > 0.0:
        return PHASE_LOCKED, 0
    if int(d[D_GEAR]) < 0 or d[D_MODE] == M_NEUTRAL or x <= 0.0:
        return 0, 0
    if d[D_FDIR] < 0.0:
        return (PHASE_LOCKED, 0) if x >= p[X2] else (0, 0)
    mode = int(d[D_MODE])
    if mode == M_RHEAD or mode == M_RCHAM:
        return 2, 0
    if mode == M_DHEAD:
        phi = angles_u(y, d, p, int(d[D_GEAR]))[0]
        return (4, 0) if phi > p[PITCH] else (3, 0)
    if mode == M_DCHAM:
        return 5, 0
    if x > p[X2]:
        return 6, 0
    return 1, 0
