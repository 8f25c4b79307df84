"""Array layouts shared by the compiled kernel and the Python side.

The kernel works on flat float64 arrays (state, parameters, discrete state) so that numba
compiles one loop with no objects in it. The indices live here, once.
"""

from __future__ import annotations

import math

import numpy as np

from sim.params import Params

# Continuous state: angles (rad) / sleeve travel (m), then their rates.
TH_M, TH_GIN, TH_S, TH_DOUT, TH_H, TH_V, TH_R, X_S = 0, 1, 2, 3, 4, 5, 6, 9
W_M, W_GIN, W_S, W_DOUT, W_H, W_V, W_R, V_S = 10, 11, 12, 13, 14, 15, 16, 19
NX = 20
NPOS = 10

# Parameter vector.
_P_NAMES = (
    "J_M J_DOUT J_H J_V J_S J_GIN J_R M_V M_S G1 G2 G3 GD RW K1 K2 K3 K4 C1 C2 C3 C4 CM CT "
    "FR CD AF RHO GRAV SIN_INC VEPS PITCH FA CA X1 X2 XMAX KRG1 KRG2 KRG3 CRG KSR KSG CSR CSG "
    "NEXP Q1 MUS MUS2 MUSG RM ROUT TAN_BR TAN_BD DL THR THD CR CLR THC RTRAV TH_RG0 TQ1 "
    "T_DEM TQ_PH SP_PH DW_THR TLIM KP KI NUDGE_T NUDGE_AFTER LOCK_TOL PROFILE RESTORE DT "
    "RING_PHASE RING_PHASE_2 RING_PHASE_3 "
    "IJ_M IJ_DOUT IJ_H IJ_V IJ_S IJ_GIN IJ_R IM_S IG1 IG2 IG3 COT_R COT_D "
    "IJ_LOCK1 IJ_LOCK2 IJ_LOCK3 TPRE1 TPRE2 TPRE3 ITQ1 NUDGE_W"
).split()
NP = len(_P_NAMES)
(
    J_M, J_DOUT, J_H, J_V, J_S, J_GIN, J_R, M_V, M_S, G1, G2, G3, GD, RW, K1, K2, K3, K4,
    C1, C2, C3, C4, CM, CT, FR, CD, AF, RHO, GRAV, SIN_INC, VEPS, PITCH, FA, CA, X1, X2, XMAX,
    KRG1, KRG2, KRG3, CRG, KSR, KSG, CSR, CSG, NEXP, Q1, MUS, MUS2, MUSG, RM, ROUT, TAN_BR,
    TAN_BD, DL, THR, THD, CR, CLR, THC, RTRAV, TH_RG0, TQ1, T_DEM, TQ_PH, SP_PH, DW_THR, TLIM,
    KP, KI, NUDGE_T, NUDGE_AFTER, LOCK_TOL, PROFILE, RESTORE, DT,
    RING_PHASE, _RING_PHASE_2, _RING_PHASE_3,
    IJ_M, IJ_DOUT, IJ_H, IJ_V, IJ_S, IJ_GIN, IJ_R, IM_S, IG1, IG2, IG3, COT_R, COT_D,
    IJ_LOCK1, IJ_LOCK2, IJ_LOCK3, TPRE1, TPRE2, TPRE3, ITQ1, NUDGE_W,
) = range(NP)  # fmt: skip

# Discrete state vector (floats, so one array carries it all).
_D_NAMES = (
    "GEAR LOCK MODE SIDE KG STAGE SUB FDIR TM HEADT PHASE T0 WG0 INTEG SHIFT_K TSTART TGOAL "
    "SGN PHI0_1 PHI0_2 PHI0_3 DWPREV NUDGING T_V_END TM_EXT FEXT EXT WCMD TLIM_EXT"
).split()
ND = len(_D_NAMES)
(
    D_GEAR, D_LOCK, D_MODE, D_SIDE, D_KG, D_STAGE, D_SUB, D_FDIR, D_TM, D_HEADT, D_PHASE, D_T0,
    D_WG0, D_INTEG, D_SHIFT_K, D_TSTART, D_TGOAL, D_SGN, D_PHI0, _D_PHI0_2, _D_PHI0_3, D_DWPREV,
    D_NUDGING, D_T_V_END, D_TM_EXT, D_FEXT, D_EXT, D_WCMD, D_TLIM_EXT,
) = range(ND)  # fmt: skip

# External command modes of the Plant (d[D_EXT]): 0 = shift controller inside the loop.
EXT_TORQUE, EXT_SPEED = 1.0, 2.0

# Sleeve axial modes.
M_FREE, M_RCHAM, M_RHEAD, M_DCHAM, M_DHEAD, M_BOTTOM, M_NEUTRAL = range(7)

# Recorded channels (name, unit).
CHANNELS: tuple[tuple[str, str], ...] = (
    ("t", "s"),
    ("w_motor", "rad/s"),
    ("w_input", "rad/s"),
    ("w_sleeve", "rad/s"),
    ("w_ring1", "rad/s"),
    ("w_ring2", "rad/s"),
    ("w_ring3", "rad/s"),
    ("w_dog1", "rad/s"),
    ("w_dog2", "rad/s"),
    ("w_dog3", "rad/s"),
    ("t_halfshaft", "Nm"),
    ("t_outshaft", "Nm"),
    ("x_sleeve", "m"),
    ("t_motor", "Nm"),
    ("stage", "-"),
    ("substate", "-"),
    ("phase", "-"),
    ("jerk", "m/s3"),
    ("v_vehicle", "m/s"),
    ("ring_deflection", "rad"),
)
NCH = len(CHANNELS)

# Event codes.
EV_STAGE, EV_PHASE, EV_LOCK, EV_NUDGE = 1, 2, 3, 4


def pack(params: Params) -> np.ndarray:
    """Flatten Params into the kernel's parameter vector (derived geometry included)."""
    pt, rd, sy, ct, nu = (
        params.powertrain,
        params.road,
        params.synchronizer,
        params.control,
        params.numerics,
    )
    p = np.zeros(NP)
    p[J_M], p[J_DOUT], p[J_H], p[J_V] = pt.j_m, pt.j_dout, pt.j_h, pt.j_v
    p[J_S], p[J_GIN], p[J_R], p[M_V], p[M_S] = pt.j_s, pt.j_gin, pt.j_r, pt.m_v, pt.m_s
    p[G1], p[G2], p[G3] = pt.gear_ratios
    p[GD], p[RW] = pt.final_ratio, pt.r_w
    p[K1], p[K2], p[K3], p[K4] = pt.k_1, pt.k_2, pt.k_3, pt.k_4
    p[C1], p[C2], p[C3], p[C4], p[CM], p[CT] = pt.c_1, pt.c_2, pt.c_3, pt.c_4, pt.c_m, pt.c_t
    p[FR], p[CD], p[AF], p[RHO], p[GRAV] = rd.f_r, rd.c_d, rd.a_f, rd.rho_air, rd.g
    p[SIN_INC], p[VEPS] = math.sin(math.radians(rd.incline_deg)), rd.v_eps
    p[PITCH] = sy.pitch_rad
    p[FA], p[CA], p[X1], p[X2], p[XMAX] = sy.f_a, sy.c_a, sy.x_1, sy.x_2, sy.x_max
    p[KRG1], p[KRG2], p[KRG3] = sy.k_rg
    p[CRG], p[KSR], p[KSG], p[CSR], p[CSG] = sy.c_rg, sy.k_sr, sy.k_sg, sy.c_sr, sy.c_sg
    p[NEXP], p[Q1], p[MUS], p[MUS2], p[MUSG] = sy.n_exp, sy.q_1, sy.mu_s, sy.mu_s2, sy.mu_sg
    p[RM], p[ROUT] = sy.r_m, sy.r_out
    p[TAN_BR] = math.tan(math.radians(sy.ring_chamfer_deg))
    p[TAN_BD] = math.tan(math.radians(sy.dog_chamfer_deg))
    p[DL], p[THR], p[THD] = sy.chamfer_axial_m, sy.ring_chamfer_rad, sy.dog_chamfer_rad
    p[CLR] = sy.clearance_rad
    p[CR] = 0.5 * sy.clearance_rad
    p[THC], p[RTRAV] = sy.tip_offset_rad, sy.ring_travel_rad
    p[TH_RG0], p[TQ1] = sy.precompression_rad, sy.preload_ramp_rad
    p[RING_PHASE : RING_PHASE + 3] = sy.ring_phase_rad
    p[T_DEM], p[TQ_PH], p[SP_PH] = ct.demand_torque_nm, ct.torque_phase_s, ct.speed_phase_s
    p[DW_THR] = ct.dspeed_rpm * math.pi / 30.0
    p[TLIM], p[KP], p[KI] = ct.torque_limit_nm, ct.kp_nms_per_rad, ct.ki_nm_per_rad
    p[NUDGE_T], p[NUDGE_AFTER] = ct.nudge_torque_nm, ct.nudge_after_s
    p[NUDGE_W] = ct.nudge_speed_rpm * math.pi / 30.0
    p[LOCK_TOL] = ct.lock_speed_tol_rad_s
    p[DT] = nu.dt_s
    # Reciprocals, so the hot loop multiplies instead of dividing.
    for inv, j in (
        (IJ_M, J_M),
        (IJ_DOUT, J_DOUT),
        (IJ_H, J_H),
        (IJ_V, J_V),
        (IJ_S, J_S),
        (IJ_GIN, J_GIN),
        (IJ_R, J_R),
        (IM_S, M_S),
        (IG1, G1),
        (IG2, G2),
        (IG3, G3),
    ):
        p[inv] = 1.0 / p[j]
    p[COT_R] = p[ROUT] / p[TAN_BR]
    p[COT_D] = p[ROUT] / p[TAN_BD]
    for k in range(3):
        p[IJ_LOCK1 + k] = 1.0 / (p[J_GIN] + (p[J_S] + p[J_R]) * p[IG1 + k] ** 2)
        p[TPRE1 + k] = p[KRG1 + k] * p[TH_RG0]
    p[ITQ1] = 1.0 / p[TQ1]
    return p  # fmt: skip
