"""Shift control of thesis ch. 5 and 9.4: the five SHIFT phases, torque and speed profiles."""

from __future__ import annotations

import math

from sim.contact import step
from sim.jit import inline, kernel
from sim.layout import (
    D_FDIR,
    D_GEAR,
    D_HEADT,
    D_INTEG,
    D_KG,
    D_LOCK,
    D_MODE,
    D_NUDGING,
    D_PHASE,
    D_SGN,
    D_SHIFT_K,
    D_SIDE,
    D_T0,
    D_T_V_END,
    D_TGOAL,
    D_TM,
    D_TSTART,
    D_WG0,
    DT,
    DW_THR,
    EV_NUDGE,
    EV_PHASE,
    G1,
    KI,
    KP,
    M_DCHAM,
    M_DHEAD,
    M_NEUTRAL,
    M_RCHAM,
    M_RHEAD,
    NUDGE_AFTER,
    NUDGE_T,
    NUDGE_W,
    PROFILE,
    RESTORE,
    SP_PH,
    T_DEM,
    TLIM,
    TQ_PH,
    VARIANT,
    W_GIN,
    W_S,
)  # fmt: skip
from sim.synchronizer import _log, begin_engagement, release

PROFILE_STEP, PROFILE_BUMP = 0, 1


@inline
def pi_torque(err: float, d, p, limit: float) -> float:
    """PI speed loop of Fig. 5.2 on a motor-side speed error (rad/s), clamped to +-limit.

    Conditional integration: the integrator holds while the output sits at the limit and
    the error would drive it further, so the loop does not wind up.
    """
    tm = p[KP] * err + p[KI] * d[D_INTEG]
    if abs(tm) < limit or tm * err < 0.0:
        d[D_INTEG] += err * p[DT]
    return max(-limit, min(limit, tm))


@inline
def torque_down(t0_nm: float, x: float, profile: int) -> float:
    """Torque reduction from t0_nm, x = (t - t_q0) / t_q1 in [0, 1]: eq. 5.1 or eq. 9.27."""
    if x >= 1.0:
        return 0.0
    if profile == PROFILE_BUMP:
        return math.e * t0_nm * math.exp(-1.0 / (1.0 - x * x))  # A = e T: starts at T
    return t0_nm * (1.0 - step(x, 0.0, 1.0, 0.0, 1.0))


@inline
def torque_up(goal_nm: float, x: float, profile: int) -> float:
    """Torque restoration to goal_nm: eq. 5.1 (re-instatement) or eq. 9.27 (recovery)."""
    if x >= 1.0:
        return goal_nm
    if profile == PROFILE_BUMP:
        return goal_nm - math.e * goal_nm * math.exp(-1.0 / (1.0 - x * x))
    return goal_nm * step(x, 0.0, 1.0, 0.0, 1.0)


@kernel
def advance(y, d, p, t: float, shift_to, ev, cnt) -> None:
    """Leave the current SHIFT phase for the next one (once per phase, not every step).

    Called from the integrator's loop itself, not from inside the inlined shift_step:
    there, the transition code made every step of a shift about 1.7x slower, though it
    runs once a phase (docs/decisions.md). A phase left with the motor torque to be zero
    (I, III, IV) sets it here.
    """
    phase = int(d[D_PHASE])
    if phase == 0:
        d[D_T0] = t
        d[D_TSTART] = d[D_TGOAL]
        phase = 1
    elif phase == 1:
        # (II) Release the synchronizer: the sleeve is pulled back to neutral.
        d[D_TM] = 0.0
        d[D_FDIR] = -1.0
        release(d)
        phase = 2
    elif phase == 2:
        # (III) Active speed synchronisation on the target gear.
        g = int(shift_to[int(d[D_SHIFT_K])])
        d[D_GEAR] = g
        d[D_FDIR] = 0.0
        d[D_KG] = 0.0
        d[D_SIDE] = 0.0
        wg0 = y[W_GIN] / p[G1 + g]
        d[D_WG0] = wg0
        # Bilateral: approach from the side the dog gear is on. Unilateral: the dog gear
        # must end slower than the sleeve (ch. 3.2, eq. 5.2's target theta_s - dtheta).
        d[D_SGN] = 1.0 if wg0 >= y[W_S] and p[VARIANT] == 0.0 else -1.0
        d[D_INTEG] = 0.0
        d[D_T0] = t
        phase = 3
    elif phase == 3:
        # (IV) Engage: motor torque zero, shift force on (L = 1, transition z0).
        d[D_TM] = 0.0
        d[D_FDIR] = 1.0
        begin_engagement(y, d, p, int(d[D_GEAR]))
        phase = 4
    elif phase == 4:
        # (V) Motor torque restoration.
        d[D_TM] = 0.0
        d[D_T0] = t
        d[D_TGOAL] = p[T_DEM] if p[RESTORE] > 0.0 else 0.0
        phase = 5
    else:
        d[D_T_V_END] = t
        d[D_SHIFT_K] += 1.0
        phase = 0
    d[D_PHASE] = phase
    _log(ev, cnt, t, EV_PHASE, float(phase))


STEP_ON, STEP_ADVANCE, STEP_NUDGE = 0, 1, 2


@inline
def shift_step(y, d, p, t: float) -> int:
    """Set this step's motor torque in SHIFT phases I-V (ch. 9.4); say what happens next.

    Returns STEP_ADVANCE when the phase ends at this step (the caller runs advance),
    STEP_NUDGE when the head-on-head nudge starts (the caller logs it), else STEP_ON.
    Only the per-step work is here: the torque and speed profiles and the PI loop.
    """
    phase = int(d[D_PHASE])
    out = STEP_ON
    tm = 0.0
    if phase == 1:
        # (I) Motor torque reduction, eq. 5.1 / 9.27.
        x = (t - d[D_T0]) / p[TQ_PH]
        tm = torque_down(d[D_TSTART], x, int(p[PROFILE]))
        if x >= 1.0:
            out = STEP_ADVANCE  # -> II
    elif phase == 2:
        if d[D_MODE] == M_NEUTRAL:
            out = STEP_ADVANCE  # -> III
    elif phase == 3:
        g = int(d[D_GEAR])
        gam = p[G1 + g]
        w_g = y[W_GIN] / gam
        w_s = y[W_S]
        target = w_s + d[D_SGN] * p[DW_THR]
        # Speed profile of eq. 9.28, tracked by the PI loop of Fig. 5.2.
        ref = d[D_WG0] + (target - d[D_WG0]) * step(t, d[D_T0], d[D_T0] + p[SP_PH], 0.0, 1.0)
        err = gam * (ref - w_g)
        tm = pi_torque(err, d, p, p[TLIM])
        if p[VARIANT] > 0.0:
            # Unilateral: sleeve faster by the threshold. From below (dog gear slower, a
            # downshift) fire on reaching it; from above (an upshift, through zero) fire
            # within 5 % of it, as the PI loop settles onto the profile's end.
            e = w_s - w_g
            e0 = w_s - d[D_WG0]
            ready = e <= p[DW_THR] if e0 > p[DW_THR] else e >= 0.95 * p[DW_THR]
        else:
            ready = abs(w_g - w_s) <= p[DW_THR]
        if ready:
            out = STEP_ADVANCE  # -> IV
    elif phase == 4:
        mode = d[D_MODE]
        on_tooth = mode == M_RHEAD or mode == M_RCHAM or mode == M_DHEAD or mode == M_DCHAM
        if d[D_NUDGING] == 0.0 and d[D_HEADT] > p[NUDGE_AFTER] and p[VARIANT] == 0.0:
            # Head-on-head (Fig. 9.3f): the motor turns the dog gear off the tooth tip,
            # and keeps turning it until the prong has slid off the dog tooth.
            d[D_NUDGING] = 1.0
            d[D_INTEG] = 0.0
            out = STEP_NUDGE
        elif not on_tooth:
            d[D_NUDGING] = 0.0
        if d[D_NUDGING] > 0.0:
            # Back into speed mode, holding a small speed difference (nudge_speed_rpm), with
            # the torque capped so the dog gear is turned gently rather than kicked.
            g = int(d[D_GEAR])
            gam = p[G1 + g]
            # The engagement's own speed difference, but never less than nudge_speed_rpm.
            w_hold = max(p[DW_THR], p[NUDGE_W])
            err = gam * (y[W_S] + d[D_SGN] * w_hold) - y[W_GIN]
            tm = pi_torque(err, d, p, p[NUDGE_T])
        if d[D_LOCK] > 0.0:
            out = STEP_ADVANCE  # -> V
    elif phase == 5:
        x = (t - d[D_T0]) / p[TQ_PH]
        tm = torque_up(d[D_TGOAL], x, int(p[PROFILE]))
        if x >= 1.0:
            out = STEP_ADVANCE  # -> phase 0, the next shift
    d[D_TM] = max(-p[TLIM], min(p[TLIM], tm))
    return out


def shift_control(y, d, p, t: float, shift_to, shift_t, ev, cnt) -> None:
    """One step of the shift control as the integrator's loop runs it (benchmarks/sim.py's
    plain-Python baseline calls this; the kernel spells the same lines out in its loop)."""
    k = int(d[D_SHIFT_K])
    if d[D_PHASE] == 0.0:
        d[D_TM] = max(-p[TLIM], min(p[TLIM], d[D_TGOAL]))
        if not (k < shift_to.shape[0] and t >= shift_t[k]):
            return
        advance(y, d, p, t, shift_to, ev, cnt)  # -> I
    out = shift_step(y, d, p, t)
    if out == STEP_ADVANCE:
        advance(y, d, p, t, shift_to, ev, cnt)
    elif out == STEP_NUDGE:
        _log(ev, cnt, t, EV_NUDGE, d[D_SGN])
