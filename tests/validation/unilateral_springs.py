"""Why the unilateral springs hardly change the Table 6.2 peaks: the energy of the engagement.

    python -m tests.validation.unilateral_springs

For the 2->1 engagement into gear 1 (the Table 6.1/6.2 runs of tests/validation/unilateral.py)
it prints, per 1st-gear spring: how long phases 4-5 last, the speed difference sleeve minus
dog gear at phase 4 and at groove entry (phase 6), the ring's deflection, and the share of
the relative kinetic energy 1/2 J_red dw^2 the spring holds at groove entry. Then the
closed forms that bound that share (the driveline's compliance in series with the spring),
and a sweep of the groove offset (theta_3 - theta_2) against the spring: engaged or not,
the largest ring deflection and the half shaft's largest dynamic torque after groove entry.
Last, the critical stiffness of ch. 6.3 against the flank contacts' stiffness (k_sr, k_sg):
which 1st-gear springs still engage, how far the ring turns and how deep the prong presses
into the ring flank. docs/model.md (unilateral section) quotes these numbers.
"""

from __future__ import annotations

import math

import numpy as np

from sim import Params, Result, Scenario, simulate
from sim.scenario import packed_params, rigid_halfshaft_gain
from tests.validation.unilateral import MOTOR_RPM, PATH, params

RPM = 30.0 / math.pi
SPRINGS_1ST = (1000.0, 10000.0, 13000.0)
SWEEP_K = (1000.0, 2500.0, 10000.0, 13000.0, 20000.0)
SWEEP_GROOVE_RAD = (0.0011, 0.003, 0.006, 0.012, 0.025, 0.05)
CRITICAL_K = (10000.0, 13000.0, 16000.0, 20000.0)
CONTACT_K = (1e6, 3e6, 1e7)  # model-notes: about 1e6, study 1e5-1e7


def _run(
    k_1st: float,
    path: tuple[int, ...],
    extra: dict[str, float] | None = None,
    base: Params | None = None,
) -> Result:
    """Table 6.1's spring set around k_1st: 1000 the non-optimized one, else the optimized."""
    others = (1000.0, 1000.0) if k_1st == 1000.0 else (4000.0, 2500.0)
    p = params("optimized", base).replace(
        unilateral={"k_rg": [k_1st, *others], **(extra or {})},
        numerics={"sample_period_s": 2e-5},
    )
    return simulate(Scenario(gears=path, motor_rpm=MOTOR_RPM, synchronizer="unilateral", params=p))


def _inertias() -> tuple[float, float]:
    """Upstream of gear 1 and the vehicle side, both at the sleeve (kg m2)."""
    pt = Params().powertrain
    g1, gd = pt.gear_ratios[0], pt.final_ratio
    j_up = (pt.j_m + pt.j_gin) * g1**2  # Table 6.1's equivalent inertia
    j_dn = pt.j_s + (pt.j_dout + pt.j_h + pt.j_v) / gd**2
    return j_up, j_dn


def _compliance_rest() -> float:
    """The driveline's compliance in series with the ring spring, at the sleeve (rad/Nm)."""
    pt = Params().powertrain
    g1, gd = pt.gear_ratios[0], pt.final_ratio
    return 1 / (pt.k_1 * g1**2) + 1 / pt.k_2 + gd**2 / pt.k_3 + gd**2 / pt.k_4


def energy_table() -> list[str]:
    """Phases 4-6 of the 2->1 engagement in the multi-shift path, per 1st-gear spring."""
    j_up, j_dn = _inertias()
    j_red = j_up * j_dn / (j_up + j_dn)
    t_p0 = Params().unilateral.precompression_rad
    lines = [f"J_up {j_up:.4f} kg m2, J_dn {j_dn:.3f} kg m2, J_red {j_red:.4f} kg m2"]
    for k in SPRINGS_1ST:
        res = _run(k, PATH)
        c, t = res.channels, res.channels["t"]
        m = next(s for s in res.shifts if (s.from_gear, s.to_gear) == (2, 1))
        w = (t >= m.engage_start_s) & (t <= m.lock_s)
        st = c["stage"]
        i4, i6 = np.where(w & (st == 4))[0][0], np.where(w & (st == 6))[0][0]
        dw = c["w_sleeve"] - c["w_dog1"]
        d6, dmax = c["ring_deflection"][i6], np.max(c["ring_deflection"][w])
        e_rel = 0.5 * j_red * dw[i4] ** 2
        e_ring = 0.5 * k * d6**2 + k * t_p0 * d6
        quarter = 0.5 * math.pi * math.sqrt(j_up / k)
        lines.append(
            f"k_rg {k:6.0f}: phases 4-5 {1e3 * (t[i6] - t[i4]):.2f} ms (quarter period "
            f"{1e3 * quarter:.1f} ms); dw {dw[i4] * RPM:.1f} -> {dw[i6] * RPM:.1f} rpm; ring "
            f"{d6 * 1e3:.2f} mrad at entry, {dmax * 1e3:.2f} max; spring holds "
            f"{e_ring * 1e3:.0f} of {e_rel * 1e3:.0f} mJ ({100 * e_ring / e_rel:.1f} %); "
            f"torque peak from lock-up {m.torque_peak_nm:.1f} Nm"
        )
    c_rest = _compliance_rest()
    shares = ", ".join(
        f"{100 * (1 / k) / (1 / k + c_rest):.0f} % at {k:g}" for k in (1000.0, 10000.0)
    )
    lines.append(
        f"driveline compliance in series at the sleeve {c_rest:.3e} rad/Nm: the most a "
        f"spring can hold is its share, {shares}"
    )
    return lines


def groove_sweep() -> list[str]:
    """The 2->1 engagement alone, over groove offsets and 1st-gear springs."""
    gain = rigid_halfshaft_gain(packed_params(Scenario(gears=(2, 1), synchronizer="unilateral")), 0)
    lines = []
    for g in SWEEP_GROOVE_RAD:
        cells = []
        for k in SWEEP_K:
            res = _run(k, (2, 1), {"groove_offset_rad": g})
            m = res.shifts[0]
            c, t = res.channels, res.channels["t"]
            w = (t >= m.engage_start_s) & (t <= (m.lock_s if m.engaged else t[-1]))
            dmax = np.max(c["ring_deflection"][w]) * 1e3
            if not m.engaged:
                cells.append(f"{k:g}: no ({dmax:.1f} mrad)")
                continue
            i6 = np.where(w & (c["stage"] == 6))[0][0]
            after = (t >= t[i6]) & (t <= m.lock_s + 0.2)
            dyn = np.max(np.abs(c["t_halfshaft"] - gain * c["t_motor"])[after])
            cells.append(f"{k:g}: {dyn:.0f} Nm ({dmax:.1f} mrad)")
        lines.append(f"groove offset {g * 1e3:5.1f} mrad | " + " | ".join(cells))
    return lines


def critical_stiffness() -> list[str]:
    """The 2->1 engagement alone, over 1st-gear springs and flank-contact stiffnesses."""
    lines = []
    for kc in CONTACT_K:
        base = Params().replace(synchronizer={"k_sr": kc, "k_sg": kc})
        cells = []
        for k in CRITICAL_K:
            res = _run(k, (2, 1), base=base)
            m = res.shifts[0]
            c, t = res.channels, res.channels["t"]
            w = (t >= m.engage_start_s) & (t <= (m.lock_s if m.engaged else t[-1]))
            dmax = np.max(c["ring_deflection"][w]) * 1e3
            # Into the ring flank: the prong's rotation against the ring from first contact
            # (phase 4) to groove entry (phase 6) or the end.
            st = c["stage"]
            i4 = np.where(w & (st == 4))[0]
            i6 = np.where(w & (st == 6))[0]
            pen = 0.0
            if i4.size:
                j = slice(i4[0], i6[0] if i6.size else int(np.where(w)[0][-1]))
                rel = np.cumsum((c["w_sleeve"] - c["w_ring1"])[j]) * (t[1] - t[0])
                pen = float(np.max(rel)) * 1e3
            verdict = "engages" if m.engaged else "fails"
            cells.append(f"{k:g}: {verdict} (ring {dmax:.2f}, flank {pen:.2f} mrad)")
        lines.append(f"k_sr = k_sg = {kc:.0e} | " + " | ".join(cells))
    return lines


def main() -> None:
    for line in energy_table():
        print(line)
    print("collision peak (half shaft, dynamic part, from groove entry), largest ring deflection")
    for line in groove_sweep():
        print(line)
    print("critical stiffness (ch. 6.3: 13000 engages, above fails) against the flank contacts")
    for line in critical_stiffness():
        print(line)


if __name__ == "__main__":
    main()
