"""Simulated devices: the driver interfaces with the Plant as the hardware.

One ``SimHardware`` owns the Plant and advances it by exactly one bench tick per
``tick()`` (the bench's virtual clock calls it); the devices read what the tick left
behind and command the Plant before the next one. Deterministic for a seed: every
device draws its noise from its own child of one ``numpy.random.SeedSequence``, so the
order in which devices are read does not change another device's numbers.

The protocol emulators (sim/emulators/) put these same devices behind a wire.
"""

from __future__ import annotations

import math
import threading
from collections.abc import Callable

import numpy as np

from calibration.transfer import Calibration, LinearCalibration
from drivers.base import (
    ENCODER_CPR,
    Block,
    Encoder,
    IntArray,
    MotorSpeedController,
    MotorStatus,
    PneumaticValve,
    TorqueSensor,
    ValveState,
)
from sim.simulate import Plant, PlantOutputs, record_buffer

RPM = 30.0 / math.pi  # rad/s -> rpm

# Valve timing (rig facts: 20-100 ms from the command to the sleeve moving). See
# docs/drivers.md: 30 ms dead time (valve spool shift) then a 10 ms first-order rise of
# the cylinder force (chamber fill), so the sleeve starts moving about 35 ms after the
# command: the lower part of the range, for a short-lined cylinder at nominal pressure.
VALVE_DELAY_S = 0.030
VALVE_RISE_S = 0.010
TELEMETRY_NOISE_V = 0.002  # assumed: 2 mV rms on the receiver output (~0.05 Nm)
MAX_SPEED_RPM = 9000.0  # below the encoder's ~9375 rpm electrical limit


class SimHardware:
    """The Plant as the rig's hardware, advanced one bench tick at a time.

    Keeps a history of the per-tick outputs the sensors sample (times, sensor torque,
    encoder angle) so that a sensor read every few ticks still gets every sample.
    """

    def __init__(
        self,
        plant: Plant,
        *,
        tick_s: float = 1e-3,
        seed: int = 0,
        history_ticks: int = 8192,
    ) -> None:
        if not (tick_s > 0 and math.isfinite(tick_s)):
            raise ValueError(f"tick_s = {tick_s!r}: must be a positive number of seconds")
        self.plant = plant
        self.tick_s = float(tick_s)
        dt = plant.params.numerics.dt_s
        self._steps = round(tick_s / dt)
        if self._steps < 1 or abs(self._steps * dt - tick_s) > 1e-9 * tick_s:
            raise ValueError(
                f"tick_s = {tick_s!r}: must be a whole number of integrator steps ({dt:g} s)"
            )
        self._rec = record_buffer(0)
        self.tick_ns = round(tick_s * 1e9)
        self.seed = seed
        self._seeds = np.random.SeedSequence(seed)
        self.lock = threading.RLock()  # emulator threads command devices between ticks
        self.ticks = 0
        self.out: PlantOutputs = plant.outputs()
        self._inputs: list[Callable[[int], None]] = []
        self._before: list[Callable[[int], None]] = []
        self._after: list[Callable[[int], None]] = []
        self._cap = max(64, history_ticks)
        self._base = 0  # tick number of row 0 of the history
        self._n = 0
        self._t = np.zeros(self._cap, dtype=np.int64)
        self._torque = np.zeros(self._cap)
        self._angle = np.zeros(self._cap)
        self._record()

    @property
    def t_ns(self) -> int:
        """Hardware time: ticks so far times the tick (integer, no drift)."""
        return self.ticks * self.tick_ns

    def now_ns(self) -> int:
        """Hardware time as the drivers' time source."""
        return self.ticks * self.tick_ns

    def rng(self) -> np.random.Generator:
        """A generator of its own for one device (next child of the seed)."""
        return np.random.default_rng(self._seeds.spawn(1)[0])

    def take_inputs(self, fn: Callable[[int], None]) -> None:
        """Call fn(t_ns) first in each tick: emulators take in what the host has sent.

        Before the devices' before_tick hooks, so a command the host sent before a tick
        acts in that tick whether an emulator's thread took it in between ticks or the
        tick did. Otherwise the outcome would hang on thread timing (a drive ramping
        toward the new setpoint one tick early or late).
        """
        self._inputs.append(fn)

    def before_tick(self, fn: Callable[[int], None]) -> None:
        """Call fn(t_ns) before each step: devices put their commands on the Plant."""
        self._before.append(fn)

    def after_tick(self, fn: Callable[[int], None]) -> None:
        """Call fn(t_ns) after each step: emulators send what the tick produced."""
        self._after.append(fn)

    def tick(self) -> None:
        """Advance the Plant by exactly one tick."""
        with self.lock:
            tick_ns = self.tick_ns
            t = self.ticks * tick_ns
            for fn in self._inputs:
                fn(t)
            for fn in self._before:
                fn(t)
            # Plant.step without its per-call check of dt (checked once, in __init__).
            self.out = out = self.plant.advance_outputs(self._steps)
            self.ticks = ticks = self.ticks + 1
            t = ticks * tick_ns
            if self._n == self._cap:
                self._drop_half()
            i = self._n
            self._t[i] = t
            self._torque[i] = out.sensor_torque_nm
            self._angle[i] = out.encoder_angle_rad
            self._n = i + 1
            for fn in self._after:
                fn(t)

    def _drop_half(self) -> None:
        # Drop the older half; a sensor that lags further loses those ticks (a dropout).
        half = self._cap // 2
        for a in (self._t, self._torque, self._angle):
            a[: self._cap - half] = a[half:]
        self._base += half
        self._n -= half

    def _record(self) -> None:
        if self._n == self._cap:
            self._drop_half()
        i = self._n
        out = self.out
        self._t[i] = self.ticks * self.tick_ns
        self._torque[i] = out.sensor_torque_nm
        self._angle[i] = out.encoder_angle_rad
        self._n += 1

    def history(self, since_tick: int) -> slice:
        """History rows from since_tick (or the oldest held) to now."""
        return slice(max(since_tick, self._base) - self._base, self._n)

    @property
    def hist_t(self) -> IntArray:
        """Tick times of the history rows."""
        return self._t

    @property
    def hist_torque(self) -> np.ndarray:
        """Sensor-shaft torque of the history rows."""
        return self._torque

    @property
    def hist_angle(self) -> np.ndarray:
        """Encoder-shaft angle of the history rows."""
        return self._angle

    def row(self, tick: int) -> int:
        """History row of a tick (must be held)."""
        return tick - self._base


class SimMotorSpeedController(MotorSpeedController):
    """The Plant's own speed loop behind a drive with a setpoint ramp, enable and faults.

    Disabled is torque mode at 0 Nm (the motor coasts). A fault disables the drive and
    latches until reset_fault().
    """

    def __init__(
        self,
        hw: SimHardware,
        name: str = "motor",
        *,
        ramp_rpm_per_s: float = 2000.0,
        max_speed_rpm: float = MAX_SPEED_RPM,
    ) -> None:
        top = hw.plant.params.control.torque_limit_nm
        super().__init__(name, max_speed_rpm=max_speed_rpm, max_torque_nm=top)
        if not ramp_rpm_per_s > 0:
            raise ValueError(f"{name}: ramp_rpm_per_s = {ramp_rpm_per_s!r}: must be > 0")
        self._hw = hw
        self._step_rpm = ramp_rpm_per_s * hw.tick_s
        self._enabled = False
        self._fault_code = 0
        self._ramp_rpm = 0.0
        self._target_rpm = 0.0
        with hw.lock:
            hw.plant.command(motor_torque_nm=0.0)
        hw.before_tick(self._on_tick)

    def inject_fault(self, code: int = 0x2310) -> None:
        """Trip the drive (default code: CiA 402 continuous over-current)."""
        with self._hw.lock:
            self._fault_code = code or 0x1000
            self._enabled = False
            self._hw.plant.command(motor_torque_nm=0.0)

    def _on_tick(self, t_ns: int) -> None:
        if not self._enabled or self._ramp_rpm == self._target_rpm:
            return
        d = self._target_rpm - self._ramp_rpm
        self._ramp_rpm = (
            self._target_rpm
            if abs(d) <= self._step_rpm
            else (self._ramp_rpm + math.copysign(self._step_rpm, d))
        )
        self._hw.plant.command(motor_speed_rpm=self._ramp_rpm)

    def _enable(self) -> None:
        with self._hw.lock:
            if self._enabled:
                return
            self._ramp_rpm = self._hw.out.motor_rad_s * RPM  # bumpless: start where it is
            self._enabled = True
            self._hw.plant.command(motor_speed_rpm=self._ramp_rpm)

    def _disable(self) -> None:
        with self._hw.lock:
            self._enabled = False
            self._hw.plant.command(motor_torque_nm=0.0)

    def _set_speed(self, speed_rpm: float) -> None:
        self._target_rpm = speed_rpm

    def _set_torque_limit(self, torque_nm: float) -> None:
        with self._hw.lock:
            self._hw.plant.command(torque_limit_nm=torque_nm)

    def _read(self) -> MotorStatus:
        hw = self._hw
        out = hw.out
        enabled = self._enabled
        code = self._fault_code
        return MotorStatus(  # positional (t_ns, enabled, fault, fault_code, speed, torque)
            hw.ticks * hw.tick_ns,
            enabled,
            code != 0,
            code,
            out.motor_rad_s * RPM,
            out.motor_torque_nm if enabled else 0.0,
        )

    def _reset_fault(self) -> None:
        self._fault_code = 0


_FORCE = {ValveState.ENGAGE: 1.0, ValveState.RELEASE: -1.0, ValveState.VENT: 0.0}


def sensed_valve_state(force: float) -> ValveState | None:
    """The pressure switches' view of a force fraction; None while in between."""
    if force > 0.5:
        return ValveState.ENGAGE
    if force < -0.5:
        return ValveState.RELEASE
    if abs(force) < 0.05:
        return ValveState.VENT
    return None


class SimPneumaticValve(PneumaticValve):
    """Command -> dead time -> cylinder force rising (first order) to ±F_a or to 0.

    A stuck valve ignores commands: the force stays where it is.
    """

    def __init__(
        self,
        hw: SimHardware,
        name: str = "valve",
        *,
        delay_s: float = VALVE_DELAY_S,
        rise_s: float = VALVE_RISE_S,
    ) -> None:
        super().__init__(name)
        if not (delay_s >= 0 and rise_s > 0):
            raise ValueError(f"{name}: delay_s >= 0 and rise_s > 0 (got {delay_s!r}, {rise_s!r})")
        self._hw = hw
        self._delay_ns = round(delay_s * 1e9)
        self._decay = math.exp(-hw.tick_s / rise_s)
        self._force = hw.out.shift_force
        self._target = self._force
        self._pending: tuple[float, int] | None = None
        self.stuck = False
        s = sensed_valve_state(self._force)
        self._commanded = s if s is not None else ValveState.VENT
        hw.before_tick(self._on_tick)

    def _apply(self, state: ValveState) -> None:
        if self.stuck:
            return
        with self._hw.lock:
            self._pending = (_FORCE[state], self._hw.t_ns + self._delay_ns)

    def _on_tick(self, t_ns: int) -> None:
        if self._pending is not None and t_ns >= self._pending[1]:
            self._target = self._pending[0]
            self._pending = None
        if self._force == self._target:
            return
        f = self._target + (self._force - self._target) * self._decay
        if abs(f - self._target) < 0.01:
            f = self._target
        self._force = f
        self._hw.plant.command(shift_force=f)

    def _sensed(self) -> ValveState | None:
        return sensed_valve_state(self._hw.out.shift_force)


class SimEncoder(Encoder):
    """1024 ppr x4 quadrature counts of the Plant's encoder shaft, one sample per tick.

    inject_glitch(n) adds n spurious counts from the next sample on (a burst of noise
    pulses the counter took as edges).
    """

    def __init__(self, hw: SimHardware, name: str = "encoder", **kw: float) -> None:
        super().__init__(name, hw.now_ns, sample_period_s=hw.tick_s, **kw)  # type: ignore[arg-type]
        self._hw = hw
        self._next_tick = hw.ticks + 1
        self._offset = 0
        self._scale = ENCODER_CPR / (2.0 * math.pi)

    def inject_glitch(self, counts: int = 500) -> None:
        """Add counts spurious edges from the next sample on."""
        self._offset += int(counts)

    def _read_counts(self) -> tuple[IntArray, IntArray]:
        hw = self._hw
        rows = hw.history(self._next_tick)
        self._next_tick = hw.ticks + 1
        i = rows.start
        if rows.stop - i == 1:  # the every-tick case: one count, worked out as a Python float
            count = math.floor(hw.hist_angle.item(i) * self._scale) + self._offset
            return np.array([hw.hist_t.item(i)], dtype=np.int64), np.array([count], dtype=np.int64)
        t = hw.hist_t[rows].copy()
        c = np.floor(hw.hist_angle[rows] * self._scale).astype(np.int64)
        if self._offset:
            c += self._offset
        return t, c


class SimTorqueSensor(TorqueSensor):
    """Telemetry voltage from the Plant's sensor-shaft torque through the sensor's true transfer.

    10 kHz samples (by default), interpolated linearly within each tick, plus Gaussian
    noise. ``true_transfer`` is what the simulated strain gauge and telemetry really do
    (default: the calibration the driver applies, a perfectly calibrated sensor); give it
    apart from ``calibration`` to hide a gain and offset that a calibration must find.
    inject_dropout(duration_s) drops the samples of a stretch of time, as a telemetry link
    that loses its carrier. While a SimDeadWeightFixture is mounted the sensor samples the
    fixture's torque instead of the Plant's.
    """

    def __init__(
        self,
        hw: SimHardware,
        calibration: Calibration,
        name: str = "torque",
        *,
        sample_rate_hz: float = 10_000.0,
        noise_v: float = TELEMETRY_NOISE_V,
        stale_after_s: float = 0.01,
        offset_v: float = 0.0,
        true_transfer: Calibration | None = None,
    ) -> None:
        super().__init__(
            name, calibration, hw.now_ns, sample_rate_hz=sample_rate_hz, stale_after_s=stale_after_s
        )
        per_tick = hw.tick_s * sample_rate_hz
        if abs(per_tick - round(per_tick)) > 1e-9 or round(per_tick) < 1:
            raise ValueError(
                f"{name}: sample_rate_hz = {sample_rate_hz!r}: must give a whole number of "
                f"samples per {hw.tick_s:g} s tick"
            )
        self._hw = hw
        self._k = round(per_tick)
        self._frac = np.arange(1, self._k + 1) / self._k
        self._dt_ns = np.arange(1 - self._k, 1) * (hw.tick_ns // self._k)
        self._noise_v = noise_v
        self._rng = hw.rng()
        self._pool = np.zeros(0)
        self._pool_i = 0
        self._true_cal = true = true_transfer or calibration  # what the sensor really does
        # A straight line (the rig's stand-in and most real ones) maps the tick's two ends
        # to volts and interpolates there: the same line, two array operations fewer.
        self._line = (
            (1.0 / true.gain_nm_per_v, true.zero_v) if type(true) is LinearCalibration else None
        )
        self._fixture: SimDeadWeightFixture | None = None
        self._next_tick = hw.ticks + 1
        self._dropouts: list[tuple[int, int]] = []
        self.offset_v = offset_v  # a zero drift, for tests of out-of-range flags

    def _noise(self, n: int) -> np.ndarray:
        # Drawn in chunks: one call per tick for ten numbers costs more than the numbers.
        if self._pool_i + n > self._pool.shape[0]:
            self._pool = self._rng.normal(0.0, self._noise_v, max(4096, n))
            self._pool_i = 0
        i = self._pool_i
        self._pool_i = i + n
        return self._pool[i : i + n]

    def inject_dropout(self, duration_s: float) -> None:
        """Lose the telemetry from now for duration_s."""
        t0 = self._hw.t_ns
        self._dropouts.append((t0, t0 + round(duration_s * 1e9)))

    @property
    def true_transfer(self) -> Calibration:
        """What the simulated gauge and telemetry really do (hidden from the driver)."""
        return self._true_cal

    def mount(self, fixture: SimDeadWeightFixture | None) -> None:
        """Sample the fixture's shaft torque from now on (None: the Plant's again)."""
        self._fixture = fixture

    def _shaft_torque(self, rows: slice) -> np.ndarray:
        fx = self._fixture
        if fx is None:
            return self._hw.hist_torque[rows]
        return fx.torque_at(self._hw.hist_t[rows])

    def sample_voltage(self) -> Block:
        """The receiver output since the last call (what an ADC would see)."""
        hw = self._hw
        rows = hw.history(self._next_tick)
        self._next_tick = hw.ticks + 1
        i = rows.start
        if rows.stop - i == 1 and i > 0 and self._fixture is None:
            # The every-tick case: one new row after the previous one, in Python floats.
            hist = hw._torque  # hist_torque and hist_t, without the properties' calls
            p0 = hist.item(i - 1)
            t = self._dt_ns + hw._t.item(i)
            line = self._line
            if self.offset_v or self._dropouts or line is None:
                return self._finish(t, p0 + (hist.item(i) - p0) * self._frac)
            per_nm, zero = line
            v = (hist.item(i) - p0) * per_nm * self._frac
            v += p0 * per_nm + zero
            if self._noise_v:
                k = self._k
                j = self._pool_i
                if j + k > self._pool.shape[0]:
                    v += self._noise(k)
                else:
                    self._pool_i = j + k
                    v += self._pool[j : j + k]
            return Block.of(t, v)  # t and v both of the tick's k samples
        cur = self._shaft_torque(rows)
        n = cur.shape[0]
        if n == 0:
            return Block.empty()
        r0 = rows.start - 1
        prev = (
            self._shaft_torque(slice(r0, r0 + n))
            if r0 >= 0
            else np.concatenate(([cur[0]], cur[:-1]))
        )
        if n == 1:  # one row, with fewer array operations
            p0 = float(prev[0])
            torque = p0 + (float(cur[0]) - p0) * self._frac
            t = self._dt_ns + int(hw.hist_t[rows.start])
        else:
            torque = (prev[:, None] + (cur - prev)[:, None] * self._frac).ravel()
            t = (hw.hist_t[rows][:, None] + self._dt_ns).ravel()
        return self._finish(t, torque)

    def _finish(self, t: IntArray, torque: np.ndarray) -> Block:
        """Voltages of the sampled torques: transfer, noise, drift, dropouts."""
        hw = self._hw
        v = self._true_cal.voltage_v(torque)
        if self._noise_v:
            v += self._noise(v.shape[0])
        if self.offset_v:
            v = v + self.offset_v
        if self._dropouts:
            keep = np.ones(t.shape[0], dtype=bool)
            for a, b in self._dropouts:
                keep &= (t < a) | (t >= b)
            t, v = t[keep], v[keep]
            self._dropouts = [(a, b) for a, b in self._dropouts if b > hw.t_ns]
        return Block(t, v)

    _read_voltage = sample_voltage  # the driver's every-tick call, without a frame between


# Assumed (the thesis states none): a hung mass and the bar ring after each change of load
# at about 2 Hz, decaying with 0.25 s; enough to exercise the settle detection.
FIXTURE_RING_HZ = 2.0
FIXTURE_RING_TAU_S = 0.25
STANDARD_BAR_M = 0.79  # the thesis's calibration bar (ch. 7.2.1)
THESIS_G_MPS2 = 9.8


class SimDeadWeightFixture:
    """The dead-weight calibration fixture on the simulated rig (thesis ch. 7.2.1).

    The output shaft is clamped and a bar of length L is fixed to the sensor shaft; a mass
    m hung at its end, the bar at angle theta from level, puts T = m g L cos(theta) on the
    shaft. The empty bar and hanger are the zero point (tared), so with nothing hung T = 0.

    The Plant has neither a clamp on the output shaft nor a static load input on the sensor
    shaft, and the fixture exists only while the rig is being calibrated; rather than give
    the physics kernel inputs for it, the mounted fixture replaces the shaft torque the
    torque sensor samples (``SimTorqueSensor.mount``). Everything after the shaft is the
    sensor's own: its hidden true transfer, its noise, its dropouts, and on the emulated rig
    the I/O unit and the real driver. After each change of load the torque rings at
    ``ring_hz``, decaying with ``ring_tau_s``, from the old torque to the new one.
    """

    def __init__(
        self,
        sensor: SimTorqueSensor,
        *,
        ring_hz: float = FIXTURE_RING_HZ,
        ring_tau_s: float = FIXTURE_RING_TAU_S,
    ) -> None:
        if not (ring_hz > 0 and ring_tau_s > 0):
            raise ValueError(f"ring_hz, ring_tau_s = {ring_hz!r}, {ring_tau_s!r}: must be > 0")
        self._sensor = sensor
        self._hw = sensor._hw
        self._w = 2.0 * math.pi * ring_hz
        self._tau_ns = ring_tau_s * 1e9
        # One entry per change of load: (time, torque before, torque after).
        self._t_ns = np.array([self._hw.t_ns], dtype=np.int64)
        self._before = np.zeros(1)
        self._after = np.zeros(1)
        sensor.mount(self)

    @property
    def torque_nm(self) -> float:
        """The static torque of the load on the bar now (without the ringing)."""
        return float(self._after[-1])

    def load(
        self,
        mass_kg: float,
        bar_m: float = STANDARD_BAR_M,
        angle_rad: float = 0.0,
        g_mps2: float = THESIS_G_MPS2,
    ) -> float:
        """Hang mass_kg at the end of the bar (replacing what hung there); return the torque."""
        if not (math.isfinite(mass_kg) and mass_kg >= 0):
            raise ValueError(f"mass_kg = {mass_kg!r}: must be finite and >= 0")
        if not (math.isfinite(bar_m) and bar_m > 0):
            raise ValueError(f"bar_m = {bar_m!r}: must be > 0")
        if not abs(angle_rad) < math.pi / 2:
            raise ValueError(f"angle_rad = {angle_rad!r}: must be within (-pi/2, pi/2)")
        if not (math.isfinite(g_mps2) and g_mps2 > 0):
            raise ValueError(f"g_mps2 = {g_mps2!r}: must be > 0")
        torque = mass_kg * g_mps2 * bar_m * math.cos(angle_rad)  # ch. 7.2.1
        self._change(torque)
        return torque

    def unload(self) -> None:
        """Take the mass off: the tared bar carries no torque."""
        self._change(0.0)

    def dismount(self) -> None:
        """Take the fixture off: the sensor samples the Plant's shaft again."""
        self._sensor.mount(None)

    def _change(self, torque_nm: float) -> None:
        with self._hw.lock:
            t = self._hw.t_ns
            now = float(self.torque_at(np.array([t], dtype=np.int64))[0])
            if t == self._t_ns[-1]:  # two changes in one tick: the later one stands
                self._after[-1] = torque_nm
                return
            self._t_ns = np.append(self._t_ns, t)
            self._before = np.append(self._before, now)
            self._after = np.append(self._after, torque_nm)

    def torque_at(self, t_ns: IntArray) -> np.ndarray:
        """Shaft torque at each time: the load then, ringing from the previous one."""
        t = np.asarray(t_ns, dtype=np.int64)
        i = np.searchsorted(self._t_ns, t, side="right") - 1
        i = np.maximum(i, 0)
        age = (t - self._t_ns[i]).astype(np.float64)
        ring = np.exp(-age / self._tau_ns) * np.cos(self._w * age * 1e-9)
        return self._after[i] + (self._before[i] - self._after[i]) * ring
