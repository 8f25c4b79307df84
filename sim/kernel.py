"""The compiled fixed-step integrator: one loop for simulate() and Plant.step().

Semi-implicit (symplectic) Euler at a fixed step (default 20 us): rates from the
right-hand side, then positions from the new rates. The discrete logic (shift control,
axial mode, stage labels) runs at step boundaries, never inside the right-hand side.
"""

from __future__ import annotations

from sim import powertrain as pt
from sim.control import STEP_ADVANCE, STEP_NUDGE, advance, pi_torque, shift_step
from sim.jit import inline, kernel
from sim.layout import (
    CA,
    CM,
    CT,
    D_EXT,
    D_FDIR,
    D_FEXT,
    D_GEAR,
    D_LOCK,
    D_MODE,
    D_PHASE,
    D_SGN,
    D_SHIFT_K,
    D_STAGE,
    D_SUB,
    D_TGOAL,
    D_TLIM_EXT,
    D_TM,
    D_TM_EXT,
    D_WCMD,
    DT,
    EV_NUDGE,
    EXT_SPEED,
    FA,
    GD,
    IG1,
    IJ_DOUT,
    IJ_GIN,
    IJ_H,
    IJ_LOCK1,
    IJ_M,
    IJ_R,
    IJ_S,
    IJ_V,
    IM_S,
    M_FREE,
    NCH,
    NPOS,
    RW,
    TH_GIN,
    TH_R,
    TLIM,
    V_S,
    VARIANT,
    W_DOUT,
    W_GIN,
    W_H,
    W_M,
    W_R,
    W_S,
    W_V,
    X_S,
)  # fmt: skip
from sim.synchronizer import _log, axial_step, log_axial, ring_spring, sync_torques
from sim.unilateral import axial_damping_u


@inline
def accelerations(y, d, p, tm: float):
    """Accelerations of the ten degrees of freedom, as a tuple.

    Every state read comes before any write: returning a tuple instead of filling an
    array lets the compiler keep the state in registers.
    """
    t_gin = pt.t_input(y, p)
    t_sl = pt.t_output(y, p)
    t_half = pt.t_halfshaft(y, p)
    t_hv = pt.t_tire(y, p)
    t_load = pt.road_load(y[W_V], p)
    g = int(d[D_GEAR])
    s0 = ring_spring(y, p, 0)
    s1 = ring_spring(y, p, 1)
    s2 = ring_spring(y, p, 2)
    ts, tr, tg = sync_torques(y, d, p)  # zero when locked or short of the ring
    a_m = (tm - t_gin - p[CM] * y[W_M]) * p[IJ_M]  # eq. 4.1
    a_dout = (p[GD] * t_sl - t_half - p[CT] * y[W_DOUT]) * p[IJ_DOUT]  # eq. 4.2
    # eq. 4.3; on the rig the hub is the eddy-current brake's rotor (ch. 7.2).
    a_h = (t_half - t_hv - pt.brake_torque(y[W_H], p)) * p[IJ_H]
    a_v = (t_hv - t_load) * p[IJ_V]  # eq. 4.4
    reflected = s0 * p[IG1] + s1 * p[IG1 + 1] + s2 * p[IG1 + 2]  # ring springs on the dog gears
    # eqs. 9.2 / 4.33 for every ring, plus the prong's contact on the target ring.
    a_r0 = (-s0 + (tr if g == 0 else 0.0)) * p[IJ_R]
    a_r1 = (-s1 + (tr if g == 1 else 0.0)) * p[IJ_R]
    a_r2 = (-s2 + (tr if g == 2 else 0.0)) * p[IJ_R]
    if g >= 0 and d[D_LOCK] > 0.0:
        ig = p[IG1 + g]
        s_g = s0 if g == 0 else (s1 if g == 1 else s2)
        # Stage 6, eq. 9.25: the target ring's spring is internal to the locked body.
        a_gin = (t_gin - (t_sl + s_g) * ig + reflected) * p[IJ_LOCK1 + g]
        a_s = a_gin * ig
        if g == 0:
            a_r0 = a_s
        elif g == 1:
            a_r1 = a_s
        else:
            a_r2 = a_s
    else:
        ig = p[IG1 + g] if g >= 0 else 1.0
        a_gin = (t_gin + reflected + tg * ig) * p[IJ_GIN]  # eqs. 9.3, 9.12, 9.15, 9.19, 9.22
        a_s = (-t_sl + ts) * p[IJ_S]  # eqs. 9.1, 9.10, 9.13, 9.17, 9.20; 9.11, 9.14 above
    if int(d[D_MODE]) == M_FREE:
        # eqs. 9.4, 9.16, 9.23 (4.9, 4.30); with the force off the damping still acts.
        c_x = axial_damping_u(y, p) if p[VARIANT] > 0.0 else p[CA]
        a_x = (d[D_FDIR] * p[FA] - c_x * y[V_S]) * p[IM_S]
    else:
        a_x = 0.0
    return a_m, a_gin, a_s, a_dout, a_h, a_v, a_r0, a_r1, a_r2, a_x


@inline
def rhs(y, d, p, tm: float, a) -> None:
    """Fill a with the state derivative: rates into a[:NPOS], accelerations into a[NPOS:]."""
    acc = accelerations(y, d, p, tm)
    for j in range(NPOS):
        a[j] = y[NPOS + j]
        a[NPOS + j] = acc[j]


@inline
def _record(y, d, p, t: float, rec, k: int) -> None:
    """Column k of rec (one row per channel of layout.CHANNELS)."""
    row = rec[:, k]  # a strided view: each channel's samples stay contiguous
    row[0] = t
    row[1] = y[W_M]
    row[2] = y[W_GIN]
    row[3] = y[W_S]
    row[4] = y[W_R]
    row[5] = y[W_R + 1]
    row[6] = y[W_R + 2]
    row[7] = y[W_GIN] * p[IG1]  # the rig has one dog gear: IG2 = IG3 = 0 there
    row[8] = y[W_GIN] * p[IG1 + 1]
    row[9] = y[W_GIN] * p[IG1 + 2]
    row[10] = pt.t_halfshaft(y, p)
    row[11] = pt.t_output(y, p)
    row[12] = y[X_S]
    row[13] = d[D_TM]
    row[14] = d[D_STAGE]
    row[15] = d[D_SUB]
    row[16] = d[D_PHASE]
    row[17] = pt.jerk(y, p)
    row[18] = y[W_V] * p[RW]
    g = int(d[D_GEAR])
    row[19] = y[TH_R + g] - y[TH_GIN] * p[IG1 + g] if g >= 0 else 0.0
    row[20] = y[W_H]


@kernel
def run(
    y, d, p, t: float, n_steps: int, rec_every: int, rec, k_rec: int, ev, cnt, shift_to, shift_t
):
    """Integrate n_steps fixed steps from time t; return (t, samples recorded so far)."""
    dt = p[DT]
    ext = d[D_EXT] > 0.0
    speed_mode = d[D_EXT] == EXT_SPEED
    n_rows = rec.shape[1]  # rec: one row per channel, one column per sample
    n_shifts = shift_to.shape[0]
    k_shift = int(d[D_SHIFT_K])
    t0 = t
    since_rec = 0
    for i in range(n_steps):
        if ext:
            # The bench drives the plant: motor torque, or motor speed through the PI loop.
            if speed_mode:
                d[D_TM] = pi_torque(d[D_WCMD] - y[W_M], d, p, d[D_TLIM_EXT])
            else:
                d[D_TM] = d[D_TM_EXT]
            d[D_FDIR] = d[D_FEXT]
        elif d[D_PHASE] != 0.0 or (k_shift < n_shifts and t >= shift_t[k_shift]):
            # sim.control.shift_control, spelled out: advance() must be called from here,
            # not from inside an inlined function (see its docstring).
            if d[D_PHASE] == 0.0:
                advance(y, d, p, t, shift_to, ev, cnt)  # a shift starts: phase I
            out = shift_step(y, d, p, t)
            if out == STEP_ADVANCE:
                advance(y, d, p, t, shift_to, ev, cnt)
            elif out == STEP_NUDGE:
                _log(ev, cnt, t, EV_NUDGE, d[D_SGN])
            k_shift = int(d[D_SHIFT_K])
        else:
            # Between shifts (phase 0) the control only holds the demand: the same as
            # shift_control's phase 0, without its cost on every step.
            d[D_TM] = max(-p[TLIM], min(p[TLIM], d[D_TGOAL]))
        acc = accelerations(y, d, p, d[D_TM])
        for j in range(NPOS):
            y[NPOS + j] += dt * acc[j]  # rates first (semi-implicit Euler) ...
        for j in range(NPOS):
            y[j] += dt * y[NPOS + j]  # ... then positions from the new rates
        t = t0 + (i + 1) * dt  # no drift from summing dt
        code = axial_step(y, d, p)  # sim.synchronizer.update_axial, spelled out
        if code:
            log_axial(d, t, code, ev, cnt)
        since_rec += 1
        if since_rec == rec_every:
            since_rec = 0
            if k_rec < n_rows:
                _record(y, d, p, t, rec, k_rec)
                k_rec += 1
    return t, k_rec


__all__ = ["NCH", "rhs", "run"]
