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
    "IJ_LOCK1 IJ_LOCK2 IJ_LOCK3 TPRE1 TPRE2 TPRE3 ITQ1 NUDGE_W "
    "TOPO VARIANT BRK_T BRK_W BRK_C U_TOP U_TH1 U_G0 U_DL2 U_WDC U_CLR CA2 CA3"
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
    TOPO, VARIANT, BRK_T, BRK_W, BRK_C, U_TOP, U_TH1, U_G0, U_DL2, U_WDC, U_CLR, CA2, CA3,
) = range(NP)  # fmt: skip

# Plant topology (p[TOPO]) and synchronizer variant (p[VARIANT]).
TOPOLOGIES = ("vehicle", "rig")
VARIANTS = ("bilateral", "unilateral")
TOPO_VEHICLE, TOPO_RIG = 0.0, 1.0
VAR_BILATERAL, VAR_UNILATERAL = 0.0, 1.0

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
    ("w_hub", "rad/s"),  # wheel hub; on the rig, the brake shaft the encoder is on
)
NCH = len(CHANNELS)
# The rig topology's channels, as (name, recorded slot, unit): the vehicle slots it reuses
# (pack() below) under the rig's names; what has no meaning on the rig (the other gears,
# the SHIFT phase, the vehicle and its jerk) is left out.
RIG_CHANNELS: tuple[tuple[str, str, str], ...] = (
    ("t", "t", "s"),
    ("w_motor", "w_motor", "rad/s"),
    ("w_input", "w_input", "rad/s"),
    ("w_sleeve", "w_sleeve", "rad/s"),
    ("w_ring1", "w_ring1", "rad/s"),
    ("w_dog1", "w_dog1", "rad/s"),
    ("t_sensor", "t_outshaft", "Nm"),  # output shaft + rigid coupling + sensor shaft
    ("t_coupling_out", "t_halfshaft", "Nm"),  # flexible coupling sensor shaft -> brake
    ("x_sleeve", "x_sleeve", "m"),
    ("t_motor", "t_motor", "Nm"),
    ("stage", "stage", "-"),
    ("substate", "substate", "-"),
    ("ring_deflection", "ring_deflection", "rad"),
    ("w_brake", "w_hub", "rad/s"),  # the brake shaft the encoder is on
)

# Event codes.
EV_STAGE, EV_PHASE, EV_LOCK, EV_NUDGE = 1, 2, 3, 4


def pack(params: Params, topology: str = "vehicle", synchronizer: str = "bilateral") -> np.ndarray:
    """Flatten Params into the kernel's parameter vector (derived geometry included).

    The rig topology reuses the vehicle's degrees of freedom (docs/model.md, "Rig"):
    coupling for k_1, torque-sensor shaft for the output shaft (gamma_d = 1), its far
    flange for the final drive, the second coupling for the half shafts and the brake
    rotor for the wheel hub; the tyre and vehicle are cut off.
    """
    if topology not in TOPOLOGIES:
        raise ValueError(f"topology = {topology!r}: must be one of {', '.join(TOPOLOGIES)}")
    if synchronizer not in VARIANTS:
        raise ValueError(f"synchronizer = {synchronizer!r}: must be one of {', '.join(VARIANTS)}")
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
    p[CA2] = p[CA3] = sy.c_a
    if synchronizer == "unilateral":
        _pack_unilateral(p, params)
    if topology == "rig":
        _pack_rig(p, params)
    _reciprocals(p)
    if topology == "rig":
        # One dog gear on the rig: the other two rings are cut off the input shaft.
        p[IG2] = p[IG3] = 0.0
    return p  # fmt: skip


def _pack_unilateral(p: np.ndarray, params: Params) -> None:
    sy, un = params.synchronizer, params.unilateral
    p[VARIANT] = VAR_UNILATERAL
    p[KRG1], p[KRG2], p[KRG3] = un.k_rg
    p[TAN_BR] = math.tan(math.radians(un.ring_chamfer_deg))
    p[TAN_BD] = math.tan(math.radians(un.dog_chamfer_deg))
    p[THR] = un.ring_chamfer_width_rad(sy)
    p[U_TH1] = un.ring_tooth_rad
    p[U_TOP] = un.ring_tooth_rad - p[THR]
    p[U_G0] = un.groove_offset_rad
    p[U_DL2] = un.dog_chamfer_axial_m
    p[U_WDC] = p[THD] = un.dog_chamfer_width_rad(sy)
    p[U_CLR] = un.groove_clearance_rad
    # Ring travel: far enough for the prong to reach the far flank of the groove.
    p[RTRAV] = p[U_G0] + p[U_WDC] + p[U_CLR] + sy.ring_gap_rad
    p[TH_RG0], p[TQ1] = un.precompression_rad, un.preload_ramp_rad
    p[RING_PHASE : RING_PHASE + 3] = un.ring_phase_rad
    # eqs. 4.23-4.24 and 4.30: the damping of the axial motion grows as the prong goes in.
    p[CA2] = sy.c_a + un.c_x2
    p[CA3] = sy.c_a + un.c_x2 + un.c_x3


def _pack_rig(p: np.ndarray, params: Params) -> None:
    rg = params.rig
    p[TOPO] = TOPO_RIG
    p[G1] = 1.0  # the dog gear sits on the prototype's input shaft
    p[KRG1] = rg.k_rg
    p[K1], p[C1] = rg.k_coupling_in, rg.c_coupling_in
    p[K2], p[C2], p[GD] = rg.k_sensor, rg.c_sensor, 1.0
    p[J_DOUT], p[CT] = rg.j_sensor, 0.0
    p[K3], p[C3] = rg.k_coupling_out, rg.c_coupling_out
    p[J_H] = rg.j_brake
    p[K4] = p[C4] = 0.0  # no tyre, no vehicle: the brake is the end of the chain
    p[FR] = p[CD] = p[SIN_INC] = 0.0
    p[BRK_T] = rg.brake_peak_torque_nm()
    p[BRK_W] = rg.brake_peak_speed_rpm * math.pi / 30.0
    p[BRK_C] = rg.brake_drag_nms
    p[KP], p[KI] = rg.motor_kp, rg.motor_ki


def _reciprocals(p: np.ndarray) -> None:
    """Reciprocals and derived products, so the hot loop multiplies instead of dividing."""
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
