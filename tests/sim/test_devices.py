"""One behavioural suite for the devices, run against the `sim` and `emulated` rigs."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest

from bench import rig as rigmod
from calibration.transfer import LinearCalibration
from drivers.base import ENCODER_CPR, ValveState
from drivers.errors import DriveFault
from drivers.iounit.unit import ANALOG_DRIVE_FAULT_INPUT, AnalogMotorController
from sim.devices import (
    SimDeadWeightFixture,
    SimEncoder,
    SimMotorSpeedController,
    SimPneumaticValve,
    SimTorqueSensor,
)


def _load(name: str) -> rigmod.Rig:
    """A shipped rig, or "emulated-analog": the emulated rig with the thesis rig's analog
    drive (DAC 0, DO 2/3, DI 2 of the I/O unit) in place of the CiA 402 one."""
    if name != "emulated-analog":
        return rigmod.load(name)
    text, source = rigmod.resolve("emulated")
    text = text.replace('transport = "canopen"', 'transport = "analog"')
    return rigmod.build(rigmod.parse(text, source))


@pytest.fixture(params=["sim", "emulated"])
def rig(request: pytest.FixtureRequest) -> Iterator[rigmod.Rig]:
    r = _load(request.param)
    try:
        yield r
    finally:
        r.close()


@pytest.fixture(params=["sim", "emulated", "emulated-analog"])
def motor_rig(request: pytest.FixtureRequest) -> Iterator[rigmod.Rig]:
    """The rigs of ``rig`` and the analog motor transport: for the motor's tests."""
    r = _load(request.param)
    try:
        yield r
    finally:
        r.close()


def run(r: rigmod.Rig, seconds: float) -> None:
    t = r.clock.now_ns()
    for _ in range(round(seconds * 1e9 / r.clock.tick_ns)):
        t += r.clock.tick_ns
        r.clock.wait_until(t)
        r.service()


def test_motor_ramps_to_speed_and_back(motor_rig: rigmod.Rig) -> None:
    rig = motor_rig
    rig.valve.release()  # sleeve to neutral: the motor spins the input shaft only
    run(rig, 0.15)
    s0 = rig.motor.read().speed_rpm
    rig.motor.enable()
    rig.motor.set_speed_rpm(s0 + 400)
    run(rig, 0.1)  # 2000 rpm/s ramp: 200 rpm after 0.1 s
    mid = rig.motor.read().speed_rpm
    assert s0 + 120 < mid < s0 + 280
    run(rig, 0.3)
    assert rig.motor.read().speed_rpm == pytest.approx(s0 + 400, abs=15)
    rig.motor.disable()
    assert not rig.motor.read().enabled


def test_valve_acts_after_its_delay(rig: rigmod.Rig) -> None:
    rig.valve.release()
    run(rig, 0.02)  # inside the 30 ms dead time: still engaged
    assert rig.valve.sensed() == ValveState.ENGAGE
    run(rig, 0.05)
    assert rig.valve.sensed() == ValveState.RELEASE
    assert rig.valve.commanded == ValveState.RELEASE


def test_encoder_speed_matches_the_shaft(rig: rigmod.Rig) -> None:
    rig.valve.engage()  # in gear: the output side, where the encoder sits, turns too
    rig.motor.enable()
    rig.motor.set_speed_rpm(600.0)
    run(rig, 0.5)  # 2000 rpm/s: at speed after 0.3 s
    rig.encoder.read()  # the spin-up's counts
    values = []
    for _ in range(30):
        run(rig, 0.001)
        values.append(rig.encoder.read().values)
    assert rig.hardware is not None
    # Over a pseudo-terminal the last tick's frame may still be in flight (bounded wait).
    deadline = time.monotonic() + 2.0
    while rig.encoder.health().last_t_ns != rig.hardware.t_ns and time.monotonic() < deadline:
        time.sleep(0.002)
        rig.service()
        values.append(rig.encoder.read().values)
    counts = np.concatenate(values)
    assert len(counts) >= 30 and np.all(counts == np.round(counts))
    assert (np.diff(counts) > 0).all()  # every sample a step on, none lost or repeated
    out = rig.hardware.out
    shaft_rpm = out.encoder_rad_s * 30 / np.pi
    assert shaft_rpm > 300.0  # the shaft turns: the counts have something to show
    assert rig.encoder.counts == math.floor(out.encoder_angle_rad * (ENCODER_CPR / (2 * math.pi)))
    assert rig.encoder.speed_rpm == pytest.approx(shaft_rpm, abs=5)
    assert rig.encoder.health().ok


def test_torque_blocks_at_10_khz_through_calibration(rig: rigmod.Rig) -> None:
    rig.torque_sensor.read()
    run(rig, 0.01)
    b = rig.torque_sensor.read()  # all of it: the emulated unit's frames are in at once
    assert len(b) == 100
    assert np.all(np.diff(b.t_ns) == 100_000)
    assert rig.hardware is not None
    assert np.mean(b.torque_nm) == pytest.approx(rig.hardware.out.sensor_torque_nm, abs=1.0)
    assert rig.torque_sensor.health().ok


def test_stale_when_not_read_and_clock_moves(rig: rigmod.Rig) -> None:
    run(rig, 0.005)
    rig.torque_sensor.read()
    assert not rig.torque_sensor.health().stale
    rig.clock.wait_until(rig.clock.now_ns() + 20_000_000)  # no service: no new data read
    assert rig.torque_sensor.health().stale


def test_drive_fault_latches_until_reset(motor_rig: rigmod.Rig) -> None:
    rig = motor_rig
    sim_motor = rig.sim_devices["motor"]  # the drive behind the driver (itself, for sim)
    assert isinstance(sim_motor, SimMotorSpeedController)
    m = rig.motor
    m.enable()
    run(rig, 0.002)
    sim_motor.inject_fault(0x2310)
    run(rig, 0.002)
    st = m.read()
    # An analog drive gives no code: its fault relay on the I/O unit's DI 2 says it.
    code = ANALOG_DRIVE_FAULT_INPUT if isinstance(m, AnalogMotorController) else 0x2310
    assert st.fault and not st.enabled and st.fault_code == code
    with pytest.raises(DriveFault):
        m.enable()
    m.reset_fault()
    assert not m.read().fault
    m.enable()
    run(rig, 0.002)
    assert m.read().enabled


def test_telemetry_dropout_counts_and_goes_stale(rig: rigmod.Rig) -> None:
    sensor = rig.sim_devices["torque_sensor"]  # behind the I/O unit on the emulated rig
    assert isinstance(sensor, SimTorqueSensor)
    ts = rig.torque_sensor
    run(rig, 0.005)
    ts.read()
    sensor.inject_dropout(0.0503)  # ends within a tick: the block after it is cut short
    run(rig, 0.02)
    assert len(ts.read()) == 0
    assert ts.health().stale
    run(rig, 0.04)
    b = ts.read()
    h = ts.health()
    assert h.dropout_count == 1 and not h.stale
    assert rig.hardware is not None and b.t_ns[-1] == rig.hardware.t_ns
    assert (np.diff(b.t_ns) == 100_000).all()  # 10 kHz on, the short block too


def _mean_voltage(r: rigmod.Rig, seconds: float) -> float:
    """Mean raw voltage through the driver over the last `seconds` (read every tick)."""
    r.torque_sensor.read()
    vs = []
    for _ in range(round(seconds * 1e9 / r.clock.tick_ns)):
        run(r, 0.001)
        vs.append(r.torque_sensor.read().voltage.values)
    return float(np.mean(np.concatenate(vs)))


def test_dead_weight_fixture_loads_the_sensor_through_its_true_transfer(rig: rigmod.Rig) -> None:
    sensor = rig.sim_devices["torque_sensor"]  # behind the I/O unit on the emulated rig
    assert isinstance(sensor, SimTorqueSensor)
    true = sensor.true_transfer
    fixture = SimDeadWeightFixture(sensor)
    run(rig, 0.05)
    assert _mean_voltage(rig, 0.1) == pytest.approx(float(true.voltage_v(np.array(0.0))), abs=1e-3)
    torque = fixture.load(2.0, bar_m=0.79, angle_rad=np.radians(30), g_mps2=9.81)
    assert torque == pytest.approx(2.0 * 9.81 * 0.79 * np.cos(np.radians(30)))  # m g L cos(theta)
    run(rig, 2.5)  # the bar rings down (0.25 s)
    assert _mean_voltage(rig, 0.5) == pytest.approx(
        float(true.voltage_v(np.array(torque))), abs=1e-3
    )
    fixture.unload()
    run(rig, 2.5)
    assert _mean_voltage(rig, 0.5) == pytest.approx(float(true.voltage_v(np.array(0.0))), abs=1e-3)


def test_dead_weight_fixture_rings_then_dismounts(simrig: rigmod.Rig) -> None:
    sensor = simrig.sim_devices["torque_sensor"]
    assert isinstance(sensor, SimTorqueSensor)
    fixture = SimDeadWeightFixture(sensor)
    run(simrig, 0.01)
    sensor.read()
    t = fixture.load(5.0)
    assert fixture.torque_nm == pytest.approx(5.0 * 9.8 * 0.79)
    run(simrig, 3.0)
    v = sensor.read().voltage.values
    torque = simrig.torque_sensor.calibration.torque_nm(v)
    assert torque[0] == pytest.approx(0.0, abs=0.5)  # continuous: the load takes time
    assert torque.max() > 1.2 * t  # the hanger overshoots, then rings down
    assert torque[-100:].mean() == pytest.approx(t, abs=0.05)
    fixture.dismount()
    run(simrig, 0.01)
    b = sensor.read()
    assert simrig.hardware is not None
    assert np.mean(b.torque_nm) == pytest.approx(simrig.hardware.out.sensor_torque_nm, abs=0.5)
    for bad in (
        {"mass_kg": -1.0},
        {"mass_kg": 1.0, "bar_m": 0.0},
        {"mass_kg": 1.0, "angle_rad": 2.0},
    ):
        with pytest.raises(ValueError, match=next(iter(bad.keys() - {"mass_kg"}), "mass_kg")):
            fixture.load(**bad)


# --- simulated-only: faults and determinism ---------------------------------------------


@pytest.fixture
def simrig() -> Iterator[rigmod.Rig]:
    r = rigmod.load("sim")
    yield r
    r.close()


def test_deterministic_for_a_seed() -> None:
    out = []
    for _ in range(2):
        with rigmod.load("sim") as r:
            run(r, 0.01)
            out.append(r.torque_sensor.read().voltage.values.copy())
    assert np.array_equal(out[0], out[1])


class _LineAsCurve:
    """A straight line behind the general Calibration protocol (not a LinearCalibration)."""

    def __init__(self, line: LinearCalibration) -> None:
        self._line = line
        self.id, self.valid_range_v = line.id, line.valid_range_v

    def torque_nm(self, voltage_v: np.ndarray) -> np.ndarray:
        return self._line.torque_nm(voltage_v)

    def voltage_v(self, torque_nm: np.ndarray) -> np.ndarray:
        return self._line.voltage_v(torque_nm)


def test_a_straight_true_transfer_samples_as_the_general_path_does() -> None:
    # The every-tick path maps a line's two tick ends to volts and interpolates there;
    # any other transfer interpolates the torque first. For a line the two must agree.
    line = LinearCalibration(24.7, 2.013)
    with rigmod.load("sim") as r:
        hw = r.hardware
        assert hw is not None
        fast = SimTorqueSensor(hw, line, noise_v=0.0)
        general = SimTorqueSensor(hw, line, noise_v=0.0, true_transfer=_LineAsCurve(line))
        assert fast._line is not None and general._line is None
        r.motor.enable()
        r.motor.set_speed_rpm(300.0)  # the sensor shaft twists: the torque changes each tick
        volts = []
        for _ in range(300):
            hw.tick()
            a, b = fast.sample_voltage(), general.sample_voltage()
            assert np.array_equal(a.t_ns, b.t_ns)
            np.testing.assert_allclose(a.values, b.values, rtol=0, atol=1e-12)
            volts.append(a.values)
        assert np.ptp(np.concatenate(volts)) > 0.01  # it did see the torque move


def test_out_of_range_is_flagged_not_extrapolated(simrig: rigmod.Rig) -> None:
    ts = simrig.torque_sensor
    assert isinstance(ts, SimTorqueSensor)
    ts.offset_v = 20.0  # beyond the calibration's 0-10 V
    run(simrig, 0.002)
    b = ts.read()
    assert not b.in_range.any() and np.isnan(b.torque_nm).all()
    assert ts.health().out_of_range and not ts.health().ok


def test_encoder_glitch_is_counted(simrig: rigmod.Rig) -> None:
    enc = simrig.encoder
    assert isinstance(enc, SimEncoder)
    run(simrig, 0.003)
    enc.read()
    enc.inject_glitch(5000)
    run(simrig, 0.002)
    enc.read()
    assert enc.health().glitch_count == 1


def test_stuck_valve_does_not_move(simrig: rigmod.Rig) -> None:
    v = simrig.valve
    assert isinstance(v, SimPneumaticValve)
    v.stuck = True
    v.release()
    run(simrig, 0.2)
    assert v.sensed() == ValveState.ENGAGE


def test_the_every_tick_entry_point_steps_as_the_dispatcher_does(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # Plant.advance_outputs calls the kernel through numba's compiled entry point, or
    # through run() itself when numba offers none: both paths give the same trajectory.
    import importlib
    import pickle

    from sim.simulate import Plant, PlantOutputs

    simulate = importlib.import_module("sim.simulate")  # the package's simulate() shadows it

    def trajectory(plant: Plant) -> list[PlantOutputs]:
        plant.command(motor_speed_rpm=530.0, shift_force=1.0)
        return [plant.advance_outputs(50) for _ in range(300)]

    kw = {"topology": "rig", "synchronizer": "unilateral", "motor_rpm": 500.0}
    direct = Plant(**kw)
    first = trajectory(direct)
    assert direct._fixed_run is not None and direct._fixed_run is not simulate.run
    monkeypatch.setattr(simulate, "_entry_point", lambda _args: simulate.run)
    monkeypatch.setattr(simulate, "_ENTRY_POINTS", {})  # not the one the first plant found
    via_dispatcher = Plant(**kw)
    assert trajectory(via_dispatcher) == first
    assert via_dispatcher._fixed_run is simulate.run
    copy = pickle.loads(pickle.dumps(direct))
    assert copy._fixed_run is None  # found anew after a pickle
    assert trajectory(copy) == trajectory(direct)  # the copy steps on as the original does


def test_advance_checks_its_buffer_and_counts_on_every_call() -> None:
    # The compiled entry point found for the first buffer skips numba's type checks, so
    # advance() makes them itself, every call: a buffer made read-only or retyped in
    # place, or a fractional count, is refused and nothing is written.
    from sim.simulate import Plant, record_buffer

    plant = Plant(topology="rig", synchronizer="unilateral", motor_rpm=500.0)
    rec = record_buffer(200)
    assert plant.advance(50, rec, 0) == 10  # one sample per 5 steps of 20 us
    t_before = plant.t_s
    frozen = rec.copy()
    rec.flags.writeable = False
    with pytest.raises(ValueError, match="read-only"):
        plant.advance(50, rec, 10)
    rec.flags.writeable = True
    as_int = rec.view(np.int64)
    with pytest.raises(ValueError, match="dtype int64"):
        plant.advance(50, as_int, 10)
    for n_steps, k_rec in ((50, 1.5), (2.0, 10), (-1, 0), (True, 10)):
        with pytest.raises(ValueError, match="whole number"):
            plant.advance(n_steps, rec, k_rec)  # type: ignore[arg-type]
    assert np.array_equal(rec, frozen, equal_nan=True) and plant.t_s == t_before
    assert plant.advance(np.int64(50), rec, np.int64(10)) == 20  # numpy integers are whole
