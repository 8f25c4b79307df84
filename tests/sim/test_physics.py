"""Physics checks on the powertrain: energy, steady state, step-size convergence, jerk."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from sim import Params, Plant, Scenario, simulate
from sim import layout as L


def _energy(plant: Plant) -> float:
    y, p = plant._y, plant._p  # the test reads the plant's state directly
    ke = 0.5 * (
        p[L.J_M] * y[L.W_M] ** 2
        + p[L.J_GIN] * y[L.W_GIN] ** 2
        + p[L.J_S] * y[L.W_S] ** 2
        + p[L.J_DOUT] * y[L.W_DOUT] ** 2
        + p[L.J_H] * y[L.W_H] ** 2
        + p[L.J_V] * y[L.W_V] ** 2
        + p[L.J_R] * sum(y[L.W_R + j] ** 2 for j in range(3))
    )
    pe = 0.5 * (
        p[L.K1] * (y[L.TH_M] - y[L.TH_GIN]) ** 2
        + p[L.K2] * (y[L.TH_S] - p[L.GD] * y[L.TH_DOUT]) ** 2
        + p[L.K3] * (y[L.TH_DOUT] - y[L.TH_H]) ** 2
        + p[L.K4] * (y[L.TH_H] - y[L.TH_V]) ** 2
    )
    for j in range(3):
        delta = y[L.TH_R + j] - y[L.TH_GIN] / p[L.G1 + j]
        pe += 0.5 * p[L.KRG1 + j] * delta**2
    return float(ke + pe)


def test_free_driveline_with_dampers_only_loses_energy() -> None:
    params = Params().replace(
        road={"f_r": 0.0, "c_d": 0.0}, synchronizer={"precompression_rad": 0.0}
    )
    # Twisted by 80 Nm, then the torque is removed: the driveline rings down.
    plant = Plant(params, gear=2, motor_rpm=1500.0, motor_torque_nm=80.0)
    plant.command(motor_torque_nm=0.0)
    energies = [_energy(plant)]
    for _ in range(400):
        plant.step(1e-3)
        energies.append(_energy(plant))
    e = np.array(energies)
    assert np.all(np.diff(e) <= 1e-9 * e[0]), np.max(np.diff(e))
    assert e[-1] < e[0]


def test_steady_state_halfshaft_torque_is_motor_torque_times_ratios_less_losses() -> None:
    tm, rpm, gear = 60.0, 2000.0, 2
    base = Params().replace(synchronizer={"precompression_rad": 0.0})
    pt, rd = base.powertrain, base.road
    gam = pt.gear_ratios[gear - 1]
    w_m = rpm * math.pi / 30
    w_v = w_m / gam / pt.final_ratio
    v = w_v * pt.r_w
    losses = pt.c_m * w_m * gam * pt.final_ratio + pt.c_t * w_v
    expected = tm * gam * pt.final_ratio - losses
    # Choose the road grade that holds the vehicle at constant speed.
    drag = 0.5 * rd.c_d * rd.a_f * rd.rho_air * v * v
    mg = pt.m_v * rd.g
    sin_phi = (expected / pt.r_w - rd.f_r * mg - drag) / mg
    params = base.replace(road={"incline_deg": math.degrees(math.asin(sin_phi))})
    plant = Plant(params, gear=gear, motor_rpm=rpm, motor_torque_nm=tm)
    for _ in range(1000):
        out = plant.step(1e-3)
    # Tight enough that each modelled loss counts: c_t alone is 0.12 % of the torque here,
    # c_m 0.5 % (the model meets it to ~1e-12 after 1 s).
    assert out.halfshaft_torque_nm == pytest.approx(expected, rel=1e-5)
    assert out.motor_rad_s == pytest.approx(w_m, rel=1e-5)


@pytest.mark.parametrize(
    ("gears", "k_rg"),
    [(g, k) for g in ((2, 1), (1, 2), (2, 3)) for k in (1500.0, 2000.0, 2500.0, 3000.0, 3500.0)],
)
def test_halving_the_step_changes_peak_below_1pct_and_time_below_1ms(
    gears: tuple[int, int], k_rg: float
) -> None:
    # The Table 9.3 cases: 1500 rpm, 10 rpm, torque zero after engagement.
    res = []
    for dt in (2e-5, 1e-5):
        params = Params().replace(synchronizer={"k_rg": [k_rg] * 3}, numerics={"dt_s": dt})
        r = simulate(Scenario(gears=gears, motor_rpm=1500.0, restore=False, params=params))
        assert r.shifts[0].engaged
        res.append(r.shifts[0])
    assert abs(res[0].torque_peak_nm - res[1].torque_peak_nm) < 0.01 * res[1].torque_peak_nm
    assert abs(res[0].engaging_time_s - res[1].engaging_time_s) < 1e-3


def test_released_driveline_in_neutral_only_loses_energy() -> None:
    params = Params().replace(
        road={"f_r": 0.0, "c_d": 0.0}, synchronizer={"precompression_rad": 0.0}
    )
    plant = Plant(params, gear=1, motor_rpm=1500.0, motor_torque_nm=0.0)
    plant.command(shift_force=-1)
    while plant.outputs().sleeve_travel_m > 0.0:
        plant.step(1e-3)
    plant.command(shift_force=0)
    # In neutral: the ring springs back and rings, nothing touches, dampers only.
    e = [_energy(plant)]
    for _ in range(300):
        plant.step(1e-3)
        e.append(_energy(plant))
    d = np.diff(np.array(e))
    assert np.all(d <= 1e-9 * e[0]), np.max(d)


def _dissipation_w(plant: Plant) -> float:
    """Power of every damper of eqs. 4.1-4.4 and of the ring springs (eq. 9.6), in W."""
    y, p = plant._y, plant._p
    power = (
        p[L.CM] * y[L.W_M] ** 2
        + p[L.C1] * (y[L.W_M] - y[L.W_GIN]) ** 2
        + p[L.C2] * (y[L.W_S] - p[L.GD] * y[L.W_DOUT]) ** 2
        + p[L.C3] * (y[L.W_DOUT] - y[L.W_H]) ** 2
        + p[L.C4] * (y[L.W_H] - y[L.W_V]) ** 2
        + p[L.CT] * y[L.W_DOUT] ** 2
    )
    for j in range(3):
        power += p[L.CRG] * (y[L.W_R + j] - y[L.W_GIN] / p[L.G1 + j]) ** 2
    return float(power)


def test_released_driveline_loses_exactly_what_its_dampers_dissipate() -> None:
    # In neutral, no contact and no road load: E(t0) - E(t1) = integral of the damper
    # power. Stricter than 'only loses': a damper missing from the model, or one of the
    # wrong sign masked by the others, breaks the balance.
    params = Params().replace(
        road={"f_r": 0.0, "c_d": 0.0}, synchronizer={"precompression_rad": 0.0}
    )
    # Twisted under 80 Nm, the torque cut and the sleeve pulled out: every shaft rings
    # (over the 0.2 s the tyre damper takes 1.7 J, the half shafts 0.08 J, the output shaft
    # 0.015 J, the rings 0.14 J, of 8.5 J; c_m and c_t the rest). The balance closes to
    # 1.4e-4 (the fixed step's own energy error grows with the ringing), so the test sees
    # each of those terms, down to the output shaft's 1.8e-3, but not c_1's 2e-5.
    plant = Plant(params, gear=1, motor_rpm=1500.0, motor_torque_nm=80.0)
    plant.command(motor_torque_nm=0.0, shift_force=-1)
    while plant.outputs().sleeve_travel_m > 0.0:
        plant.step(1e-3)
    plant.command(shift_force=0)
    dt = params.numerics.dt_s
    e0, lost, p0 = _energy(plant), 0.0, _dissipation_w(plant)
    for _ in range(10000):  # 0.2 s, step by step: the ring's ringing is fast
        plant.step(dt)
        p1 = _dissipation_w(plant)
        lost += 0.5 * (p0 + p1) * dt
        p0 = p1
    assert lost > 1.0  # joules: the motor's and the shafts' dampers do work
    assert e0 - _energy(plant) == pytest.approx(lost, rel=4e-4)


def _free_travel_m(t: np.ndarray, f_n: float, c: float, m: float) -> np.ndarray:
    """x(t) of m x'' = F_a - c x' from rest at x = 0 (eq. 9.4)."""
    tau = m / c
    return (f_n / c) * (t - tau * (1.0 - np.exp(-t / tau)))


@pytest.mark.parametrize(("gears", "dspeed_rpm"), [((2, 1), 10.0), ((2, 1), 30.0), ((1, 2), 10.0)])
def test_sleeve_free_flight_in_stage_1_matches_eq_9_4(
    gears: tuple[int, int], dspeed_rpm: float
) -> None:
    # Nothing touches the prong short of x_1: the sleeve's travel from neutral is the
    # closed form of eq. 9.4 (F_a = 38 N, m_s = 0.8054 kg, c_a = 85 N s/m: x_1 at 19.4 ms).
    params = Params().replace(control={"dspeed_rpm": dspeed_rpm})
    sy, m_s = params.synchronizer, params.powertrain.m_s
    r = simulate(Scenario(gears=gears, motor_rpm=1500.0, restore=False, params=params))
    t0 = r.shifts[0].engage_start_s
    t_stage2 = next(
        e.t_s for e in r.events if e.kind == "stage" and e.t_s > t0 and e.value[0] == "2"
    )
    tt = np.linspace(0.0, 0.2, 200001)
    t_x1 = float(tt[np.searchsorted(_free_travel_m(tt, sy.f_a, sy.c_a, m_s), sy.x_1)])
    assert t_stage2 - t0 == pytest.approx(t_x1, abs=1e-4)
    m = (r.t > t0) & (r.t < t_stage2)
    x_closed = _free_travel_m(r.t[m] - t0, sy.f_a, sy.c_a, m_s)
    assert np.max(np.abs(r["x_sleeve"][m] - x_closed)) < 2e-5


def test_is_cached_asks_the_index_numba_will_load(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # What decides the "compiling" notice: not any kernel in the shared cache folder (other
    # installs' kernels live there too), but this install's index, fresh for its source.
    import pickle

    import numba

    from sim.kernel import run
    from sim.simulate import is_cached, warm_up

    warm_up()  # compiled or loaded: numba has written this install's index
    assert is_cached()
    index = run._cache._cache_file
    monkeypatch.setattr(index, "_index_path", str(tmp_path / "none.nbi"))
    assert not is_cached()  # no index for this install's path
    stale = tmp_path / "stale.nbi"
    with open(stale, "wb") as f:  # numba's layout: its version, then (stamp, overloads)
        pickle.dump(numba.__version__, f)
        f.write(pickle.dumps((b"another source", {"key": "overload"})))
    monkeypatch.setattr(index, "_index_path", str(stale))
    assert not is_cached()  # an index of another (or touched) source file


def test_jerk_of_a_fast_halfshaft_torque_step_is_the_closed_form() -> None:
    # Eq. 4.34 from eq. 4.4 differentiated: with the vehicle at rest and the tyre untwisted,
    # a half-shaft torque dT that the hub has not followed yet accelerates the hub by
    # dT / J_h, and the tyre damper passes c_4 of that on: j = r_w c_4 dT / (J_v J_h).
    from sim.powertrain import jerk

    p = L.pack(Params())
    y = np.zeros(L.NX)
    dt = 20.0  # Nm
    y[L.TH_DOUT] = dt / p[L.K3]
    expected = p[L.RW] * p[L.C4] * dt / (p[L.J_V] * p[L.J_H])
    assert jerk(y, p) == pytest.approx(expected, rel=1e-9)
    assert expected == pytest.approx(0.1694 * dt, rel=1e-3)  # Table 10.1's values


def test_jerk_is_the_rate_of_change_of_the_vehicle_acceleration() -> None:
    # At 20 m/s with the tyre and half shaft twisted and the hub accelerating, every term
    # counts (tyre spring, tyre damper, the road load's rise with speed): jerk() is
    # r_w d(w_v')/dt along the state's own motion, eq. 4.4's acceleration differenced.
    from sim.powertrain import jerk, road_load, t_halfshaft, t_tire

    p = L.pack(Params())
    y = np.zeros(L.NX)
    w = 20.0 / p[L.RW]
    y[L.W_V], y[L.W_H], y[L.W_DOUT] = w, w + 0.3, w + 0.5
    y[L.TH_H] = 150.0 / p[L.K4]  # the tyre carries 150 Nm
    y[L.TH_DOUT] = y[L.TH_H] + 400.0 / p[L.K3]  # the half shaft 400 Nm

    def accel(z: np.ndarray) -> float:  # eq. 4.4
        return float((t_tire(z, p) - road_load(z[L.W_V], p)) / p[L.J_V])

    rate = np.zeros(L.NX)
    rate[L.TH_H], rate[L.TH_V] = y[L.W_H], y[L.W_V]
    rate[L.W_H] = (t_halfshaft(y, p) - t_tire(y, p)) / p[L.J_H]  # eq. 4.3
    rate[L.W_V] = accel(y)
    h = 1e-6
    differenced = p[L.RW] * (accel(y + h * rate) - accel(y - h * rate)) / (2 * h)
    # The drag term is 5e-5 of it here: the tolerance is well inside that.
    assert jerk(y, p) == pytest.approx(differenced, rel=1e-6)


def test_jerk_channel_is_the_second_derivative_of_the_vehicle_speed() -> None:
    # The analytic jerk (not differenced) against the recorded vehicle speed differenced
    # twice, over the whole Fig. 9.5 upshift: the two agree where the speed is smooth.
    res = simulate(Scenario(gears=(1, 2), motor_rpm=1800.0))
    t, v, j = res.channels["t"], res.channels["v_vehicle"], res.channels["jerk"]
    differenced = np.gradient(np.gradient(v, t), t)
    scale = float(np.max(np.abs(j)))
    assert scale > 1.0
    assert np.percentile(np.abs(differenced - j), 99) < 0.005 * scale
    assert np.max(np.abs(differenced - j)) < 0.02 * scale
    assert float(np.max(np.abs(differenced))) == pytest.approx(scale, rel=0.02)
