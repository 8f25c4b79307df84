"""Every parameter value the thesis does not state, in one place, with its reason.

The starting points come from ../shared/reference/model-notes.md (copied here so the
project never reads that folder at run time). Values marked ``fitted`` were chosen by
``tests/validation/fit_unstated.py`` against thesis Tables 9.3 and 9.5 only; see
docs/model.md for the fit and docs/validation.md for the result.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class Assumed:
    """One value the thesis leaves out."""

    value: float | tuple[float, ...]
    unit: str
    reason: str
    fitted: bool = False


ASSUMED: dict[str, Assumed] = {
    # Road load, eq. 4.5: the thesis gives the form, not the coefficients.
    "f_r": Assumed(0.012, "-", "rolling resistance of a compact EV on asphalt (model-notes)"),
    "c_d": Assumed(0.30, "-", "drag coefficient of a compact EV (model-notes)"),
    "a_f": Assumed(2.2, "m2", "frontal area of a compact EV (model-notes)"),
    "rho_air": Assumed(1.2, "kg/m3", "air at 20 C, sea level (model-notes)"),
    "v_eps": Assumed(
        0.01,
        "m/s",
        "speed over which rolling resistance reaches its full value: the sign() of eq. 4.5 is "
        "smoothed with tanh(v / v_eps) so that the vehicle can stand still",
    ),
    # Contacts, App. A.
    "k_sr": Assumed(
        1.0e6, "Nm/rad^1.5", "steel-steel impact stiffness scaled to the tooth radius (model-notes)"
    ),
    "k_sg": Assumed(1.0e6, "Nm/rad^1.5", "as k_sr: same materials and radius (model-notes)"),
    "q_1": Assumed(1.0e-4, "rad", "penetration of full impact damping, App. A q_1 (model-notes)"),
    # Radii: consistent with J_r = 3.14e-4 kg m2 for a steel ring.
    "r_m": Assumed(0.045, "m", "mean prong contact radius, consistent with J_r (model-notes)"),
    "r_out": Assumed(0.050, "m", "outside radius of ring and dog gear (model-notes)"),
    # Tooth geometry (ch. 8-9, Table 9.1); see docs/model.md for the configuration-space form.
    "chamfer_axial_m": Assumed(
        1.06e-05,
        "m",
        "chamfer axial length Delta L, fitted to Tables 9.3/9.5 (search range 0.01-1 mm): the "
        "relative kinetic energy at 10 rpm deflects a 2500 Nm/rad spring by only a few mrad, "
        "so a wider chamfer blocks the prong for good; model-notes' 1.5 mm start never engaged",
        fitted=True,
    ),
    "ring_tooth_rad": Assumed(
        0.1298,
        "rad",
        "theta_1 as Table 9.1 uses it: the window of prong angles (groove plus both chamfers) "
        "through which a prong enters the ring; below the 0.785 rad pitch; fitted to Tables "
        "9.3/9.5 (model-notes start 0.25)",
        fitted=True,
    ),
    "tip_offset_rad": Assumed(
        0.00117,
        "rad",
        "theta_c of Fig. 8.2(b): the ring deflection at which a sleeve prong on the ring flank "
        "reaches the dog-gear chamfer; fitted to Tables 9.3/9.5",
        fitted=True,
    ),
    "ring_gap_rad": Assumed(0.015, "rad", "theta_gap of the ring travel limit (model-notes)"),
    "precompression_rad": Assumed(
        0.000483,
        "rad",
        "spring pre-compression theta_rg0, T_pre = k_rg theta_rg0: enough to hold the ring "
        "against the ~1 Nm chamfer force; the 0.05-0.1 rad of model-notes gives 125-250 Nm "
        "with k_rg = 2500 Nm/rad, more than the prong can ever overcome; fitted to Tables 9.3/9.5",
        fitted=True,
    ),
    "preload_ramp_rad": Assumed(0.001, "rad", "theta_q1 of D, eq. 9.9"),
    "ring_phase_rad": Assumed(
        (-0.0642, -0.0642, -0.0642),
        "rad",
        "angle of the sleeve prong from the target ring's groove centre when the sleeve "
        "leaves neutral (phase IV), one per gear, positive in the direction the prong moves "
        "relative to the ring; the thesis does not state the alignment",
        fitted=True,
    ),
    # Shift control.
    "kp_nms_per_rad": Assumed(
        2.0, "Nm s/rad", "PI speed loop: K_p = (J_m + J'_gin) * 50 rad/s crossover (model-notes)"
    ),
    "ki_nm_per_rad": Assumed(20.0, "Nm/rad", "PI speed loop: integral zero a decade below"),
    "nudge_torque_nm": Assumed(
        20.0,
        "Nm",
        "motor torque that turns the dog gear out of a head-on-head block (Fig. 9.3f)",
    ),
    "nudge_after_s": Assumed(
        0.02,
        "s",
        "time the sleeve must sit blocked on a tooth (head or chamfer) before the motor turns "
        "the dog gear (Fig. 9.3f)",
    ),
    "nudge_speed_rpm": Assumed(
        10.0,
        "rpm",
        "least speed difference the motor holds while it turns the dog gear off a tooth the "
        "prong is blocked on (it holds the engagement's threshold if that is larger); the "
        "thesis's 10 rpm threshold (ch. 9.5)",
    ),
    "lock_speed_tol_rad_s": Assumed(
        0.01, "rad/s", "speed match of sleeve and dog gear taken as 'identical' for stage 6"
    ),
    # Metrics.
    "post_lock_window_s": Assumed(
        0.2, "s", "time after lock-up over which the engagement torque peak and jerk are taken"
    ),
}
