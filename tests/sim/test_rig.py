"""The rig topology of ch. 7.2: brake, couplings, spin-down, the bench's engagement."""

from __future__ import annotations

import math
from itertools import pairwise

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from sim import ParameterError, Params, Plant, Scenario, simulate
from sim import layout as L
from sim.powertrain import brake_torque

RPM = math.pi / 30.0


def _rig_p(params: Params | None = None) -> np.ndarray:
    return L.pack(params or Params(), "rig", "unilateral")


def test_brake_torque_is_near_zero_at_standstill_and_rises_with_speed_and_current() -> None:
    p = _rig_p()
    assert abs(brake_torque(0.0, p)) < 1e-12
    speeds = np.array([10.0, 100.0, 300.0, 600.0, 1000.0]) * RPM
    torques = [brake_torque(w, p) for w in speeds]
    assert all(b > a for a, b in pairwise(torques))
    assert brake_torque(10.0 * RPM, p) < 0.02 * brake_torque(1000.0 * RPM, p)
    current = Params().rig.brake_field_current_a
    hot = _rig_p(Params().replace(rig={"brake_field_current_a": 2.0 * current}))
    w = 500.0 * RPM
    drag = p[L.BRK_C] * w
    assert brake_torque(w, hot) - drag == pytest.approx(4.0 * (brake_torque(w, p) - drag))


@pytest.mark.parametrize("rpm", [200.0, 500.0, 1500.0])
def test_steady_state_sensor_torque_is_the_brake_torque(rpm: float) -> None:
    plant = Plant(gear=1, motor_rpm=rpm, topology="rig", synchronizer="unilateral")
    for _ in range(10):
        out = plant.step(0.05)
    p = _rig_p()
    assert out.motor_rad_s == pytest.approx(rpm * RPM, rel=1e-3)
    assert out.encoder_rad_s == pytest.approx(rpm * RPM, rel=1e-3)
    assert out.sensor_torque_nm == pytest.approx(brake_torque(rpm * RPM, p), rel=0.01, abs=0.01)


def test_coupling_resonance_matches_the_two_inertia_closed_form() -> None:
    # Stiffen everything downstream of the first coupling: motor against the rest.
    prm = Params().replace(rig={"k_sensor": 1e6, "k_coupling_out": 1e6})
    plant = Plant(prm, gear=1, motor_rpm=300.0, topology="rig", synchronizer="unilateral")
    p = plant._p
    plant.command(motor_torque_nm=5.0)  # a torque step excites the coupling mode
    rec = np.zeros((L.NCH, 4000))
    k = plant.advance(round(0.3 / p[L.DT]), rec, 0)
    t = rec[0, :k]
    twist = rec[1, :k] - rec[2, :k]  # motor minus input-shaft speed
    twist = twist - np.convolve(twist, np.ones(201) / 201, mode="same")  # drop the drift
    m = (t > 0.03) & (t < 0.27)
    s = np.signbit(twist[m])
    crossings = t[m][1:][s[1:] != s[:-1]]
    f_model = 0.5 * (len(crossings) - 1) / (crossings[-1] - crossings[0])
    j_down = p[L.J_GIN] + p[L.J_S] + p[L.J_R] + p[L.J_DOUT] + p[L.J_H]
    f_closed = math.sqrt(p[L.K1] * (1.0 / p[L.J_M] + 1.0 / j_down)) / (2.0 * math.pi)
    assert f_model == pytest.approx(f_closed, rel=0.02)


def test_free_spin_down_follows_the_brake_and_drag() -> None:
    prm = Params().replace(rig={"brake_field_current_a": 0.5})  # a loaded brake: ~2.5 Nm
    plant = Plant(prm, gear=1, motor_rpm=500.0, topology="rig", synchronizer="unilateral")
    p = plant._p
    plant.command(motor_torque_nm=0.0)  # drive disabled: the chain coasts down
    speeds = [plant.step(0.5).encoder_rad_s for _ in range(4)]
    j_tot = p[L.J_M] + p[L.J_GIN] + p[L.J_S] + p[L.J_R] + p[L.J_DOUT] + p[L.J_H]

    def rhs(_t: float, w: np.ndarray) -> list[float]:
        return [-(brake_torque(w[0], p) + p[L.CM] * w[0]) / j_tot]

    ref = solve_ivp(rhs, (0.0, 2.0), [500.0 * RPM], t_eval=[0.5, 1.0, 1.5, 2.0], rtol=1e-9)
    assert speeds[-1] < 0.9 * 500.0 * RPM  # it does slow down
    np.testing.assert_allclose(speeds, ref.y[0], rtol=0.005)


def test_rig_engagement_reports_the_sensor_torque_and_the_difference_at_firing() -> None:
    prm = Params().replace(control={"dspeed_rpm": 35.0})
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", motor_rpm=500.0, params=prm))
    s = res.shifts[0]
    assert s.engaged, s.failure
    assert s.torque_channel == "t_sensor"
    # The drive holds the difference before the valve fires (within 0.5 rpm for settle_s),
    # not the first pass of its speed loop's overshoot.
    assert s.dspeed_rpm == pytest.approx(35.0, abs=0.5)
    fire = next(e.t_s for e in res.events if e.kind == "step" and e.value == "fire")
    assert s.engage_start_s == fire
    t = res.t
    window = (t >= s.engage_start_s) & (t <= s.lock_s + 0.2)
    assert s.torque_peak_nm == pytest.approx(np.max(np.abs(res["t_sensor"][window])))
    assert math.isnan(s.max_jerk_mps3)  # no vehicle on the rig
    # The rig's channels under the rig's names; nothing the rig has not got.
    assert set(res.channels) == {name for name, _, _ in L.RIG_CHANNELS}
    assert not {"t_halfshaft", "t_outshaft", "w_hub", "jerk", "v_vehicle", "w_dog2"} & set(
        res.channels
    )


@pytest.mark.parametrize("synchronizer", ["unilateral", "bilateral"])
@pytest.mark.parametrize("dspeed", [10.0, 55.0])
def test_rig_fires_at_the_speed_difference_it_set(synchronizer: str, dspeed: float) -> None:
    prm = Params().replace(control={"dspeed_rpm": dspeed})
    res = simulate(Scenario(topology="rig", synchronizer=synchronizer, motor_rpm=500.0, params=prm))
    s = res.shifts[0]
    assert s.engaged, s.failure
    assert s.dspeed_rpm == pytest.approx(dspeed, abs=0.5)


def test_rig_scenario_rejects_a_gear_path() -> None:
    with pytest.raises(ParameterError, match="one gear"):
        Scenario(topology="rig", gears=(1, 2))
    with pytest.raises(ParameterError, match="topology"):
        Scenario(topology="dyno")
    with pytest.raises(ValueError, match="gear 1 only"):
        Plant(gear=2, topology="rig")


def test_a_drive_that_cannot_hold_the_difference_does_not_fire() -> None:
    # As the bench's set_dspeed step: the valve is not fired, and the result says why.
    prm = Params().replace(control={"dspeed_rpm": 35.0}, rig={"motor_kp": 0.05, "motor_ki": 0.0})
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", params=prm))
    s = res.shifts[0]
    assert not s.engaged
    assert "not held within 0.5 rpm" in s.failure and "not fired" in s.failure
    assert not any(e.kind == "step" and e.value == "fire" for e in res.events)
    assert np.all(res["x_sleeve"][res.t > s.start_s + 0.2] < 1e-4)  # never left neutral


def test_a_rig_run_capped_before_firing_says_so() -> None:
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", max_duration_s=0.3))
    s = res.shifts[0]
    assert not s.engaged
    assert s.failure == "the run ended (max_duration_s) before the valve fired"


def test_the_motor_torque_limit_binds_the_vehicle_demand_torque_only() -> None:
    low = Params().replace(control={"torque_limit_nm": 50.0})  # a valid parameter set
    with pytest.raises(ParameterError, match=r"demand_torque_nm = 80\.0: must not exceed"):
        Scenario(gears=(1, 2), params=low)
    Scenario(gears=(1, 2), params=low.replace(control={"demand_torque_nm": 40.0}))
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", params=low))
    assert res.shifts[0].engaged  # the rig has no demand torque
