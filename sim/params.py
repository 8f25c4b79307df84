"""Model parameters: thesis Table 10.1 defaults, assumed values, TOML overrides, validation.

Every field carries its symbol, unit, allowed range and source in its metadata, so the
validator, the docs and the CLI all read one table. Values the thesis does not state are
taken from :data:`sim.assumed.ASSUMED` (one place, each with its reason).
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from sim.assumed import ASSUMED

INF = math.inf


class ParameterError(ValueError):
    """A parameter value or parameter file is invalid; the message names file, field and range."""


def _p(
    default: Any,
    symbol: str,
    unit: str,
    lo: float = 0.0,
    hi: float = INF,
    *,
    lo_open: bool = True,
    hi_open: bool = True,
    source: str = "Table 10.1",
) -> Any:
    return field(
        default=default,
        metadata={
            "symbol": symbol,
            "unit": unit,
            "range": (lo, hi, lo_open, hi_open),
            "source": source,
        },
    )


def _a(name: str, symbol: str, unit: str, lo: float = 0.0, hi: float = INF, **kw: Any) -> Any:
    """Field whose default is an assumed value from sim.assumed."""
    return _p(ASSUMED[name].value, symbol, unit, lo, hi, source=f"assumed: {name}", **kw)


def _range_text(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    left = "(" if lo_open else "["
    right = ")" if hi_open else "]"
    return f"{left}{lo:g}, {hi:g}{right}"


def _check_value(owner: str, name: str, value: Any, meta: dict[str, Any]) -> None:
    lo, hi, lo_open, hi_open = meta["range"]
    values = value if isinstance(value, tuple) else (value,)
    for v in values:
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ParameterError(
                f"{owner}.{name} = {value!r}: must be a finite number in "
                f"{_range_text(lo, hi, lo_open, hi_open)} {meta['unit']}"
            )
        below = v <= lo if lo_open else v < lo
        above = v >= hi if hi_open else v > hi
        if below or above:
            raise ParameterError(
                f"{owner}.{name} = {value!r}: must be in "
                f"{_range_text(lo, hi, lo_open, hi_open)} {meta['unit']}"
            )


class _Validated:
    """Mixin: validate every numeric field against the range in its metadata."""

    _section: str = ""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            if "range" in f.metadata:
                _check_value(self._section, f.name, getattr(self, f.name), dict(f.metadata))


@dataclass(frozen=True, slots=True)
class Powertrain(_Validated):
    """Inertias, ratios, shaft stiffness and damping of the EV powertrain (Table 10.1)."""

    _section = "powertrain"
    j_m: float = _p(0.04, "J_m", "kg m2")
    j_dout: float = _p(0.039, "J_dout", "kg m2")
    j_h: float = _p(1.398, "J_h", "kg m2")
    j_v: float = _p(135.120, "J_v", "kg m2")
    j_s: float = _p(0.011372, "J'_s", "kg m2")
    j_gin: float = _p(0.000675, "J'_gin", "kg m2")
    j_r: float = _p(0.000314, "J_r", "kg m2")
    m_v: float = _p(1300.0, "m_v", "kg")
    m_s: float = _p(0.8054, "m_s", "kg")
    gear_ratios: tuple[float, float, float] = _p((2.08, 1.48, 0.97), "gamma_1..3", "-")
    final_ratio: float = _p(3.73, "gamma_d", "-")
    r_w: float = _p(0.32, "r_w", "m")
    k_1: float = _p(10000.0, "k_1", "Nm/rad")
    k_2: float = _p(15000.0, "k_2", "Nm/rad")
    k_3: float = _p(30000.0, "k_3", "Nm/rad")
    k_4: float = _p(13600.0, "k_4", "Nm/rad")
    c_1: float = _p(10.0, "c_1", "Nm s/rad", lo_open=False)
    c_2: float = _p(10.0, "c_2", "Nm s/rad", lo_open=False)
    c_3: float = _p(10.0, "c_3", "Nm s/rad", lo_open=False)
    c_4: float = _p(100.0, "c_4", "Nm s/rad", lo_open=False)
    c_m: float = _p(0.0015, "c_m", "Nm s/rad", lo_open=False)
    c_t: float = _p(0.01, "c_t", "Nm s/rad", lo_open=False)


@dataclass(frozen=True, slots=True)
class Road(_Validated):
    """Road load of eq. 4.5."""

    _section = "road"
    f_r: float = _a("f_r", "f_r", "-", lo_open=False)
    c_d: float = _a("c_d", "C_d", "-", lo_open=False)
    a_f: float = _a("a_f", "A_F", "m2", lo_open=False)
    rho_air: float = _a("rho_air", "rho_air", "kg/m3", lo_open=False)
    g: float = _p(9.81, "g", "m/s2", source="standard gravity")
    incline_deg: float = _p(0.0, "phi", "deg", -45.0, 45.0, source="thesis ch. 4.2 (phi = 0)")
    v_eps: float = _a("v_eps", "v_eps", "m/s")


@dataclass(frozen=True, slots=True)
class Synchronizer(_Validated):
    """Bilateral Harpoon-shift synchronizer geometry, springs and contacts (ch. 8-9, App. A-B)."""

    _section = "synchronizer"
    n_prongs: int = _p(8, "N", "-", 1, 64, lo_open=False, hi_open=False, source="Table 10.1")
    f_a: float = _p(38.0, "F_a", "N", source="ch. 4.3, ch. 9.2")
    c_a: float = _p(85.0, "c_a (= c_x1)", "N s/m", lo_open=False, source="Table 10.1 c_x1")
    x_1: float = _p(5e-3, "x_1", "m", source="ch. 6.4 (5 mm)")
    x_2: float = _p(10e-3, "x_2", "m", source="ch. 6.4 (10 mm)")
    x_max: float = _p(18e-3, "x_max", "m", source="ch. 6.4 (18 mm)")
    k_rg: tuple[float, float, float] = _p(
        (2500.0, 2500.0, 2500.0), "k_rg (gears 1-3)", "Nm/rad", source="Table 9.4"
    )
    c_rg: float = _p(0.003, "c_rg", "Nm s/rad", lo_open=False)
    k_sr: float = _a("k_sr", "k_sr", "Nm/rad^n")
    k_sg: float = _a("k_sg", "k_sg", "Nm/rad^n")
    c_sr: float = _p(0.9604, "c_sr", "Nm s/rad", lo_open=False)
    c_sg: float = _p(0.9604, "c_sg", "Nm s/rad", lo_open=False)
    n_exp: float = _p(1.5, "n", "-", 1.0, 3.0, lo_open=False, hi_open=False)
    q_1: float = _a("q_1", "q_1", "rad")
    mu_s: float = _p(0.05, "mu_s", "-", 0.0, 0.5, lo_open=False, source="Table 10.1")
    mu_s2: float = _p(0.05, "mu_s'", "-", 0.0, 0.5, lo_open=False, source="Table 10.1")
    mu_sg: float = _p(0.05, "mu_sg", "-", 0.0, 0.5, lo_open=False, source="Table 10.1")
    r_m: float = _a("r_m", "R_m", "m")
    r_out: float = _a("r_out", "R_out", "m")
    ring_chamfer_deg: float = _p(60.0, "beta (ring)", "deg", 0.0, 90.0, source="ch. 9 (60 deg)")
    dog_chamfer_deg: float = _p(60.0, "beta (dog gear)", "deg", 0.0, 90.0, source="ch. 9 (60 deg)")
    chamfer_axial_m: float = _a("chamfer_axial_m", "Delta L", "m")
    ring_tooth_rad: float = _a("ring_tooth_rad", "theta_1", "rad")
    tip_offset_rad: float = _a("tip_offset_rad", "theta_c", "rad", lo_open=False)
    ring_gap_rad: float = _a("ring_gap_rad", "theta_gap", "rad", lo_open=False)
    precompression_rad: float = _a("precompression_rad", "theta_rg0", "rad", lo_open=False)
    preload_ramp_rad: float = _a("preload_ramp_rad", "theta_q1", "rad")
    ring_phase_rad: tuple[float, float, float] = _a(
        "ring_phase_rad", "phi_0 (rings 1-3)", "rad", -math.pi, math.pi
    )

    # Fields without a range are geometry the validator checks together below.

    def __post_init__(self) -> None:
        _Validated.__post_init__(self)
        if not self.x_1 < self.x_2 < self.x_max:
            raise ParameterError(
                f"synchronizer: need x_1 < x_2 < x_max, got {self.x_1}, {self.x_2}, {self.x_max} m"
            )
        two_dl = 2.0 * self.chamfer_axial_m
        if self.x_1 + two_dl > self.x_2 or self.x_2 + two_dl > self.x_max:
            raise ParameterError(
                f"synchronizer.chamfer_axial_m = {self.chamfer_axial_m}: must be <= "
                f"{min(self.x_2 - self.x_1, self.x_max - self.x_2) / 2:g} m "
                "(x_1 + 2 Delta L <= x_2 and x_2 + 2 Delta L <= x_max)"
            )
        if self.clearance_rad <= 0.0:
            raise ParameterError(
                f"synchronizer.ring_tooth_rad = {self.ring_tooth_rad}: must exceed twice the ring "
                f"chamfer width 2 theta' = {2 * self.ring_chamfer_rad:.4f} rad so that "
                "theta_clr = theta_1 - 2 theta' > 0"
            )
        if not isinstance(self.n_prongs, int) or isinstance(self.n_prongs, bool):
            raise ParameterError(
                f"synchronizer.n_prongs = {self.n_prongs!r}: must be a whole number in [1, 64]"
            )
        for name, beta, mu in (
            ("ring_chamfer_deg", self.ring_chamfer_deg, self.mu_s),
            ("dog_chamfer_deg", self.dog_chamfer_deg, self.mu_s2),
        ):
            lo, hi = math.degrees(math.atan(mu)), math.degrees(math.atan(1.0 / mu)) if mu else 90.0
            if not lo < beta < hi:
                # App. B, eq. 10.3: outside this range a chamfer would pull the prong in or
                # lock it by friction (self-locking wedge).
                raise ParameterError(
                    f"synchronizer.{name} = {beta}: with friction {mu} it must be in "
                    f"({lo:.2f}, {hi:.2f}) deg, or the chamfer self-locks (App. B)"
                )
        if self.ring_travel_rad < self.tip_offset_rad + self.dog_chamfer_rad:
            raise ParameterError(
                f"synchronizer: the ring travel limit theta_1/2 + theta_gap = "
                f"{self.ring_travel_rad:.4f} rad is below theta_c + theta'_g = "
                f"{self.tip_offset_rad + self.dog_chamfer_rad:.4f} rad: the prong could never "
                "reach the dog-gear groove"
            )
        if self.ring_tooth_rad >= self.pitch_rad:
            raise ParameterError(
                f"synchronizer.ring_tooth_rad = {self.ring_tooth_rad}: must be below the tooth "
                f"pitch 2 pi / N = {self.pitch_rad:.4f} rad"
            )

    @property
    def pitch_rad(self) -> float:
        """Tooth pitch 2 pi / N."""
        return 2.0 * math.pi / self.n_prongs

    @property
    def ring_chamfer_rad(self) -> float:
        """Angular width theta' of the ring chamfer contact (config space, see docs/model.md)."""
        return (
            2.0 * self.chamfer_axial_m * math.tan(math.radians(self.ring_chamfer_deg)) / self.r_out
        )

    @property
    def dog_chamfer_rad(self) -> float:
        """Angular width of the dog-gear chamfer contact (config space)."""
        return (
            2.0 * self.chamfer_axial_m * math.tan(math.radians(self.dog_chamfer_deg)) / self.r_out
        )

    @property
    def clearance_rad(self) -> float:
        """theta_clr = theta_1 - 2 theta' (model-notes erratum)."""
        return self.ring_tooth_rad - 2.0 * self.ring_chamfer_rad

    @property
    def ring_travel_rad(self) -> float:
        """Guide-ring travel limit |dtheta_rg| <= theta_1 / 2 + theta_gap (ch. 8.2)."""
        return 0.5 * self.ring_tooth_rad + self.ring_gap_rad


@dataclass(frozen=True, slots=True)
class Unilateral(_Validated):
    """Unilateral Harpoon-shift synchronizer of ch. 3 and 4.3 (phases 1-7).

    Shares the sleeve, radii, contacts and friction of [synchronizer]; these are what
    differ. Geometry in configuration space, as docs/model.md draws it.
    """

    _section = "unilateral"
    k_rg: tuple[float, float, float] = _p(
        (10000.0, 4000.0, 2500.0), "k_rg (gears 1-3)", "Nm/rad", source="Table 6.1 (optimized)"
    )
    ring_chamfer_deg: float = _p(60.0, "beta_1", "deg", 0.0, 90.0, source="model-notes (60 deg)")
    dog_chamfer_deg: float = _p(60.0, "beta_2", "deg", 0.0, 90.0, source="model-notes (60 deg)")
    c_x2: float = _p(85.0, "c_x2", "N s/m", lo_open=False, source="Table 10.1")
    c_x3: float = _p(85.0, "c_x3", "N s/m", lo_open=False, source="Table 10.1")
    ring_tooth_rad: float = _a("u_ring_tooth_rad", "theta_1", "rad")
    groove_offset_rad: float = _a("u_groove_offset_rad", "theta_3 - theta_2", "rad", lo_open=False)
    dog_chamfer_axial_m: float = _a("u_dog_chamfer_axial_m", "Delta L_2", "m")
    groove_clearance_rad: float = _a("u_groove_clearance_rad", "theta_5 - theta_4", "rad")
    precompression_rad: float = _a("u_precompression_rad", "theta_rg0", "rad", lo_open=False)
    preload_ramp_rad: float = _a("u_preload_ramp_rad", "T_p0 ramp width", "rad")
    ring_phase_rad: float = _a("u_ring_phase_rad", "phi_0", "rad", -math.pi, math.pi)

    def ring_chamfer_width_rad(self, sync: Synchronizer) -> float:
        """Angle over which the beta_1 chamfer takes the prong from x_1 to x_2 (eq. 4.15)."""
        return (sync.x_2 - sync.x_1) * math.tan(math.radians(self.ring_chamfer_deg)) / sync.r_out

    def dog_chamfer_width_rad(self, sync: Synchronizer) -> float:
        """Angle of the beta_2 chamfer over its axial depth (eq. 4.26)."""
        return self.dog_chamfer_axial_m * math.tan(math.radians(self.dog_chamfer_deg)) / sync.r_out

    def check(self, sync: Synchronizer) -> None:
        """Check the geometry against the shared synchronizer: raise ParameterError."""
        w_rc = self.ring_chamfer_width_rad(sync)
        if self.ring_tooth_rad < w_rc:
            raise ParameterError(
                f"unilateral.ring_tooth_rad = {self.ring_tooth_rad}: must be >= the chamfer "
                f"width (x_2 - x_1) tan(beta_1) / R_out = {w_rc:.4f} rad"
            )
        pitch = sync.pitch_rad
        cover = self.groove_offset_rad + self.dog_chamfer_width_rad(sync)
        if cover + self.groove_clearance_rad > self.ring_tooth_rad:
            raise ParameterError(
                "unilateral: groove_offset_rad + dog chamfer width + groove_clearance_rad = "
                f"{cover + self.groove_clearance_rad:.4f} rad must not exceed ring_tooth_rad "
                f"= {self.ring_tooth_rad} rad: the ring at rest must cover the groove (ch. 3.2)"
            )
        if self.ring_tooth_rad >= pitch:
            raise ParameterError(
                f"unilateral.ring_tooth_rad = {self.ring_tooth_rad}: must be below the pitch "
                f"{pitch:.4f} rad"
            )
        if sync.x_2 + self.dog_chamfer_axial_m > sync.x_max:
            raise ParameterError(
                f"unilateral.dog_chamfer_axial_m = {self.dog_chamfer_axial_m}: must be <= "
                f"x_max - x_2 = {sync.x_max - sync.x_2:g} m"
            )
        for name, beta, mu in (
            ("ring_chamfer_deg", self.ring_chamfer_deg, sync.mu_s),
            ("dog_chamfer_deg", self.dog_chamfer_deg, sync.mu_s2),
        ):
            lo = math.degrees(math.atan(mu))
            hi = math.degrees(math.atan(1.0 / mu)) if mu else 90.0
            if not lo < beta < hi:
                raise ParameterError(
                    f"unilateral.{name} = {beta}: with friction {mu} it must be in "
                    f"({lo:.2f}, {hi:.2f}) deg, or the chamfer self-locks (App. B)"
                )


@dataclass(frozen=True, slots=True)
class Rig(_Validated):
    """The test rig of ch. 7.2: couplings, torque-sensor shaft, eddy-current brake, drive.

    Chain: motor -> flexible coupling -> prototype input shaft (dog gear) -> synchronizer
    -> output shaft -> rigid coupling -> torque-sensor shaft -> flexible coupling -> brake,
    with the encoder on the brake shaft. Motor, sleeve, ring and input-shaft inertias are
    the [powertrain] ones (the prototype is full scale); the dog gear sits on the input
    shaft (ratio 1).
    """

    _section = "rig"
    k_rg: float = _a("rig_k_rg", "k_rg (prototype)", "Nm/rad")
    k_coupling_in: float = _a("rig_k_coupling_in", "k_c1", "Nm/rad")
    c_coupling_in: float = _a("rig_c_coupling_in", "c_c1", "Nm s/rad", lo_open=False)
    k_sensor: float = _a("rig_k_sensor", "k_ts", "Nm/rad")
    c_sensor: float = _a("rig_c_sensor", "c_ts", "Nm s/rad", lo_open=False)
    j_sensor: float = _a("rig_j_sensor", "J_ts", "kg m2")
    k_coupling_out: float = _a("rig_k_coupling_out", "k_c2", "Nm/rad")
    c_coupling_out: float = _a("rig_c_coupling_out", "c_c2", "Nm s/rad", lo_open=False)
    j_brake: float = _a("rig_j_brake", "J_b", "kg m2")
    brake_rated_torque_nm: float = _a("rig_brake_rated_torque_nm", "T_b,rated", "Nm", lo_open=False)
    brake_rated_current_a: float = _a("rig_brake_rated_current_a", "I_f,rated", "A")
    brake_field_current_a: float = _a("rig_brake_field_current_a", "I_f", "A", lo_open=False)
    brake_peak_speed_rpm: float = _a("rig_brake_peak_speed_rpm", "n_b,peak", "rpm")
    brake_drag_nms: float = _a("rig_brake_drag_nms", "c_b", "Nm s/rad", lo_open=False)
    motor_kp: float = _a("rig_motor_kp", "K_p (drive)", "Nm s/rad")
    motor_ki: float = _a("rig_motor_ki", "K_i (drive)", "Nm/rad", lo_open=False)

    def brake_peak_torque_nm(self) -> float:
        """Peak of the torque-speed curve at this field current: T_rated (I_f / I_rated)^2."""
        return (
            self.brake_rated_torque_nm
            * (self.brake_field_current_a / self.brake_rated_current_a) ** 2
        )


@dataclass(frozen=True, slots=True)
class Control(_Validated):
    """Shift control of ch. 5 and 9.4: torque and speed profiles, PI loop, thresholds."""

    _section = "control"
    demand_torque_nm: float = _p(80.0, "T", "Nm", 0.0, 1000.0, lo_open=False, source="ch. 9.4.1")
    torque_phase_s: float = _p(0.25, "t_q1", "s", source="ch. 9.4.1")
    speed_phase_s: float = _p(0.10, "t'_q1", "s", source="ch. 9.4.2")
    dspeed_rpm: float = _p(10.0, "Delta theta-dot", "rpm", source="ch. 9.5 (10 rpm)")
    torque_limit_nm: float = _p(100.0, "T_max", "Nm", source="ch. 6.4, Fig. 6.7 (100 Nm)")
    kp_nms_per_rad: float = _a("kp_nms_per_rad", "K_p", "Nm s/rad")
    ki_nm_per_rad: float = _a("ki_nm_per_rad", "K_i", "Nm/rad", lo_open=False)
    nudge_torque_nm: float = _a("nudge_torque_nm", "T_nudge", "Nm", lo_open=False)
    nudge_after_s: float = _a("nudge_after_s", "t_nudge", "s")
    nudge_speed_rpm: float = _a("nudge_speed_rpm", "Delta omega_nudge", "rpm")
    lock_speed_tol_rad_s: float = _a("lock_speed_tol_rad_s", "omega_lock", "rad/s")


@dataclass(frozen=True, slots=True)
class Numerics(_Validated):
    """Fixed-step integration and sampling."""

    _section = "numerics"
    # Capped at the thesis's largest solver step (5e-5 s, ch. 9.5): above about 1e-4 s a
    # prong can cross a whole chamfer in one step and the contacts go unstable.
    dt_s: float = _p(2e-5, "dt", "s", 0.0, 5e-5, hi_open=False, source="issue: default 20 us")
    sample_period_s: float = _p(1e-4, "sample period", "s", 0.0, 0.1, source="recorded channels")
    post_lock_window_s: float = _a("post_lock_window_s", "t_post", "s")


@dataclass(frozen=True, slots=True)
class Params:
    """All model parameters."""

    powertrain: Powertrain = field(default_factory=Powertrain)
    road: Road = field(default_factory=Road)
    synchronizer: Synchronizer = field(default_factory=Synchronizer)
    unilateral: Unilateral = field(default_factory=Unilateral)
    rig: Rig = field(default_factory=Rig)
    control: Control = field(default_factory=Control)
    numerics: Numerics = field(default_factory=Numerics)

    def __post_init__(self) -> None:
        self.unilateral.check(self.synchronizer)

    def replace(self, **sections: dict[str, Any]) -> Params:
        """Return a copy with fields replaced: replace(control={"dspeed_rpm": 30})."""
        return _apply(self, sections, "<override>")

    def to_dict(self) -> dict[str, dict[str, Any]]:
        """Return the parameters as nested plain dicts (TOML/JSON friendly)."""
        return {
            f.name: {
                g.name: (
                    list(v) if isinstance(v := getattr(getattr(self, f.name), g.name), tuple) else v
                )
                for g in dataclasses.fields(getattr(self, f.name))
            }
            for f in dataclasses.fields(self)
        }


SECTIONS: dict[str, type] = {
    "powertrain": Powertrain,
    "road": Road,
    "synchronizer": Synchronizer,
    "unilateral": Unilateral,
    "rig": Rig,
    "control": Control,
    "numerics": Numerics,
}


def _coerce(section: str, name: str, value: Any, current: Any, source: str) -> Any:
    if isinstance(current, tuple):
        if not isinstance(value, list | tuple) or len(value) != len(current):
            raise ParameterError(
                f"{source}: {section}.{name} = {value!r}: must be a list of {len(current)} numbers"
            )
        return tuple(
            float(v) if isinstance(v, int) and not isinstance(v, bool) else v for v in value
        )
    if isinstance(current, int) and not isinstance(current, bool):
        if isinstance(value, float) and value.is_integer():
            return int(value)
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _apply(base: Params, overrides: dict[str, Any], source: str) -> Params:
    new_sections: dict[str, Any] = {}
    for section, values in overrides.items():
        if section not in SECTIONS:
            raise ParameterError(
                f"{source}: unknown section [{section}]; known: {', '.join(SECTIONS)}"
            )
        if not isinstance(values, dict):
            raise ParameterError(f"{source}: [{section}] must be a table of values")
        cls = SECTIONS[section]
        current = getattr(base, section)
        names = {f.name for f in dataclasses.fields(cls)}
        kwargs = {}
        for name, value in values.items():
            if name not in names:
                raise ParameterError(
                    f"{source}: unknown field {section}.{name}; known: {', '.join(sorted(names))}"
                )
            kwargs[name] = _coerce(section, name, value, getattr(current, name), source)
        try:
            new_sections[section] = dataclasses.replace(current, **kwargs)
        except ParameterError as exc:
            raise ParameterError(f"{source}: {exc}") from None
    try:
        return dataclasses.replace(base, **new_sections)
    except ParameterError as exc:  # the checks across sections
        raise ParameterError(f"{source}: {exc}") from None


def override(params: Params, sections: dict[str, dict[str, Any]], source: str) -> Params:
    """Return params with the given fields replaced; errors name ``source`` as their origin."""
    return _apply(params, sections, source)


def load_params(path: str | Path | None = None, base: Params | None = None) -> Params:
    """Load parameters: defaults, overridden by the TOML file at ``path`` if given."""
    params = base or Params()
    if path is None:
        return params
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ParameterError(f"{p}: parameter file not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{p}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise ParameterError(f"{p}: not a text (UTF-8) file") from None
    except OSError as exc:
        raise ParameterError(f"{p}: cannot read: {exc.strerror or exc}") from None
    return _apply(params, data, str(p))


def dump_toml(params: Params) -> str:
    """Serialize parameters as TOML text that load_params reads back."""
    lines: list[str] = []
    for section, values in params.to_dict().items():
        lines.append(f"[{section}]")
        for name, value in values.items():
            lines.append(f"{name} = {_toml_value(value)}")
        lines.append("")
    return "\n".join(lines)


def _toml_value(value: Any) -> str:
    if isinstance(value, list):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        return repr(value)
    return str(value)


def dataclass_field_names() -> dict[str, set[str]]:
    """Every parameter section and its field names (for dotted names like rig.k_rg)."""
    return {name: {f.name for f in dataclasses.fields(cls)} for name, cls in SECTIONS.items()}


def parameter_unit(path: str) -> str:
    """The unit of a dotted parameter name such as synchronizer.k_rg or powertrain.j_m[0].

    "" when the name is not a parameter or its unit is not stated (a ratio, a flag).
    """
    section, _, name = path.partition(".")
    cls = SECTIONS.get(section)
    if cls is None:
        return ""
    name = name.split("[", 1)[0]
    for f in dataclasses.fields(cls):
        if f.name == name:
            unit = str(f.metadata.get("unit", ""))
            return "" if unit == "-" else unit
    return ""
