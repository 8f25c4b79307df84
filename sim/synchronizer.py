"""Bilateral Harpoon-shift synchronizer of thesis ch. 9.2-9.3 (stages 0-6, Table 9.1).

Geometry is written in configuration space: phi is the sleeve prong's angle from the centre
of the guide-ring groove it is entering, u = phi + delta its angle from the centre of the
dog-gear tooth head behind that groove, delta = theta_r - theta_g the ring's deflection on
its torque springs. docs/model.md draws the profiles and maps them onto Table 9.1.

The contact torques are evaluated inside the right-hand side; the axial mode (free flight,
chamfer constraint, blocked on a tooth head, bottomed, locked) changes only at step
boundaries, as the thesis's discrete stage logic does.
"""

from __future__ import annotations

import math

from sim.contact import V_EPS, W_EPS, chamfer_force, impact
from sim.jit import inline, kernel
from sim.layout import (
    CA,
    CLR,
    COT_D,
    COT_R,
    CR,
    CRG,
    CSG,
    CSR,
    D_DWPREV,
    D_FDIR,
    D_GEAR,
    D_HEADT,
    D_KG,
    D_LOCK,
    D_MODE,
    D_PHI0,
    D_SIDE,
    D_STAGE,
    D_SUB,
    DL,
    DT,
    EV_LOCK,
    EV_STAGE,
    FA,
    G1,
    IG1,
    ITQ1,
    J_GIN,
    J_R,
    J_S,
    KRG1,
    KSG,
    KSR,
    LOCK_TOL,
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
    THC,
    THD,
    THR,
    TPRE1,
    TQ1,
    V_S,
    VARIANT,
    W_GIN,
    W_R,
    W_S,
    X1,
    X2,
    X_S,
    XMAX,
)  # fmt: skip
from sim.unilateral import (
    axial_u,
    begin_engagement_u,
    label_u,
    ring_spring_u,
    sync_torques_u,
)


@inline
def _sign(v: float) -> float:
    return 1.0 if v > 0.0 else (-1.0 if v < 0.0 else 0.0)


@inline
def ring_spring(y, p, g: int) -> float:
    """Torque of the torque springs and travel stop on ring g, T_rg + D T_pre (eqs. 9.6, 9.9)."""
    if p[VARIANT] > 0.0:
        return ring_spring_u(y, p, g)
    ig = p[IG1 + g]
    delta = y[TH_R + g] - y[TH_GIN] * ig
    ddelta = y[W_R + g] - y[W_GIN] * ig
    ad = abs(delta)
    # D of eq. 9.9: sign(delta) Step(|delta|, 0, theta_q1, 0, 1), the cubic written out.
    if ad < p[TQ1]:
        r = ad * p[ITQ1]
        big_d = math.copysign(r * r * (3.0 - 2.0 * r), delta)
    else:
        big_d = math.copysign(1.0, delta)
    torque = p[KRG1 + g] * delta + p[CRG] * ddelta + big_d * p[TPRE1 + g]  # eq. 9.6 + D T_pre
    # Ring travel limit |dtheta_rg| <= theta_1 / 2 + theta_gap (ch. 8.2), as an App. A contact.
    q = ad - p[RTRAV]
    if q > 0.0:
        s = _sign(delta)
        torque += s * impact(q, s * ddelta, p[KSR], p[CSR], p[NEXP], p[Q1])
    return torque


@inline
def angles(y, d, p, g: int):
    """Return (phi, dphi, u, du) of the sleeve prong against ring g and its dog gear."""
    ig = p[IG1 + g]
    phi = y[TH_S] - y[TH_R + g] - d[D_PHI0 + g] - d[D_KG] * p[PITCH]
    dphi = y[W_S] - y[W_R + g]
    u = phi + y[TH_R + g] - y[TH_GIN] * ig
    du = y[W_S] - y[W_GIN] * ig
    return phi, dphi, u, du


@inline
def sync_torques(y, d, p):
    """Contact torques (on sleeve, on target ring, on target dog gear) of eqs. 9.10-9.22."""
    if p[VARIANT] > 0.0:
        return sync_torques_u(y, d, p)
    g = int(d[D_GEAR])
    if g < 0 or d[D_LOCK] > 0.0 or y[X_S] <= p[X1]:
        return 0.0, 0.0, 0.0
    x = y[X_S]
    mode = int(d[D_MODE])
    side = d[D_SIDE]
    phi, dphi, u, du = angles(y, d, p, g)
    ts = 0.0
    tr = 0.0
    tg = 0.0
    # The prong is pressed on a chamfer or a tooth head only while the shift force pushes.
    fa = p[FA] * d[D_FDIR] if d[D_FDIR] > 0.0 else 0.0  # the valve may not be fully open
    fm = fa * p[RM]
    if mode == M_RCHAM:
        # S1 = side; chamfer kinematics xdot = (w_s - w_r) R_out cot(beta) (ch. 9.2).
        xdot = -side * p[COT_R] * dphi
        ft = chamfer_force(fa, p[CA], xdot, p[MUS], p[TAN_BR], V_EPS) * p[RM]
        ts -= side * ft  # eq. 9.10
        tr += side * ft  # eq. 9.11
    elif mode == M_RHEAD:
        # Prong sliding on the ring's flat head face (friction mu_sg, as eqs. 4.16-4.17).
        fr = p[MUSG] * fm * math.tanh(dphi / W_EPS)
        ts -= fr
        tr += fr
    if x > p[X1] + 2.0 * p[DL]:
        # Flank collision with the ring, T_sr (eqs. 9.13-9.14, App. A). S2 = sign(phi).
        q = abs(phi) - p[CR]
        if q > 0.0:
            s = _sign(phi)
            t_sr = impact(q, s * dphi, p[KSR], p[CSR], p[NEXP], p[Q1])
            ts -= s * t_sr
            tr += s * t_sr
    if mode == M_DCHAM:
        # S3 = -side; chamfer kinematics xdot = (w_s - w_g) R_out cot(beta).
        xdot = side * p[COT_D] * du
        ft = chamfer_force(fa, p[CA], xdot, p[MUS2], p[TAN_BD], V_EPS) * p[RM]
        ts += side * ft  # eq. 9.17
        tg -= side * ft  # eq. 9.19
    elif mode == M_DHEAD:
        fr = p[MUSG] * fm * math.tanh(du / W_EPS)
        ts -= fr
        tg += fr
    if x > p[X2] + 2.0 * p[DL] and side != 0.0:
        # Flank collision with the dog gear, T_sg (eqs. 9.20, 9.22, App. A).
        h = p[CR] + p[THC]
        su = side * u
        q_near = h + p[THD] - su
        if q_near > 0.0:
            t_sg = impact(q_near, -side * du, p[KSG], p[CSG], p[NEXP], p[Q1])
            ts += side * t_sg
            tg -= side * t_sg
        q_far = su - (h + p[THD] + p[CLR])
        if q_far > 0.0:
            t_sg = impact(q_far, side * du, p[KSG], p[CSG], p[NEXP], p[Q1])
            ts -= side * t_sg
            tg += side * t_sg
    return ts, tr, tg


@inline
def begin_engagement(y, d, p, g: int) -> None:
    """Place the prong for an engagement into gear g that starts now (transition z0).

    The prong starts ring_phase_rad[g] from the groove centre, counted positive in the
    direction it moves relative to the ring. simulate() and the Plant both start here.
    """
    d[D_HEADT] = 0.0
    if p[VARIANT] > 0.0:
        begin_engagement_u(y, d, p, g)
        return
    sgn = 1.0 if y[W_GIN] * p[IG1 + g] >= y[W_S] else -1.0
    d[D_PHI0 + g] = y[TH_S] - y[TH_R + g] + sgn * p[RING_PHASE + g]
    d[D_KG] = 0.0
    d[D_SIDE] = 0.0
    d[D_HEADT] = 0.0
    d[D_MODE] = M_FREE


@inline
def release(d) -> None:
    """Leave stage 6 (start of disengagement): the sleeve is a free body again."""
    d[D_LOCK] = 0.0
    d[D_MODE] = M_FREE


@inline
def lock(y, d, p, g: int) -> None:
    """Enter stage 6: sleeve, ring and dog gear share one speed (eqs. 9.25-9.26).

    Momentum about the input shaft is kept, so the small residual speed difference at the
    moment of lock-up is absorbed without an impulse on the rest of the driveline.
    """
    gam = p[G1 + g]
    mom = p[J_GIN] * y[W_GIN] + (p[J_S] * y[W_S] + p[J_R] * y[W_R + g]) / gam
    j_eq = p[J_GIN] + (p[J_S] + p[J_R]) / (gam * gam)
    w_gin = mom / j_eq
    y[W_GIN] = w_gin
    y[W_S] = w_gin / gam
    y[W_R + g] = w_gin / gam
    y[V_S] = 0.0
    d[D_LOCK] = 1.0
    d[D_MODE] = M_BOTTOM


@inline
def label(y, d, p):
    """Stage 0-6 and sub-state (0 none, 1 a, 2 b, 3 c) of Table 9.1 for the present state.

    For the unilateral variant: its phase 1-7 (ch. 4.3), sub-state 0.
    """
    if p[VARIANT] > 0.0:
        return label_u(y, d, p)
    g = int(d[D_GEAR])
    x = y[X_S]
    if d[D_LOCK] > 0.0:
        return 6, 0
    if g < 0 or d[D_MODE] == M_NEUTRAL or x <= 0.0:
        return 0, 0
    if d[D_FDIR] < 0.0:
        # Disengagement: the torque path is gone once the prongs leave the dog teeth.
        return (6, 0) if x >= p[X2] else (0, 0)
    if x < p[X1]:
        return 1, 0
    mode = int(d[D_MODE])
    side = d[D_SIDE]
    phi, _dphi, u, _du = angles(y, d, p, g)
    ab_c = 2
    if x < p[X1] + 2.0 * p[DL]:
        if mode == M_RCHAM:
            ab_c = 1 if side < 0.0 else 3
        return 2, ab_c
    if x < p[X2]:
        if abs(phi) > p[CR]:
            ab_c = 1 if phi < 0.0 else 3
        return 3, ab_c
    if x < p[X2] + 2.0 * p[DL]:
        if mode == M_DCHAM:
            ab_c = 1 if side > 0.0 else 3  # S3 = -side
        return 4, ab_c
    h = p[CR] + p[THC]
    su = side * u
    if su < h + p[THD]:
        ab_c = 1 if side > 0.0 else 3  # near flank: S4 = -side
    elif su > h + p[THD] + p[CLR]:
        ab_c = 3 if side > 0.0 else 1  # far flank: S4 = +side
    return 5, ab_c


AX_LOCKED, AX_RELABELED = 1, 2


@inline
def axial_step(y, d, p) -> int:
    """Advance the sleeve's discrete axial mode at a step boundary (Table 9.1 transitions).

    Returns AX_LOCKED if the sleeve locked at this step, plus AX_RELABELED if the stage
    labels changed: the caller logs them (update_axial), outside this inlined function.
    """
    g = int(d[D_GEAR])
    if g < 0:
        return 0
    if d[D_LOCK] > 0.0:
        # Stage 6: enforce eq. 9.26 exactly against round-off.
        y[W_S] = y[W_GIN] * p[IG1 + g]
        y[W_R + g] = y[W_S]
        if d[D_STAGE] != (7.0 if p[VARIANT] > 0.0 else 6.0):
            return _relabel(y, d, p)
        return 0
    fdir = d[D_FDIR]
    mode = int(d[D_MODE])
    x = y[X_S]
    if fdir < 0.0 or (fdir == 0.0 and x <= 0.0):
        # Released, or coasting back with the valve off: the neutral stop holds it at 0.
        if fdir < 0.0:
            mode = M_FREE
        if x <= 0.0:
            x = 0.0
            y[V_S] = 0.0
            mode = M_NEUTRAL
        y[X_S] = x
        d[D_MODE] = mode
        return _relabel(y, d, p)
    if fdir == 0.0 and mode == M_NEUTRAL:
        return _relabel(y, d, p)
    # From here the shift force pushes or is off: either way the teeth stop the prong.
    fa = p[FA] * fdir if fdir > 0.0 else 0.0
    if p[VARIANT] > 0.0:
        mode = axial_u(y, d, p, fa)
    else:
        mode = _axial_bilateral(y, d, p, fa)
    # A prong held on a ring or dog tooth (head or chamfer) is blocked: the sleeve is not
    # advancing, which is all a controller can see. The shift control counts how long
    # (head-on-head, Fig. 9.3f).
    if mode == M_RHEAD or mode == M_RCHAM or mode == M_DHEAD or mode == M_DCHAM:
        d[D_HEADT] += p[DT]
    else:
        d[D_HEADT] = 0.0
    du = y[W_S] - y[W_GIN] * p[IG1 + g]
    locked = 0
    if mode == M_BOTTOM:
        if abs(du) < p[LOCK_TOL] or du * d[D_DWPREV] < 0.0:
            lock(y, d, p, g)  # z5.5 / z5.6 / z5.7; phase 7 (eq. 4.32)
            locked = AX_LOCKED
    d[D_DWPREV] = du
    return locked + _relabel(y, d, p)


@kernel
def log_axial(d, t: float, code: int, ev, cnt) -> None:
    """Log what axial_step reported: the lock-up, then the new stage."""
    if code & AX_LOCKED:
        _log(ev, cnt, t, EV_LOCK, d[D_GEAR] + 1.0)
    if code & AX_RELABELED:
        _log(ev, cnt, t, EV_STAGE, d[D_STAGE] * 10.0 + d[D_SUB])


def update_axial(y, d, p, t: float, ev, cnt) -> None:
    """axial_step and its log, as the kernel's loop runs them (for benchmarks/sim.py's
    plain-Python baseline)."""
    code = axial_step(y, d, p)
    if code:
        log_axial(d, t, code, ev, cnt)


@inline
def _axial_bilateral(y, d, p, fa: float) -> int:
    """Table 9.1 transitions of the sleeve's axial mode; return the new mode."""
    g = int(d[D_GEAR])
    mode = int(d[D_MODE])
    x = y[X_S]
    pitch = p[PITCH]
    raw = y[TH_S] - y[TH_R + g] - d[D_PHI0 + g]
    if mode == M_NEUTRAL or mode == M_RHEAD or (mode == M_FREE and x <= p[X1]):
        d[D_KG] = math.floor(raw / pitch + 0.5)  # the groove in front of the prong
    phi, dphi, u, du = angles(y, d, p, g)
    half1 = p[CR] + p[THR]  # theta_1 / 2
    h = p[CR] + p[THC]
    two_dl = 2.0 * p[DL]
    ring_bot = p[X1] + two_dl
    dog_bot = p[X2] + two_dl
    cot_r = p[COT_R]
    cot_d = p[COT_D]
    v = y[V_S]
    if mode == M_NEUTRAL:
        mode = M_FREE
    if mode == M_FREE:
        if x >= p[XMAX]:
            x = p[XMAX]
            v = 0.0
            mode = M_BOTTOM
        elif p[X1] < x <= ring_bot:
            aphi = abs(phi)
            if aphi >= half1:
                x, v, mode = p[X1], 0.0, M_RHEAD  # prong on the ring's tooth head
            elif aphi > p[CR]:
                xs = p[X1] + two_dl * (half1 - aphi) / p[THR]
                if x > xs:
                    d[D_SIDE] = _sign(phi)
                    x, mode = xs, M_RCHAM  # z1.1 / z1.3 / z2.2 / z2.4
                    v = -d[D_SIDE] * cot_r * dphi
        elif p[X2] < x <= dog_bot:
            au = abs(u)
            if au <= h:
                x, v, mode = p[X2], 0.0, M_DHEAD  # head-on-head with the dog tooth (Fig. 9.3f)
            elif au < h + p[THD]:
                xs = p[X2] + two_dl * (au - h) / p[THD]
                if x > xs:
                    d[D_SIDE] = _sign(u)
                    x, mode = xs, M_DCHAM  # z3.5 / z3.7 / z3.9 / z3.11 / z4.2 / z4.4
                    v = d[D_SIDE] * cot_d * du
            else:
                d[D_SIDE] = _sign(u)  # straight into the dog groove (z4.6 / z4.7)
    elif mode == M_RCHAM:
        side = d[D_SIDE]
        aphi = side * phi
        v = -side * cot_r * dphi
        if aphi <= p[CR]:
            x, mode = ring_bot, M_FREE  # past the chamfer: z2.5 / z2.6-8 / z2.9
            v = max(v, 0.0)
        elif aphi >= half1:
            x, v, mode = p[X1], 0.0, M_RHEAD
        elif fa - p[CA] * v <= 0.0:
            mode = M_FREE  # the chamfer runs away faster than the prong can follow
            v = max(v, 0.0) if fa == 0.0 else fa / p[CA]
        else:
            x = p[X1] + two_dl * (half1 - aphi) / p[THR]
    elif mode == M_RHEAD:
        aphi = abs(phi)
        if aphi < half1:
            d[D_SIDE] = _sign(phi)
            mode = M_RCHAM
            x = p[X1] + two_dl * (half1 - aphi) / p[THR]
            v = -d[D_SIDE] * cot_r * dphi
    elif mode == M_DCHAM:
        side = d[D_SIDE]
        au = side * u
        v = side * cot_d * du
        if au >= h + p[THD]:
            x, mode = dog_bot, M_FREE
            v = max(v, 0.0)
        elif au <= h:
            x, v, mode = p[X2], 0.0, M_DHEAD
        elif fa - p[CA] * v <= 0.0:
            mode = M_FREE
            v = max(v, 0.0) if fa == 0.0 else fa / p[CA]
        else:
            x = p[X2] + two_dl * (au - h) / p[THD]
    elif mode == M_DHEAD:
        au = abs(u)
        if au > h:
            d[D_SIDE] = _sign(u)
            mode = M_DCHAM
            x = p[X2] + two_dl * (au - h) / p[THD]
            v = d[D_SIDE] * cot_d * du
    y[X_S] = x
    y[V_S] = v
    d[D_MODE] = mode
    return mode


@inline
def _log(ev, cnt, t: float, code: int, value: float) -> None:
    n = cnt[0]
    if n < ev.shape[0]:
        ev[n, 0] = t
        ev[n, 1] = code
        ev[n, 2] = value
    cnt[0] = n + 1


@inline
def _relabel(y, d, p) -> int:
    """Set the stage labels of Table 9.1 for the state as it is; AX_RELABELED if they changed."""
    stage, sub = label(y, d, p)
    if stage != d[D_STAGE] or sub != d[D_SUB]:
        d[D_STAGE] = stage
        d[D_SUB] = sub
        return AX_RELABELED
    return 0
