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
    # Unilateral synchronizer (ch. 3, 4.3): geometry the thesis draws (Figs. 3.2, 4.2-4.8,
    # missing from this copy) but does not dimension. Config space as docs/model.md draws it.
    "u_ring_tooth_rad": Assumed(
        0.25,
        "rad",
        "theta_1, guide-ring tooth width: flat front face plus the beta_1 chamfer, which at "
        "60 deg needs (x_2 - x_1) tan(beta_1) / R_out = 0.173 rad to take the prong from the "
        "ring face (5 mm) to the dog-gear head face (10 mm); model-notes' 0.25 rad",
    ),
    "u_groove_offset_rad": Assumed(
        0.0011,
        "rad",
        "theta_3 - theta_2: ring deflection at which the prong on the ring flank reaches the "
        "dog-gear chamfer (the ring at rest covers the groove, ch. 3.2). With the chamfer "
        "below, the groove opens at 2.8 mrad of prong travel against the ring, chosen as the "
        "deflection a 13000 Nm/rad spring (the critical stiffness of ch. 6.3) reaches in the "
        "30 rpm 2->1 engagement (the ring deflects a few mrad only: the half shafts and tyres, "
        "in series with the springs, take most of the relative kinetic energy). The prong's "
        "~1 mrad press into the ring flank (App. A, k_sr) adds to the deflection, so up to "
        "16000 Nm/rad opens it (20000 does not); 2.2-2.4 mrad would make 13000 the stiffest "
        "that engages (docs/model.md, unilateral section, says why it is not changed)",
    ),
    "u_dog_chamfer_axial_m": Assumed(
        0.05e-3,
        "m",
        "axial depth of the dog-gear chamfer beta_2 (phase 5): 1.7 mrad at 60 deg, within "
        "the 2.8 mrad above (model-notes' 1.5 mm would need 52 mrad)",
    ),
    "u_groove_clearance_rad": Assumed(
        0.0005,
        "rad",
        "theta_5 - theta_4: free angle in the dog groove between the chamfer foot and the far "
        "flank the prong strikes in phase 6 (eq. 4.31): small, the prong meets the flank as "
        "it enters",
    ),
    "u_precompression_rad": Assumed(
        0.001,
        "rad",
        "theta_rg0 of T_p0 = k_rg theta_rg0 (eq. 4.8): holds the ring on its stop in the dog "
        "gear (Fig. 6.2) against the ~1 Nm the chamfer and face friction put on it: 1-10 Nm "
        "for the 1000-10000 Nm/rad springs of Table 6.1",
    ),
    "u_preload_ramp_rad": Assumed(
        0.0001,
        "rad",
        "regularisation, not geometry: eq. 4.8's pre-load T_p0 is a constant torque off the "
        "stop; it ramps in over this ring deflection so the torque is continuous at the stop. "
        "Kept well below the 1.5-2.8 mrad the ring moves in an engagement: with 1 mrad (the "
        "bilateral theta_q1) a 20000 Nm/rad 1st-gear spring engaged, with 1e-4 or 2e-5 it does "
        "not, and the peaks and times move by < 0.1 Nm and < 1 ms between the two",
    ),
    "u_ring_phase_rad": Assumed(
        0.05,
        "rad",
        "prong angle from the leading flank of the ring tooth in front of it (the ring at rest "
        "on its stop, i.e. in the dog gear's frame) when the sleeve leaves neutral: on the "
        "ring face, so that at 10-60 rpm it reaches the chamfer before it lands and 'only "
        "stops at 10 mm' as in Fig. 6.8",
    ),
    # Test rig (ch. 7.2): the thesis names the parts but gives no dimensions.
    "rig_k_rg": Assumed(
        1000.0,
        "Nm/rad",
        "torque-spring stiffness of the rig's prototype: not stated in ch. 7; the "
        "'non-optimized' 1000 Nm/rad of ch. 6.3-6.4",
    ),
    "rig_k_coupling_in": Assumed(
        3000.0, "Nm/rad", "flexible jaw coupling motor -> prototype (elastomer spider, size ~28)"
    ),
    "rig_c_coupling_in": Assumed(0.5, "Nm s/rad", "elastomer damping of that coupling"),
    "rig_k_sensor": Assumed(
        6000.0,
        "Nm/rad",
        "output shaft + rigid coupling + strain-gauge shaft: G pi d^4 / (32 L) for a 20 mm, "
        "0.2 m steel shaft (79 GPa) is 6.2 kNm/rad",
    ),
    "rig_c_sensor": Assumed(0.5, "Nm s/rad", "structural damping of the sensor shaft"),
    "rig_j_sensor": Assumed(0.002, "kg m2", "sensor shaft far flange and the coupling hub on it"),
    "rig_k_coupling_out": Assumed(3000.0, "Nm/rad", "flexible coupling sensor shaft -> brake"),
    "rig_c_coupling_out": Assumed(0.5, "Nm s/rad", "elastomer damping of that coupling"),
    "rig_j_brake": Assumed(
        0.1, "kg m2", "rotor of a small Eaton Dynamatic eddy-current absorber and its shaft"
    ),
    "rig_brake_rated_torque_nm": Assumed(
        50.0, "Nm", "eddy-current brake peak torque at rated field current"
    ),
    "rig_brake_rated_current_a": Assumed(2.0, "A", "rated field current of the brake"),
    "rig_brake_field_current_a": Assumed(
        0.05,
        "A",
        "field current during engagement tests: a light load (0.03 Nm at 500 rpm), so the "
        "released output side coasts down by only ~5 rpm/s and a 10 rpm difference lasts "
        "through the ~0.6 s the prong takes to cross the gap; a heavier brake closes it first",
    ),
    "rig_brake_peak_speed_rpm": Assumed(
        1000.0, "rpm", "speed of the brake's torque peak (eddy-current torque-speed curve)"
    ),
    "rig_brake_drag_nms": Assumed(
        0.0005, "Nm s/rad", "bearing and windage drag of the brake and the output side"
    ),
    "rig_motor_kp": Assumed(
        2.0, "Nm s/rad", "rig drive's speed loop: as the vehicle motor's (Fig. 5.2 PI)"
    ),
    "rig_motor_ki": Assumed(20.0, "Nm/rad", "integral zero a decade below the crossover"),
    # Metrics.
    "post_lock_window_s": Assumed(
        0.2, "s", "time after lock-up over which the engagement torque peak and jerk are taken"
    ),
}
