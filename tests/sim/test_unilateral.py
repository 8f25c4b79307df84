"""Unilateral Harpoon shift (ch. 3, 4.3): phases 1-7, failure modes, the two variants."""

from __future__ import annotations

import numpy as np
import pytest

from sim import Params, Scenario, simulate
from tests.validation import unilateral as uni


def _rig(synchronizer: str, direction: str, dspeed: float = 35.0, k_rg: float | None = None):
    prm = Params().replace(control={"dspeed_rpm": dspeed})
    if k_rg is not None:
        prm = prm.replace(rig={"k_rg": k_rg})
    return simulate(
        Scenario(
            topology="rig",
            synchronizer=synchronizer,
            direction=direction,
            motor_rpm=500.0,
            params=prm,
        )
    )


def test_unilateral_goes_through_phases_1_to_7_in_order() -> None:
    res = _rig("unilateral", "sleeve-faster")
    assert res.shifts[0].engaged
    assert res.stage_sequence()[-8:] == [0, 1, 2, 3, 4, 5, 6, 7]


def test_phase_1_goes_straight_to_phase_3_when_the_prong_clears_the_ring_tooth() -> None:
    # ch. 4.3: "the prongs can directly touch ... the dog gear flat head face instead of the
    # guide ring front face, which means the actuation enters phase ... 3". At 0.4 rad from
    # the ring tooth's leading flank (tooth 0.25 rad wide) the prong misses the ring.
    prm = Params().replace(unilateral={"ring_phase_rad": 0.4}, control={"dspeed_rpm": 35.0})
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", motor_rpm=500.0, params=prm))
    s = res.shifts[0]
    assert s.engaged, s.failure
    after = [int(e.value) for e in res.events if e.kind == "stage" and e.t_s >= s.engage_start_s]
    assert after == [1, 3, 4, 5, 6, 7]
    # The sleeve first stops at the dog-gear face (10 mm), never at the ring face (5 mm).
    m = (res.t >= s.engage_start_s) & (res["stage"] == 3)
    assert np.all(np.abs(res["x_sleeve"][m] - 10e-3) < 1e-6)


def test_unilateral_refuses_when_the_sleeve_is_slower() -> None:
    res = _rig("unilateral", "sleeve-slower")
    s = res.shifts[0]
    assert not s.engaged
    assert s.dspeed_rpm < 0.0
    assert "slower than the dog gear" in s.failure
    assert not any(e.kind == "lock" for e in res.events)
    assert 7 not in res.stage_sequence()
    # It never reaches the groove either: the prong stays out of phases 5 and 6.
    assert not {5, 6} & set(res.stage_sequence())


def test_unilateral_refuses_a_speed_difference_too_small_for_the_spring() -> None:
    res = _rig("unilateral", "sleeve-faster", dspeed=3.0, k_rg=20000.0)
    s = res.shifts[0]
    assert not s.engaged
    assert s.dspeed_rpm > 0.0
    assert "too small" in s.failure and "never reached the dog-gear chamfer" in s.failure
    assert 4 in res.stage_sequence() and 5 not in res.stage_sequence()


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        # Cut short with most of the difference left: the time ran out, not the difference.
        ({"engage_timeout_s": 0.1}, "not locked up within 0.10 s: phase 3 at the end"),
        # The valve slower than the time allowed: the sleeve never moved.
        ({"valve_delay_s": 0.5, "engage_timeout_s": 0.3}, "did not leave neutral within 0.30 s"),
    ],
)
def test_an_engagement_cut_short_says_the_time_ran_out(extra: dict, says: str) -> None:  # type: ignore[type-arg]
    prm = Params().replace(control={"dspeed_rpm": 35.0})
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", direction="sleeve-faster",
                            motor_rpm=500.0, params=prm, **extra))  # fmt: skip
    s = res.shifts[0]
    assert not s.engaged
    assert says in s.failure, s.failure
    assert "too small" not in s.failure


@pytest.mark.parametrize("direction", ["sleeve-faster", "sleeve-slower"])
def test_bilateral_engages_in_both_directions(direction: str) -> None:
    res = _rig("bilateral", direction)
    s = res.shifts[0]
    assert s.engaged, s.failure
    assert (s.dspeed_rpm > 0.0) == (direction == "sleeve-faster")
    assert res.stage_sequence()[-7:] == [0, 1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("gears", [(1, 2), (2, 1), (3, 2)])
def test_vehicle_shift_synchronises_the_dog_gear_below_the_sleeve(gears) -> None:  # type: ignore[no-untyped-def]
    prm = Params().replace(control={"dspeed_rpm": 30.0})
    res = simulate(Scenario(gears=gears, motor_rpm=1500.0, synchronizer="unilateral", params=prm))
    s = res.shifts[0]
    assert s.engaged, s.failure
    # Upshifts come down through zero, downshifts up from below: both end sleeve-faster.
    assert 27.0 <= s.dspeed_rpm <= 31.0
    assert res.stage_sequence()[-1] == 7


def test_multi_shift_path_of_figs_6_4_to_6_8() -> None:
    prm = Params().replace(unilateral={"k_rg": [1000.0] * 3}, control={"dspeed_rpm": 30.0})
    res = simulate(
        Scenario(gears=(1, 2, 3, 2, 1), motor_rpm=1500.0, synchronizer="unilateral", params=prm)
    )
    assert [(s.from_gear, s.to_gear) for s in res.shifts] == [(1, 2), (2, 3), (3, 2), (2, 1)]
    assert all(s.engaged for s in res.shifts)
    locks = [e.value for e in res.events if e.kind == "lock"]
    assert locks == ["gear 2", "gear 3", "gear 2", "gear 1"]


@pytest.mark.parametrize("springs", sorted(uni.SPRINGS))
def test_the_sleeve_stops_at_the_dog_face_not_at_the_ring_face(springs: str) -> None:
    # Fig. 6.8: "in all the cases ... the sleeve does not stop at the position of 5 mm but
    # only stops at 10 mm": it slips over the ring chamfer (phase 2) and waits on the dog
    # gear's head face (phase 3) in every engagement of the multi-shift.
    res = simulate(
        Scenario(
            gears=uni.PATH,
            motor_rpm=uni.MOTOR_RPM,
            synchronizer="unilateral",
            params=uni.params(springs),
        )
    )
    t, x = res.channels["t"], np.abs(res.channels["x_sleeve"])
    dt = float(t[1] - t[0])
    assert len(res.shifts) == 4
    for s in res.shifts:
        m = (t >= s.engage_start_s) & (t <= s.lock_s)
        at_ring = np.count_nonzero(np.abs(x[m] - 5e-3) < 1e-4) * dt
        at_dog = np.count_nonzero(np.abs(x[m] - 10e-3) < 1e-4) * dt
        assert at_ring < 0.005, (s.from_gear, s.to_gear, at_ring)  # passing through
        assert at_dog > 0.05, (s.from_gear, s.to_gear, at_dog)  # waiting on the head


def test_a_prong_pushed_back_off_the_dog_chamfer_is_a_speed_difference_too_small() -> None:
    # With stiffer flank contacts (k_sr, k_sg 3e6) the 30 rpm 2->1 engagement of the
    # Table 6.1 study brings the prong onto the dog-gear chamfer (phase 5) against a 16000
    # Nm/rad ring, and the springs push it back before the groove opens.
    base = Params().replace(synchronizer={"k_sr": 3e6, "k_sg": 3e6})
    p = uni.params("optimized", base).replace(unilateral={"k_rg": [16000.0, 4000.0, 2500.0]})
    res = simulate(
        Scenario(gears=(2, 1), motor_rpm=uni.MOTOR_RPM, synchronizer="unilateral", params=p)
    )
    s = res.shifts[0]
    assert not s.engaged
    assert "too small" in s.failure and "pushed it back" in s.failure
    assert 5 in res.stage_sequence() and 6 not in res.stage_sequence()


def test_a_speed_difference_that_dies_away_before_the_ring_flank_says_so() -> None:
    # On the rig at 10 rpm with the light brake, a prong that starts far from the ring's
    # flank slides on the dog gear's face while drag closes the difference: it never
    # pushes the ring (phase 4).
    prm = Params().replace(control={"dspeed_rpm": 10.0}, unilateral={"ring_phase_rad": 0.278})
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", motor_rpm=500.0,
                            params=prm.replace(rig={"brake_field_current_a": 0.05})))  # fmt: skip
    s = res.shifts[0]
    assert not s.engaged
    assert "died away before the prong reached the guide ring's flank" in s.failure
    assert 4 not in res.stage_sequence()


def _step_to_ring_face(phase_rad: float):  # type: ignore[no-untyped-def]
    """Step the 2->1 downshift with the prong over the ring's front face, the kernel's state
    and packed parameters at the step boundaries where the sleeve rests on that face."""
    import math

    from sim import layout as L
    from sim.kernel import run
    from sim.scenario import engaged_state, packed_params
    from sim.simulate import kernel_params

    prm = uni.params("non-optimized").replace(unilateral={"ring_phase_rad": phase_rad})
    sc = Scenario(gears=(2, 1), motor_rpm=1500.0, synchronizer="unilateral", params=prm)
    p = packed_params(sc)
    y, d = engaged_state(p, 1, 1500.0 * math.pi / 30.0, 100.0)
    to, ts = sc.shift_arrays()
    pk = kernel_params(p)
    rec, ev, cnt = np.empty((L.NCH, 10)), np.empty((10000, 3)), np.zeros(1, dtype=np.int64)
    t = 0.0
    on_face = []
    for _ in range(int(0.8 / p[L.DT]) // 10):
        t, _ = run(y, d, pk, t, 10, 10**9, rec, 0, ev, cnt, to, ts)
        if int(d[L.D_MODE]) == L.M_RHEAD:
            on_face.append((y.copy(), d.copy()))
    return on_face, pk


def test_the_prong_resting_on_the_ring_face_rubs_it_with_mu_sg() -> None:
    from sim import layout as L
    from sim.unilateral import sync_torques_u

    on_face, pk = _step_to_ring_face(-0.06)
    assert len(on_face) > 10  # it lands on the face and slides along it
    sy = Params().synchronizer
    rub = sy.mu_sg * sy.f_a * sy.r_m  # 0.0855 Nm: mu_sg F_a R_m (as eqs. 4.16-4.17)
    for y, d in on_face:
        assert y[L.X_S] == pytest.approx(pk[L.X1])
        ts, tr, tg = sync_torques_u(y, d, pk)
        sign = np.sign(y[L.W_S] - y[L.W_R + int(d[L.D_GEAR])])
        assert ts == pytest.approx(-sign * rub, rel=1e-3)  # it slows the faster sleeve
        assert tr == pytest.approx(-ts) and tg == 0.0


def test_the_prong_is_placed_in_the_dog_gears_frame() -> None:
    import math

    from sim import layout as L
    from sim.scenario import engaged_state, packed_params
    from sim.simulate import kernel_params
    from sim.unilateral import angles_u, begin_engagement_u

    # The groove is cut in the dog gear: where the prong starts is set against the dog
    # gear's teeth (the ring at rest on its stop), so a ring still deflected when the sleeve
    # leaves neutral moves phi, the prong against the ring, and not u.
    phase = 0.05
    prm = uni.params("non-optimized").replace(unilateral={"ring_phase_rad": phase})
    sc = Scenario(gears=(2, 1), motor_rpm=1500.0, synchronizer="unilateral", params=prm)
    p = packed_params(sc)
    pk = kernel_params(p)
    y, d = engaged_state(p, 1, 1500.0 * math.pi / 30.0, 100.0)
    g = 0
    d[L.D_GEAR] = g
    delta0 = 4e-4
    y[L.TH_R + g] = y[L.TH_GIN] * pk[L.IG1 + g] + delta0
    begin_engagement_u(y, d, pk, g)
    phi, _, u, _ = angles_u(y, d, pk, g)
    assert u == pytest.approx(phase, abs=1e-12)
    assert phi == pytest.approx(phase - delta0, abs=1e-12)


def test_the_pre_load_regularisation_does_not_set_the_result() -> None:
    # Eq. 4.8's T_p0 is a step off the stop; the ramp that keeps the torque continuous
    # (unilateral.preload_ramp_rad) is five times narrower here (a tenth puts the stop's
    # stiffness near the 20 us step's stability limit) and the engagements of the
    # Table 6.1 path hardly move.
    def path(ramp: float) -> list:  # type: ignore[type-arg]
        prm = uni.params("optimized").replace(unilateral={"preload_ramp_rad": ramp})
        sc = Scenario(
            gears=uni.PATH, motor_rpm=uni.MOTOR_RPM, synchronizer="unilateral", params=prm
        )
        return simulate(sc).shifts

    ramp = Params().unilateral.preload_ramp_rad
    for a, b in zip(path(ramp), path(ramp / 5.0), strict=True):
        assert a.engaged and b.engaged
        assert b.torque_peak_nm == pytest.approx(a.torque_peak_nm, abs=0.1)
        assert b.engaging_time_s == pytest.approx(a.engaging_time_s, abs=1e-3)
    # Nor whether a stiff 1st-gear spring opens the groove (ch. 6.3's critical stiffness):
    # as wide as the ring's working travel (1 mrad), the ramp let 20000 Nm/rad through.
    for k in (16000.0, 20000.0):
        runs = []
        for r in (ramp, ramp / 5.0):
            prm = uni.params("optimized").replace(
                unilateral={"preload_ramp_rad": r, "k_rg": [k, 4000.0, 2500.0]}
            )
            sc = Scenario(
                gears=(2, 1), motor_rpm=uni.MOTOR_RPM, synchronizer="unilateral", params=prm
            )
            runs.append(simulate(sc).shifts[0].engaged)
        assert runs[0] == runs[1] == (k < 20000.0), k
