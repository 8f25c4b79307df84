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
