"""Shift scenarios and the initial state they start from."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sim import layout as L
from sim.params import ParameterError, Params
from sim.powertrain import brake_torque, road_load

PROFILES = ("step", "bump")


DIRECTIONS = ("sleeve-faster", "sleeve-slower")
# Rig engagement (sim/rig.py): the sleeve is back in neutral within this after a release
# (it takes ~50 ms at 38 N); the drive has this, plus settle_s, to hold the speed difference.
RIG_RELEASE_TIMEOUT_S = 0.5
RIG_SPEED_TIMEOUT_S = 2.0


@dataclass(frozen=True, slots=True)
class Scenario:
    """One or more gear shifts of the vehicle powertrain, or one engagement on the rig.

    Vehicle: ``gears`` is the path, 1-based: (1, 2) is a 1->2 upshift, (1, 2, 3, 2, 1) the
    multi-shift of Figs. 6.4-6.8. The run starts engaged in ``gears[0]`` with the motor at
    ``motor_rpm`` delivering the demand torque, the first shift begins after ``lead_s``
    and each later one no earlier than ``spacing_s`` after the one before.

    Rig (ch. 7.2): engaged at ``motor_rpm`` for ``lead_s``, released, the motor moved by the
    speed difference (control.dspeed_rpm, ``direction`` says which side is faster), held
    for ``settle_s``, and the valve fired; the run ends ``tail_s`` after lock-up or
    ``engage_timeout_s`` after firing. ``gears`` defaults to (1,), the rig's one gear.
    """

    gears: tuple[int, ...] = ()
    motor_rpm: float = 1800.0
    topology: str = "vehicle"
    synchronizer: str = "bilateral"
    direction: str = "sleeve-faster"
    settle_s: float = 0.1
    engage_timeout_s: float = 1.0
    valve_delay_s: float = 0.0  # rig: fire command to the force starting to rise
    valve_rise_s: float = 0.0  # rig: time constant of the force's rise to F_a
    profile: str = "step"
    restore: bool = True
    lead_s: float = 0.05
    spacing_s: float = 1.5
    tail_s: float = 0.1
    max_duration_s: float = 0.0
    params: Params = field(default_factory=Params)

    def __post_init__(self) -> None:
        for name, allowed in (
            ("topology", L.TOPOLOGIES),
            ("synchronizer", L.VARIANTS),
            ("direction", DIRECTIONS),
        ):
            if getattr(self, name) not in allowed:
                raise ParameterError(
                    f"scenario.{name} = {getattr(self, name)!r}: must be one of "
                    f"{', '.join(allowed)}"
                )
        if not self.gears:
            object.__setattr__(self, "gears", (1,) if self.topology == "rig" else (1, 2))
        if self.topology == "rig":
            if self.gears != (1,):
                raise ParameterError(f"scenario.gears = {self.gears!r}: the rig has one gear, (1,)")
            for name in ("settle_s", "engage_timeout_s"):
                if not getattr(self, name) > 0.0:
                    raise ParameterError(f"scenario.{name} = {getattr(self, name)}: must be > 0 s")
            for name in ("valve_delay_s", "valve_rise_s"):
                if not 0.0 <= getattr(self, name) <= 1.0:
                    raise ParameterError(
                        f"scenario.{name} = {getattr(self, name)}: must be in [0, 1] s"
                    )
        elif len(self.gears) < 2:
            raise ParameterError(f"scenario.gears = {self.gears!r}: need at least two gears")
        for g in self.gears:
            if g not in (1, 2, 3):
                raise ParameterError(f"scenario.gears: unknown gear {g!r}; gears are 1, 2, 3")
        for a, b in zip(self.gears, self.gears[1:], strict=False):
            if a == b:
                raise ParameterError(f"scenario.gears = {self.gears!r}: {a} -> {b} is no shift")
        c = self.params.control
        if self.topology == "vehicle" and c.demand_torque_nm > c.torque_limit_nm:
            # The run starts quasi-steady under T (engaged_state): a T the motor cannot give
            # would start it with a torque the clamp then takes away, a false shock.
            raise ParameterError(
                f"control.demand_torque_nm = {c.demand_torque_nm}: must not exceed the motor "
                f"torque limit control.torque_limit_nm = {c.torque_limit_nm} Nm"
            )
        if self.profile not in PROFILES:
            raise ParameterError(
                f"scenario.profile = {self.profile!r}: must be one of {', '.join(PROFILES)}"
            )
        if not (0.0 < self.motor_rpm <= 12000.0):
            raise ParameterError(
                f"scenario.motor_rpm = {self.motor_rpm}: must be in (0, 12000] rpm"
            )
        for name in ("lead_s", "tail_s"):
            if getattr(self, name) < 0.0:
                raise ParameterError(f"scenario.{name} = {getattr(self, name)}: must be >= 0 s")
        if self.spacing_s <= 0.0:
            raise ParameterError(f"scenario.spacing_s = {self.spacing_s}: must be > 0 s")
        if self.max_duration_s < 0.0:
            raise ParameterError(f"scenario.max_duration_s = {self.max_duration_s}: must be >= 0 s")

    @property
    def n_shifts(self) -> int:
        """Number of shifts in the path (engagements, on the rig)."""
        return 1 if self.topology == "rig" else len(self.gears) - 1

    @property
    def shift_budget_s(self) -> float:
        """Time one shift may take: phases I and V (t_q1 each), III (t'_q1), II and IV.

        II (the sleeve back to neutral, ~50 ms) and IV (up to one tooth pitch of relative
        rotation, 0.75 s at 10 rpm, plus the sleeve's travel) get 1 s between them.
        """
        c = self.params.control
        return 2.0 * c.torque_phase_s + c.speed_phase_s + 1.0

    @property
    def duration_s(self) -> float:
        """Upper bound on simulated time; the run stops earlier once the last shift is done.

        Vehicle: each shift gets spacing_s or its budget, whichever is longer (a later shift
        starts only once the one before has ended), and the last one 1 s more. Rig: the
        release, the speed difference, settle_s, engage_timeout_s and tail_s at their longest.
        """
        if self.max_duration_s > 0.0:
            return self.max_duration_s
        if self.topology == "rig":
            return (
                self.lead_s
                + RIG_RELEASE_TIMEOUT_S
                + RIG_SPEED_TIMEOUT_S
                + self.settle_s
                + self.engage_timeout_s
                + self.tail_s
            )
        return self.lead_s + self.n_shifts * max(self.spacing_s, self.shift_budget_s) + 1.0

    def shift_arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """Target gear (0-based) and earliest start time of each shift, for the kernel."""
        to = np.array([g - 1 for g in self.gears[1:]], dtype=np.float64)
        t = self.lead_s + self.spacing_s * np.arange(self.n_shifts, dtype=np.float64)
        return to, t


def packed_params(scenario: Scenario) -> np.ndarray:
    """Kernel parameter vector for this scenario."""
    p = L.pack(scenario.params, scenario.topology, scenario.synchronizer)
    p[L.PROFILE] = float(PROFILES.index(scenario.profile))
    p[L.RESTORE] = 1.0 if scenario.restore else 0.0
    return p


def rigid_inertia(p: np.ndarray, gear: int) -> float:
    """Inertia of the whole driveline in gear (0-based), reflected to the wheel (kg m2)."""
    gam = p[L.G1 + gear]
    gd = p[L.GD]
    ratios = p[L.G1 : L.G1 + 3]
    j_rings = sum(p[L.J_R] * (gam / ratios[j]) ** 2 for j in range(3) if j != gear)
    return float(
        p[L.J_V]
        + p[L.J_H]
        + p[L.J_DOUT]
        + gd**2 * (p[L.J_S] + p[L.J_R] + j_rings + gam**2 * (p[L.J_M] + p[L.J_GIN]))
    )


def rigid_halfshaft_gain(p: np.ndarray, gear: int) -> float:
    """Half-shaft torque per Nm of motor torque if the driveline in gear were rigid.

    The share of the motor torque, times the ratios, that accelerates the hub and the
    vehicle; the rest accelerates what is upstream of the half shafts.
    """
    gam = p[L.G1 + gear]
    return float(gam * p[L.GD] * (p[L.J_H] + p[L.J_V]) / rigid_inertia(p, gear))


def engaged_state(
    p: np.ndarray, gear: int, motor_rad_s: float, motor_torque_nm: float
) -> tuple[np.ndarray, np.ndarray]:
    """State and discrete state engaged in ``gear`` (0-based), quasi-steady under the torque.

    Vehicle: the whole driveline accelerates uniformly under the motor torque and the road
    load; each shaft's twist carries the torque that acceleration needs, so the run does
    not start with a spurious torsional transient. Rig: steady speed, the motor's speed
    loop holding the brake torque (``motor_torque_nm`` is ignored).
    """
    y = np.zeros(L.NX)
    d = np.zeros(L.ND)
    gam = p[L.G1 + gear]
    gd = p[L.GD]
    w_gin = motor_rad_s
    w_s = w_gin / gam
    w_v = w_s / gd
    if p[L.TOPO] == L.TOPO_RIG:
        w_v = 0.0  # the vehicle is cut off; the brake rotor turns with the output shaft
        t_half = brake_torque(w_s, p)  # eq. 4.3 at steady speed: the coupling holds the brake
        t_sl = t_half
        t_gin = t_sl * gam
        motor_torque_nm = t_gin + p[L.CM] * w_gin
        y[L.TH_H] = 0.0
        y[L.TH_DOUT] = t_half / p[L.K3]
        w_h = w_s
    else:
        j_tot = rigid_inertia(p, gear)
        t_load = road_load(w_v, p)
        net = (motor_torque_nm - p[L.CM] * w_gin) * gam * gd - p[L.CT] * w_v - t_load
        alpha_v = net / j_tot
        t_hv = p[L.J_V] * alpha_v + t_load
        t_half = t_hv + p[L.J_H] * alpha_v
        t_sl = (t_half + p[L.J_DOUT] * alpha_v + p[L.CT] * w_v) / gd
        t_gin = motor_torque_nm - p[L.CM] * w_gin - p[L.J_M] * alpha_v * gd * gam
        y[L.TH_V] = 0.0
        y[L.TH_H] = t_hv / p[L.K4]
        y[L.TH_DOUT] = y[L.TH_H] + t_half / p[L.K3]
        w_h = w_v
    y[L.TH_S] = gd * y[L.TH_DOUT] + t_sl / p[L.K2]
    if p[L.VARIANT] == L.VAR_UNILATERAL:
        # Prong in the groove against its near flank, the ring pushed on by the prong
        # (phi = P): deflected by g0 + w_dc (docs/model.md, "unilateral geometry").
        delta = p[L.U_G0] + p[L.U_WDC]
        u = p[L.PITCH] + delta
        stage = 7.0
    else:
        # Prong against the ring flank and against the driving (near) flank of the dog
        # groove it slid into; the ring stays deflected by theta_c + theta'_g, never past
        # its travel stop (docs/model.md, "engaged geometry").
        delta = min(p[L.THC] + p[L.THD], p[L.RTRAV])
        u = p[L.CR] + delta
        stage = 6.0
    theta_g = y[L.TH_S] - u
    y[L.TH_GIN] = gam * theta_g
    y[L.TH_M] = y[L.TH_GIN] + t_gin / p[L.K1]
    for j in range(3):
        y[L.TH_R + j] = y[L.TH_GIN] * p[L.IG1 + j]
        y[L.W_R + j] = w_gin * p[L.IG1 + j]
    y[L.TH_R + gear] = theta_g + delta
    y[L.W_R + gear] = w_s
    y[L.X_S] = p[L.XMAX]
    y[L.W_M] = w_gin
    y[L.W_GIN] = w_gin
    y[L.W_S] = w_s
    y[L.W_DOUT] = w_h
    y[L.W_H] = w_h
    y[L.W_V] = w_v
    d[L.D_GEAR] = gear
    d[L.D_LOCK] = 1.0
    d[L.D_MODE] = L.M_BOTTOM
    d[L.D_SIDE] = 1.0
    d[L.D_STAGE] = stage
    d[L.D_FDIR] = 1.0
    d[L.D_TM] = motor_torque_nm
    d[L.D_TGOAL] = motor_torque_nm
    return y, d
