"""Gear shifts through the five SHIFT phases with the bilateral synchronizer."""

from __future__ import annotations

import numpy as np
import pytest

from sim import Params, Plant, Scenario, simulate
from sim import layout as L
from sim.simulate import record_buffer, recorded_channels


@pytest.fixture(scope="module")
def upshift_fig_9_5():  # type: ignore[no-untyped-def]
    return simulate(Scenario(gears=(1, 2), motor_rpm=1800.0))


def test_upshift_runs_phases_i_to_v_in_order(upshift_fig_9_5) -> None:  # type: ignore[no-untyped-def]
    phases = [e.value for e in upshift_fig_9_5.events if e.kind == "phase"]
    assert phases == ["I", "II", "III", "IV", "V", "0"]


def test_upshift_stages_6_to_0_then_0_to_6_in_order(upshift_fig_9_5) -> None:  # type: ignore[no-untyped-def]
    assert upshift_fig_9_5.stage_sequence() == [0, 1, 2, 3, 4, 5, 6]
    stage = upshift_fig_9_5["stage"]
    assert stage[0] == 6  # engaged in 1st at the start
    first_zero = int(np.argmax(stage == 0))
    assert np.all(np.diff(stage[first_zero:]) >= 0)  # never back a stage once engaging


def test_upshift_shift_time_near_fig_9_5(upshift_fig_9_5) -> None:  # type: ignore[no-untyped-def]
    s = upshift_fig_9_5.shifts[0]
    assert s.engaged
    assert s.shift_time_s == pytest.approx(0.85, abs=0.1)
    assert 0.0 < s.engaging_time_s < s.shift_time_s


def test_speed_difference_is_at_threshold_when_phase_iv_starts(upshift_fig_9_5) -> None:  # type: ignore[no-untyped-def]
    r = upshift_fig_9_5
    i = int(np.searchsorted(r.t, r.shifts[0].engage_start_s))
    dw_rpm = (r["w_dog2"][i] - r["w_sleeve"][i]) * 30 / np.pi
    assert dw_rpm == pytest.approx(10.0, abs=0.5)  # dog gear faster on an upshift
    # At lock-up sleeve and dog gear turn together.
    j = int(np.searchsorted(r.t, r.shifts[0].lock_s)) + 1
    assert r["w_dog2"][j] == pytest.approx(r["w_sleeve"][j], abs=1e-9)


@pytest.mark.parametrize("gears", [(1, 2), (2, 1), (2, 3), (3, 2), (1, 3), (3, 1)])
def test_engages_whether_the_sleeve_is_faster_or_slower(gears: tuple[int, int]) -> None:
    r = simulate(Scenario(gears=gears, motor_rpm=1500.0))
    s = r.shifts[0]
    assert s.engaged, r.stage_sequence()
    up = gears[1] > gears[0]
    i = int(np.searchsorted(r.t, s.engage_start_s))
    dw = r[f"w_dog{gears[1]}"][i] - r["w_sleeve"][i]
    assert (dw > 0) == up  # upshift: dog gear faster; downshift: sleeve faster


@pytest.mark.parametrize("gears", [(1, 2), (2, 1)])
def test_stages_keep_the_travel_bounds_of_table_9_1(gears: tuple[int, int]) -> None:
    # Table 9.1's state constraints on x_s: stage 1 short of the ring (x_1), 2 on the ring
    # chamfers (x_1 .. x_1 + 2 Delta L), 3 in the ring groove short of the dog gear (x_2),
    # 4 on the dog chamfers (x_2 .. x_2 + 2 Delta L), 5 in the dog groove, 6 at x_max.
    sy = Params().synchronizer
    x1, x2, xmax, dl = sy.x_1, sy.x_2, sy.x_max, sy.chamfer_axial_m
    r = simulate(Scenario(gears=gears, motor_rpm=1800.0))
    s = r.shifts[0]
    m = (r.t >= s.engage_start_s) & (r.t <= s.lock_s + 0.01)
    x, stage = r["x_sleeve"][m], r["stage"][m]
    tol = 1e-9
    bounds = {
        1: (0.0, x1),
        2: (x1, x1 + 2 * dl),
        3: (x1 + 2 * dl, x2),
        4: (x2, x2 + 2 * dl),
        5: (x2 + 2 * dl, xmax),
        6: (xmax, xmax),
    }
    seen = set()
    for k, (lo, hi) in bounds.items():
        sel = stage == k
        if sel.any():
            seen.add(k)
            assert lo - tol <= x[sel].min() and x[sel].max() <= hi + tol, (
                k,
                x[sel].min(),
                x[sel].max(),
            )
    assert {1, 3, 4, 5, 6} <= seen


@pytest.mark.parametrize(("gears", "side"), [((1, 2), "c"), ((2, 1), "a")])
def test_contacts_are_on_the_side_the_speed_difference_drives(
    gears: tuple[int, int], side: str
) -> None:
    # Table 9.1's sub-states: a sleeve faster than the dog gear (a downshift) meets the
    # lower chamfers and flanks (a), a slower one (an upshift) the upper ones (c); b is no
    # chamfer or flank contact. The shift is bilateral: the same stages, mirrored.
    r = simulate(Scenario(gears=gears, motor_rpm=1800.0))
    s = r.shifts[0]
    labels = {e.value for e in r.events if e.kind == "stage" and e.t_s >= s.engage_start_s}
    other = "a" if side == "c" else "c"
    assert {f"4{side}", f"5{side}"} <= labels
    assert not {f"4{other}", f"5{other}"} & labels


def test_the_ring_travel_limit_stops_a_soft_spring() -> None:
    # |dtheta_rg| <= theta_1 / 2 + theta_gap (ch. 8.2): Table 9.5's 100 Nm/rad spring at
    # 30 rpm is pushed onto the stop, which holds it (an App. A contact: a little
    # penetration); the 2500 one stays well inside.
    sy = Params().synchronizer
    peaks = {}
    for k in (100.0, 2500.0):
        prm = Params().replace(synchronizer={"k_rg": [k] * 3}, control={"dspeed_rpm": 30.0})
        r = simulate(Scenario(gears=(2, 1), motor_rpm=2000.0, restore=False, params=prm))
        assert r.shifts[0].engaged
        peaks[k] = float(np.max(np.abs(r["ring_deflection"])))
    assert sy.ring_travel_rad <= peaks[100.0] < sy.ring_travel_rad + 2e-3
    assert peaks[2500.0] < 0.5 * sy.ring_travel_rad


def test_multi_shift_1_2_3_2_1() -> None:
    r = simulate(Scenario(gears=(1, 2, 3, 2, 1), motor_rpm=1500.0, spacing_s=1.2))
    assert [(s.from_gear, s.to_gear) for s in r.shifts] == [(1, 2), (2, 3), (3, 2), (2, 1)]
    assert all(s.engaged for s in r.shifts)
    starts = [s.start_s for s in r.shifts]
    assert starts == sorted(starts)


@pytest.mark.parametrize("profile", ["step", "bump"])
def test_torque_reduction_follows_eq_5_1_or_9_27(profile: str) -> None:
    r = simulate(Scenario(gears=(1, 2), motor_rpm=1800.0, profile=profile))
    s = r.shifts[0]
    t0, tq1, big_t = s.start_s, 0.25, 80.0
    m = (r.t > t0) & (r.t < t0 + tq1)
    x = (r.t[m] - t0) / tq1
    if profile == "bump":
        expected = np.e * big_t * np.exp(-1.0 / (1.0 - x**2))  # A = e T
    else:
        expected = big_t * (1.0 - x**2 * (3.0 - 2.0 * x))
    # The controller sets the torque at the start of each 20 us step: a step's lag.
    assert np.max(np.abs(r["t_motor"][m] - expected)) < 0.05
    assert s.engaged


def test_phase_iii_tracks_the_speed_profile_of_eq_9_28(upshift_fig_9_5) -> None:  # type: ignore[no-untyped-def]
    # The dog gear follows theta_g0 + (theta_s - dtheta - theta_g0) Step(t, t'_q0, t'_q1)
    # through the PI loop of Fig. 5.2 (gains assumed: a 50 rad/s crossover). The loop
    # lags the profile's steep middle, then settles onto its end: phase III ends within
    # 10 ms of t'_q1 = 0.10 s, when the difference reaches the threshold.
    r = upshift_fig_9_5
    iii = next(ph for ph in r.shifts[0].phases if ph.name == "III")
    assert 0.10 <= iii.duration_s < 0.11
    m = (r.t >= iii.start_s) & (r.t < iii.end_s)
    w_g0 = r["w_dog2"][np.searchsorted(r.t, iii.start_s)]
    x = np.clip((r.t[m] - iii.start_s) / 0.10, 0.0, 1.0)
    target = r["w_sleeve"][m] + 10.0 * np.pi / 30.0  # upshift: the dog gear 10 rpm above
    ref = w_g0 + (target - w_g0) * x**2 * (3.0 - 2.0 * x)
    lag = np.abs(r["w_dog2"][m] - ref)
    change = abs(target[-1] - w_g0)
    assert np.max(lag) < 0.3 * change  # the PI loop's lag on the steep part
    assert lag[-1] < 0.01 * change  # and on the profile's end when phase IV starts


@pytest.mark.parametrize("profile", ["step", "bump"])
def test_torque_restoration_follows_eq_5_1_or_9_27(profile: str) -> None:
    r = simulate(Scenario(gears=(1, 2), motor_rpm=1800.0, profile=profile))
    v = next(ph for ph in r.shifts[0].phases if ph.name == "V")
    tq1, big_t = 0.25, 80.0
    assert v.duration_s == pytest.approx(tq1, abs=1e-4)
    m = (r.t > v.start_s) & (r.t < v.start_s + tq1)
    x = (r.t[m] - v.start_s) / tq1
    if profile == "bump":
        expected = big_t - np.e * big_t * np.exp(-1.0 / (1.0 - x**2))  # eq. 9.27, mirrored
    else:
        expected = big_t * x**2 * (3.0 - 2.0 * x)  # eq. 5.1 from 0 to T
    assert np.max(np.abs(r["t_motor"][m] - expected)) < 0.05


def test_a_run_cut_short_says_which_phase_it_did_not_finish() -> None:
    full = simulate(Scenario(gears=(1, 2), motor_rpm=1800.0)).shifts[0]
    v = next(ph for ph in full.phases if ph.name == "V")
    cut = simulate(Scenario(gears=(1, 2), motor_rpm=1800.0, max_duration_s=v.start_s + 0.1)).shifts[
        0
    ]
    assert cut.engaged  # it locked up before the end
    assert [ph.complete for ph in cut.phases] == [True, True, True, True, False]
    assert cut.phases[-1].duration_s < v.duration_s
    assert np.isnan(cut.shift_time_s)
    assert cut.to_dict()["phases"]["V"]["complete"] is False


def test_no_restore_keeps_motor_torque_zero_after_engagement() -> None:
    r = simulate(Scenario(gears=(2, 1), motor_rpm=1500.0, restore=False))
    after = r.t > r.shifts[0].lock_s
    assert np.all(r["t_motor"][after] == 0.0)


def test_plant_is_the_same_kernel_as_simulate() -> None:
    params = Params()
    lead = 0.2
    r = simulate(Scenario(gears=(1, 2), motor_rpm=1500.0, lead_s=lead, params=params))
    plant = Plant(params, gear=1, motor_rpm=1500.0, motor_torque_nm=80.0)
    rows = np.zeros((len(r.channels), 1000))  # one row per channel
    plant.step(0.1, rec=rows)
    k = 999
    for i, name in enumerate(r.channels):
        if name in ("stage", "substate", "phase"):
            continue
        assert rows[i, k] == pytest.approx(r[name][k], rel=1e-12, abs=1e-12), name


def test_the_plant_driven_with_simulates_commands_repeats_its_shift() -> None:
    # The bench's Plant, given step by step the motor torque simulate()'s shift controller
    # set (its 100 us samples) and the valve at phases II and IV, goes through the same
    # stages at the same times and locks up within 1 ms: one model, not two.
    params = Params()
    r = simulate(Scenario(gears=(1, 2), motor_rpm=1500.0, restore=False, params=params))
    s = r.shifts[0]
    ph = {p.name: p for p in s.phases}
    dt = params.numerics.dt_s
    plant = Plant(params, gear=1, motor_rpm=1500.0, motor_torque_nm=80.0)
    released = neutral = fired = False
    lock_t, peak = None, 0.0
    while plant.t_s < s.lock_s + 0.2:
        now = plant.t_s
        i = int(np.searchsorted(r.t, now + 1e-12, side="right")) - 1
        plant.command(motor_torque_nm=float(r["t_motor"][max(i, 0)]))
        if not released and now >= ph["II"].start_s - 1e-12:
            plant.command(shift_force=-1.0)
            released = True
        if released and not neutral and plant.outputs().sleeve_travel_m <= 0.0:
            plant.command(shift_force=0.0, target_gear=2)
            neutral = True
        if neutral and not fired and now >= ph["IV"].start_s - 1e-12:
            plant.command(shift_force=1.0)
            fired = True
        out = plant.step(dt)
        if fired and lock_t is None and any(e.kind == "lock" for e in plant.events()):
            lock_t = plant.t_s
        if lock_t is not None:
            peak = max(peak, abs(out.halfshaft_torque_nm))
    t4 = ph["IV"].start_s
    stages = [e.value for e in plant.events() if e.kind == "stage" and e.t_s >= t4]
    assert stages == [e.value for e in r.events if e.kind == "stage" and e.t_s >= t4]
    assert lock_t is not None and abs(lock_t - s.lock_s) < 1e-3
    assert peak == pytest.approx(s.torque_peak_nm, rel=0.02)


def test_head_on_head_the_motor_turns_the_dog_gear_off_the_tooth() -> None:
    # A speed difference of 0.2 rpm leaves the prong sitting on the dog tooth (Fig. 9.3f).
    params = Params().replace(control={"dspeed_rpm": 0.2})
    r = simulate(Scenario(gears=(1, 2), motor_rpm=1500.0, params=params))
    nudges = [e for e in r.events if e.kind == "nudge"]
    assert nudges, [e.value for e in r.events if e.kind == "stage"]
    s = r.shifts[0]
    assert s.engaged
    assert s.engage_start_s < nudges[0].t_s < s.lock_s


def test_released_guide_ring_springs_back_to_centre() -> None:
    from sim import layout as L

    plant = Plant(Params(), gear=1, motor_rpm=1500.0, motor_torque_nm=0.0)

    def deflection() -> float:
        y, p = plant._y, plant._p  # the test reads the plant's state directly
        return float(y[L.TH_R] - y[L.TH_GIN] / p[L.G1])

    held = deflection()
    assert held > 5e-4  # engaged: the ring is held deflected by the prong
    plant.command(shift_force=-1)
    while plant.outputs().sleeve_travel_m > 0.0:
        plant.step(1e-3)
    assert plant.outputs().stage == 0
    samples = []
    for _ in range(200):
        plant.step(1e-4)
        samples.append(deflection())
    # Free of the prong, the ring oscillates about its centre on the preloaded springs.
    assert abs(float(np.mean(samples))) < 0.2 * held
    assert min(samples) < 0.0 < max(samples)


def test_plant_rejects_bad_commands() -> None:
    plant = Plant(Params(), gear=2)
    with pytest.raises(ValueError, match="shift_force"):
        plant.command(shift_force=2)
    with pytest.raises(ValueError, match="neutral"):
        plant.command(target_gear=3)
    with pytest.raises(ValueError, match="gears are 1, 2, 3"):
        Plant(Params(), gear=4)
    with pytest.raises(ValueError, match=r"gear = 3: the rig topology has gear 1 only$"):
        Plant(Params(), gear=3, topology="rig")


def test_plant_speed_mode_tracks_the_command() -> None:
    plant = Plant(Params(), gear=1, motor_rpm=1500.0)
    plant.command(motor_torque_nm=0.0, shift_force=-1)
    while plant.outputs().sleeve_travel_m > 0.0:
        plant.step(1e-3)
    plant.command(motor_speed_rpm=1200.0)
    for _ in range(500):
        out = plant.step(1e-3)
    assert out.motor_rad_s * 30 / np.pi == pytest.approx(1200.0, abs=2.0)


def test_plant_with_the_force_off_keeps_the_sleeve_behind_the_teeth() -> None:
    plant = Plant(Params(), gear=1, motor_rpm=1500.0)
    plant.command(motor_torque_nm=0.0, shift_force=-1)
    while plant.outputs().sleeve_travel_m > 0.0:
        plant.step(1e-3)
    plant.command(target_gear=2, motor_speed_rpm=1500.0 * 1.48 / 2.08)
    plant.step(0.2)
    plant.command(shift_force=1)
    plant.step(0.012)
    plant.command(shift_force=0)  # valve off while the sleeve moves
    xs = [plant.step(1e-3).sleeve_travel_m for _ in range(300)]
    assert max(xs) <= Params().synchronizer.x_max
    assert xs[-1] == pytest.approx(xs[-2], abs=1e-7)  # damped to rest
    plant.command(shift_force=1)
    for _ in range(1000):
        if plant.step(1e-3).locked:
            break
    assert plant.outputs().locked
    assert [e.kind for e in plant.events()].count("lock") == 1


def test_plant_step_must_be_whole_integrator_steps() -> None:
    plant = Plant(Params(), gear=1)
    with pytest.raises(ValueError, match="whole number"):
        plant.step(1e-5)
    with pytest.raises(ValueError, match="whole number"):
        plant.step(-1e-3)


def test_plant_valve_off_while_releasing_stops_the_sleeve_at_neutral() -> None:
    plant = Plant(Params(), gear=1, motor_rpm=1500.0)
    plant.command(motor_torque_nm=0.0, shift_force=-1)
    while plant.outputs().sleeve_travel_m > 1.5e-3:
        plant.step(1e-4)
    plant.command(shift_force=0)  # valve off while the sleeve still moves back
    for _ in range(200):
        out = plant.step(1e-3)
    assert out.sleeve_travel_m == 0.0
    assert out.stage == 0
    plant.command(target_gear=2)  # allowed: the sleeve is in neutral


def test_plant_refuses_a_record_buffer_of_another_layout() -> None:
    plant = Plant(Params(), gear=1, motor_rpm=1500.0)
    for bad in (np.zeros((1000, L.NCH)), np.zeros(L.NCH * 10), np.zeros((L.NCH - 1, 100))):
        with pytest.raises(ValueError, match="need"):
            plant.step(0.1, rec=bad)
    assert plant.t_s == 0.0  # refused before any step


def test_result_channels_hold_only_the_samples_recorded() -> None:
    rec = record_buffer(1000)
    rec[:, :10] = np.arange(10.0)
    ch = recorded_channels(rec, 10)
    assert all(v.shape == (10,) and v.flags.c_contiguous for v in ch.values())
    base = ch["t"].base
    assert base is not None and base.nbytes == L.NCH * 10 * 8  # not the 1000-sample buffer
    rec[:, :10] = -1.0
    assert ch["t"][3] == 3.0  # a copy, not a view of the buffer
