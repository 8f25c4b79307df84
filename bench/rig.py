"""Rig composition: a rig file (TOML) -> the four devices, the clock and what backs them.

Each device names its backend, from one registry (``BACKENDS``): ``sim`` (simulated
devices on the shared Plant), ``emulated`` (the real drivers over a pseudo-terminal to
the I/O-unit emulator and, for a ``canopen`` motor, over a python-can virtual bus to the
CiA 402 drive emulator, all on the same Plant) or ``hardware`` (real ports). Errors name
the file and the key. See docs/rig-files.md.
"""

from __future__ import annotations

import itertools
import os
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

import can
from pydantic import (
    Field,
    field_validator,
    model_validator,
)

from bench.clock import Clock, VirtualClock, WallClock
from bench.tomlfile import FileModel, FromList, parse_model, read_text
from calibration.file import (
    DEFAULT_MAX_AGE_DAYS,
    CalibrationFile,
    CalibrationFileError,
    age_warning,
    load_calibration,
)
from calibration.transfer import Calibration, LinearCalibration
from drivers.base import Encoder, MotorSpeedController, PneumaticValve, TorqueSensor
from drivers.cia402 import Cia402Motor
from drivers.iounit.unit import (
    AnalogMotorController,
    IoEncoder,
    IoTorqueSensor,
    IoUnit,
    IoValve,
)
from sim.devices import (
    MAX_SPEED_RPM,
    TELEMETRY_NOISE_V,
    VALVE_DELAY_S,
    VALVE_RISE_S,
    SimEncoder,
    SimHardware,
    SimMotorSpeedController,
    SimPneumaticValve,
    SimTorqueSensor,
)
from sim.emulators.cia402 import Cia402Emulator
from sim.emulators.iounit import IoUnitEmulator
from sim.params import load_params
from sim.simulate import Plant

SHIPPED = ("sim", "emulated")
_LOCKSTEP_WAIT_S = 0.25
BackendName = Literal["sim", "emulated", "hardware"]


class RigFileError(ValueError):
    """A rig file that cannot be used; the message names the file and the key."""


class RigSection(FileModel):
    name: str = "rig"
    tick_s: Annotated[float, Field(gt=0, le=0.1)] = 1e-3
    seed: Annotated[int, Field(ge=0)] = 0
    pace: bool = False  # virtual clock held to real time (reports deadline misses)
    # The sequencer's loop watchdog (wall-clock stall that trips the run); None: by the
    # clock, 0.5 s on the wall clock or paced, 5 s on unpaced virtual time.
    loop_watchdog_s: Annotated[float, Field(gt=0, le=60)] | None = None


class PlantSection(FileModel):
    topology: Literal["vehicle", "rig"] = "vehicle"
    synchronizer: Literal["bilateral", "unilateral"] = "bilateral"
    params: str | None = None  # parameter file, relative to the rig file
    gear: Annotated[int, Field(ge=1, le=3)] = 1
    motor_rpm: Annotated[float, Field(ge=-MAX_SPEED_RPM, le=MAX_SPEED_RPM)] = 1500.0
    # Where the prong meets the ring teeth at each firing: the parameters' ring_phase_rad,
    # or drawn over one tooth pitch from the rig's seed, as on the real rig.
    alignment: Literal["fixed", "random"] = "fixed"


Finite = Annotated[float, Field(allow_inf_nan=False)]
_STAND_IN = LinearCalibration()  # Table 7.1 read as a line: the stand-in and the sim's truth


class CalibrationSection(FileModel):
    file: str | None = None  # calibration file (calibrate fit/live), relative to the rig file
    # The linear stand-in the driver applies when no file is given.
    gain_nm_per_v: Finite = _STAND_IN.gain_nm_per_v
    zero_v: Finite = _STAND_IN.zero_v
    range_v: Annotated[tuple[Finite, Finite], FromList] = _STAND_IN.range_v
    max_age_days: Annotated[float, Field(gt=0, allow_inf_nan=False)] = DEFAULT_MAX_AGE_DAYS
    # What the simulated gauge and telemetry really do (sim and emulated torque sensors
    # only), apart from what the driver applies, so a calibration has something to find.
    sim_true_gain_nm_per_v: Finite = _STAND_IN.gain_nm_per_v
    sim_true_zero_v: Finite = _STAND_IN.zero_v

    @field_validator("gain_nm_per_v", "sim_true_gain_nm_per_v")
    @classmethod
    def _nonzero(cls, v: float) -> float:
        if v == 0.0:
            raise ValueError("must be a non-zero number of Nm/V")
        return v

    @model_validator(mode="after")
    def _file_or_line(self) -> CalibrationSection:
        both = sorted({"gain_nm_per_v", "zero_v", "range_v"} & self.model_fields_set)
        if self.file is not None and both:
            raise ValueError(
                f"file and {', '.join(both)}: give a calibration file or the linear "
                "stand-in's numbers, not both (the file has its own curve and range)"
            )
        return self


class IoUnitSection(FileModel):
    port: str | None = None  # required when a device is on hardware
    baudrate: Annotated[int, Field(gt=0)] = 2_000_000
    timeout_s: Annotated[float, Field(gt=0, le=10)] = 0.25
    watchdog_s: Annotated[float, Field(ge=0.001, le=60)] = 0.25  # HEARTBEAT: whole ms, never 0


class MotorSection(FileModel):
    backend: BackendName
    transport: Literal["canopen", "analog"] = "analog"
    ramp_rpm_per_s: Annotated[float, Field(gt=0)] = 2000.0
    max_speed_rpm: Annotated[float, Field(gt=0, le=9375)] = (
        MAX_SPEED_RPM  # encoder electrical limit
    )
    rpm_per_v: Annotated[float, Field(gt=0)] = 1000.0
    nm_per_v: Annotated[float, Field(gt=0)] = 10.0
    node_id: Annotated[int, Field(ge=1, le=127)] = 1
    can_interface: str | None = None  # hardware: "socketcan" unless set; emulated: "virtual"
    can_channel: str | None = None  # emulated: a fresh virtual channel per rig unless set
    bitrate: Literal[10_000, 20_000, 50_000, 125_000, 250_000, 500_000, 800_000, 1_000_000] = (
        500_000
    )
    can_timeout_s: Annotated[float, Field(gt=0, le=10)] = 0.25  # SDO replies, state changes
    can_stale_after_s: Annotated[float, Field(gt=0, le=10)] = 0.05  # no TPDO2 this long
    # The drive quick-stops the motor when the host's heartbeat is this late (0x1016,
    # 0x6007 = 3); 0: not configured, for a drive without a heartbeat consumer.
    can_heartbeat_timeout_s: Annotated[float, Field(ge=0, le=65.535)] = 0.25

    @field_validator("can_heartbeat_timeout_s")
    @classmethod
    def _heartbeat_off_or_real(cls, v: float) -> float:
        if 0 < v < 0.01:
            raise ValueError(f"{v:g} s: 0 (off) or at least 0.01 s (ms on the wire)")
        return v

    @field_validator("can_interface")
    @classmethod
    def _known_interface(cls, v: str | None) -> str | None:
        if v is not None and v not in can.VALID_INTERFACES:
            raise ValueError(
                f"unknown python-can interface {v!r}; known: "
                + ", ".join(sorted(can.VALID_INTERFACES))
            )
        return v


class ValveSection(FileModel):
    backend: BackendName
    delay_s: Annotated[float, Field(ge=0, le=1)] = VALVE_DELAY_S
    rise_s: Annotated[float, Field(gt=0, le=1)] = VALVE_RISE_S


class EncoderSection(FileModel):
    backend: BackendName
    channel: Annotated[int, Field(ge=0, le=7)] = 0
    speed_window_s: Annotated[float, Field(gt=0, le=1)] = 0.01


class TorqueSection(FileModel):
    backend: BackendName
    channel: Annotated[int, Field(ge=0, le=7)] = 0
    sample_rate_hz: Annotated[float, Field(gt=0, le=100_000)] = 10_000.0
    noise_v: Annotated[float, Field(ge=0, le=1)] = TELEMETRY_NOISE_V
    stale_after_s: Annotated[float, Field(gt=0, le=10)] = 0.01


class RigConfig(FileModel):
    rig: RigSection = RigSection()
    plant: PlantSection = PlantSection()
    calibration: CalibrationSection = CalibrationSection()
    io_unit: IoUnitSection = IoUnitSection()
    motor: MotorSection
    valve: ValveSection
    encoder: EncoderSection
    torque_sensor: TorqueSection

    @model_validator(mode="after")
    def _consistent(self) -> RigConfig:
        kinds = {self.motor.backend, self.valve.backend, self.encoder.backend}
        kinds.add(self.torque_sensor.backend)
        if "hardware" in kinds and kinds != {"hardware"}:
            raise ValueError(
                "backend: 'hardware' cannot be mixed with 'sim'/'emulated' (one clock, one "
                "physical world)"
            )
        io_hw = [
            d
            for d in ("valve", "encoder", "torque_sensor")
            if getattr(self, d).backend == "hardware"
        ]
        if self.motor.backend == "hardware" and self.motor.transport == "analog":
            io_hw.append("motor")
        if io_hw and not self.io_unit.port:
            raise ValueError(f"io_unit.port: required by the hardware {', '.join(io_hw)}")
        m = self.motor
        if m.transport == "canopen":
            if m.backend == "hardware" and not m.can_channel:
                raise ValueError("motor.can_channel: required by the hardware canopen motor")
            if m.backend == "emulated" and m.can_interface not in (None, "virtual"):
                raise ValueError(
                    f"motor.can_interface: {m.can_interface!r}: the emulated drive is on "
                    "python-can's 'virtual' interface"
                )
        return self


@dataclass
class Rig:
    """The composed rig: four devices, the clock, and whatever backs them (to close)."""

    name: str
    source: str
    config: RigConfig
    clock: Clock
    motor: MotorSpeedController
    valve: PneumaticValve
    encoder: Encoder
    torque_sensor: TorqueSensor
    backends: dict[str, str]
    hardware: SimHardware | None = None
    io_unit: IoUnit | None = None
    sim_devices: dict[str, Any] = field(default_factory=dict)  # what the emulators front
    _closers: list[Callable[[], None]] = field(default_factory=list)
    _services: list[Callable[[], None]] = field(default_factory=list)

    def calibration_warning(self) -> str | None:
        """Return the age warning of the torque sensor's calibration file, if it is too old."""
        cal = self.torque_sensor.calibration
        if isinstance(cal, CalibrationFile):
            return age_warning(cal, self.config.calibration.max_age_days)
        return None

    def service(self) -> None:
        """Keep the links alive (I/O-unit heartbeat, CAN input); call once per tick."""
        if self.io_unit is not None:
            self.io_unit.service()
            if self.hardware is not None:
                self._lockstep(self.io_unit, self.hardware)
        for fn in self._services:
            fn()

    @staticmethod
    def _lockstep(unit: IoUnit, hw: SimHardware) -> None:
        """Emulated rig: wait (bounded, wall time) for the tick's frames over the pty.

        The virtual clock runs many times faster than real time, so a few milliseconds of
        pseudo-terminal latency on a busy machine would look like tens of milliseconds of
        stale telemetry in bench time. On the emulated rig the host therefore waits for
        the unit's sample of the tick it is at, as real hardware would have delivered it
        within the tick; a frame that never comes still shows as stale data.
        """
        deadline = time.monotonic() + _LOCKSTEP_WAIT_S
        target = hw.t_ns - hw.tick_ns  # the sample the unit sent after the last tick
        while unit.last_counter_ns < target and time.monotonic() < deadline:
            time.sleep(0.0002)
            unit.service()

    def close(self) -> None:
        """Close drivers, emulators and ports, last opened first."""
        while self._closers:
            fn = self._closers.pop()
            try:
                fn()
            except Exception:  # closing the rest matters more
                pass

    def __enter__(self) -> Rig:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# --- the registry ----------------------------------------------------------------------


@dataclass
class _Ctx:
    cfg: RigConfig
    base: Path
    closers: list[Callable[[], None]]
    hw: SimHardware | None = None
    cal: Calibration | None = None
    sim_true: Calibration | None = None  # the simulated sensor's hidden transfer
    sim_dev: dict[str, Any] = field(default_factory=dict)
    emulator: IoUnitEmulator | None = None
    unit: IoUnit | None = None
    now_ns: Callable[[], int] | None = None
    services: list[Callable[[], None]] = field(default_factory=list)


class Backend:
    """Makes each device for one backend name."""

    def motor(self, ctx: _Ctx) -> MotorSpeedController:
        raise NotImplementedError

    def valve(self, ctx: _Ctx) -> PneumaticValve:
        raise NotImplementedError

    def encoder(self, ctx: _Ctx) -> Encoder:
        raise NotImplementedError

    def torque_sensor(self, ctx: _Ctx) -> TorqueSensor:
        raise NotImplementedError


def _sim_devices(ctx: _Ctx) -> dict[str, Any]:
    """The simulated devices on the Plant (made once; the emulators sit in front of them)."""
    if not ctx.sim_dev:
        hw, cfg = ctx.hw, ctx.cfg
        assert hw is not None and ctx.cal is not None
        ctx.sim_dev = {
            "motor": SimMotorSpeedController(
                hw, ramp_rpm_per_s=cfg.motor.ramp_rpm_per_s, max_speed_rpm=cfg.motor.max_speed_rpm
            ),
            "valve": SimPneumaticValve(hw, delay_s=cfg.valve.delay_s, rise_s=cfg.valve.rise_s),
            "encoder": SimEncoder(hw, speed_window_s=cfg.encoder.speed_window_s),
            "torque_sensor": SimTorqueSensor(
                hw,
                ctx.cal,
                true_transfer=ctx.sim_true,
                sample_rate_hz=cfg.torque_sensor.sample_rate_hz,
                noise_v=cfg.torque_sensor.noise_v,
                stale_after_s=cfg.torque_sensor.stale_after_s,
            ),
        }
    return ctx.sim_dev


class SimBackend(Backend):
    def motor(self, ctx: _Ctx) -> MotorSpeedController:
        return _sim_devices(ctx)["motor"]

    def valve(self, ctx: _Ctx) -> PneumaticValve:
        return _sim_devices(ctx)["valve"]

    def encoder(self, ctx: _Ctx) -> Encoder:
        return _sim_devices(ctx)["encoder"]

    def torque_sensor(self, ctx: _Ctx) -> TorqueSensor:
        return _sim_devices(ctx)["torque_sensor"]


class _IoBackend(Backend):
    def _unit(self, ctx: _Ctx) -> IoUnit:
        raise NotImplementedError

    def motor(self, ctx: _Ctx) -> MotorSpeedController:
        m = ctx.cfg.motor
        if m.transport == "canopen":
            return self._can_motor(ctx)
        return AnalogMotorController(
            self._unit(ctx),
            rpm_per_v=m.rpm_per_v,
            nm_per_v=m.nm_per_v,
            max_speed_rpm=m.max_speed_rpm,
            max_torque_nm=ctx.hw.plant.params.control.torque_limit_nm if ctx.hw else 100.0,
        )

    def valve(self, ctx: _Ctx) -> PneumaticValve:
        return IoValve(self._unit(ctx))

    def _can_motor(self, ctx: _Ctx) -> MotorSpeedController:
        raise NotImplementedError

    def _connect_can(
        self, ctx: _Ctx, interface: str, channel: str, max_torque_nm: float | None
    ) -> Cia402Motor:
        m = ctx.cfg.motor
        assert ctx.now_ns is not None
        drv = Cia402Motor(
            ctx.now_ns,
            node_id=m.node_id,
            interface=interface,
            channel=channel,
            bitrate=m.bitrate,
            max_speed_rpm=m.max_speed_rpm,
            max_torque_nm=max_torque_nm,
            timeout_s=m.can_timeout_s,
            stale_after_s=m.can_stale_after_s,
            heartbeat_timeout_s=m.can_heartbeat_timeout_s,
            # The I/O unit (made after the motor, for the valve) keeps its heartbeat while
            # the drive is waited for: a slow state change must not trip its watchdog.
            idle=lambda: ctx.unit.keep_alive() if ctx.unit is not None else None,
        )
        ctx.closers.append(drv.close)
        drv.connect()
        ctx.services.append(drv.service)
        return drv

    def encoder(self, ctx: _Ctx) -> Encoder:
        e = ctx.cfg.encoder
        assert ctx.now_ns is not None
        return IoEncoder(
            self._unit(ctx), ctx.now_ns, channel=e.channel, speed_window_s=e.speed_window_s
        )

    def torque_sensor(self, ctx: _Ctx) -> TorqueSensor:
        t = ctx.cfg.torque_sensor
        assert ctx.now_ns is not None and ctx.cal is not None
        return IoTorqueSensor(
            self._unit(ctx),
            ctx.cal,
            ctx.now_ns,
            channel=t.channel,
            sample_rate_hz=t.sample_rate_hz,
            stale_after_s=t.stale_after_s,
        )

    def _open(self, ctx: _Ctx, port: str) -> IoUnit:
        io = ctx.cfg.io_unit
        assert ctx.now_ns is not None
        unit = IoUnit(
            port, ctx.now_ns, baudrate=io.baudrate, timeout_s=io.timeout_s, watchdog_s=io.watchdog_s
        )
        ctx.closers.append(unit.close)
        unit.connect()
        return unit


class EmulatedBackend(_IoBackend):
    def _unit(self, ctx: _Ctx) -> IoUnit:
        if ctx.unit is None:
            dev = _sim_devices(ctx)
            assert ctx.hw is not None
            m = ctx.cfg.motor
            ctx.emulator = IoUnitEmulator(
                ctx.hw,
                torque=dev["torque_sensor"],
                encoder=dev["encoder"],
                valve=dev["valve"],
                motor=dev["motor"] if m.backend == "emulated" and m.transport == "analog" else None,
                rpm_per_v=m.rpm_per_v,
                nm_per_v=m.nm_per_v,
            )
            ctx.closers.append(ctx.emulator.close)
            ctx.unit = self._open(ctx, ctx.emulator.port)
        return ctx.unit

    def _can_motor(self, ctx: _Ctx) -> MotorSpeedController:
        m, sim_motor = ctx.cfg.motor, _sim_devices(ctx)["motor"]
        assert ctx.hw is not None
        channel = m.can_channel or f"harpoon-{ctx.cfg.rig.name}-{os.getpid()}-{next(_CHANNELS)}"
        emu = Cia402Emulator(ctx.hw, sim_motor, channel=channel, node_id=m.node_id)
        ctx.closers.append(emu.close)
        return self._connect_can(ctx, "virtual", channel, sim_motor.max_torque_nm)


class HardwareBackend(_IoBackend):
    def _unit(self, ctx: _Ctx) -> IoUnit:
        if ctx.unit is None:
            assert ctx.cfg.io_unit.port is not None
            ctx.unit = self._open(ctx, ctx.cfg.io_unit.port)
        return ctx.unit

    def _can_motor(self, ctx: _Ctx) -> MotorSpeedController:
        m = ctx.cfg.motor
        assert m.can_channel is not None
        return self._connect_can(ctx, m.can_interface or "socketcan", m.can_channel, None)


_CHANNELS = itertools.count(1)  # virtual CAN channels: one per emulated rig in a process


BACKENDS: dict[str, Backend] = {
    "sim": SimBackend(),
    "emulated": EmulatedBackend(),
    "hardware": HardwareBackend(),
}


# --- loading ---------------------------------------------------------------------------


def resolve(rig: str | Path) -> tuple[str, str]:
    """(text, source name) of a rig file path or a shipped rig name."""
    return read_text(rig, package="bench.rigs", shipped=SHIPPED, kind="rig", error=RigFileError)


def parse(text: str, source: str) -> RigConfig:
    """Validate a rig file's text; RigFileError names the source and the key."""
    return parse_model(text, source, RigConfig, RigFileError)[0]


def load(rig: str | Path) -> Rig:
    """Read, validate and compose a rig (file path or shipped name)."""
    text, source = resolve(rig)
    cfg = parse(text, source)
    base = Path(source).parent if not source.startswith("<") else Path.cwd()
    return build(cfg, source, base)


def build(cfg: RigConfig, source: str = "<config>", base: Path | None = None) -> Rig:
    """Compose the devices a validated config names."""
    closers: list[Callable[[], None]] = []
    ctx = _Ctx(cfg, base or Path.cwd(), closers)
    ctx.cal, ctx.sim_true = _calibrations(cfg.calibration, source, ctx.base)
    hw_only = cfg.motor.backend == "hardware"
    clock: Clock
    if hw_only:
        wall = WallClock(cfg.rig.tick_s)
        clock, ctx.now_ns = wall, wall.now_ns
    else:
        ctx.hw = _make_hardware(cfg, source, ctx.base)
        clock, ctx.now_ns = VirtualClock(ctx.hw, pace=cfg.rig.pace), ctx.hw.now_ns
    devices: dict[str, Any] = {}
    try:
        for dev in ("motor", "valve", "encoder", "torque_sensor"):
            backend = BACKENDS[getattr(cfg, dev).backend]
            try:
                devices[dev] = getattr(backend, dev)(ctx)
            except ValueError as e:  # a value the device refuses with this rig's tick
                raise RigFileError(f"{source}: {e}") from e
    except BaseException:
        for fn in reversed(closers):
            fn()
        raise
    for d in devices.values():
        closers.append(d.close)
    return Rig(
        name=cfg.rig.name,
        source=source,
        config=cfg,
        clock=clock,
        backends={d: getattr(cfg, d).backend for d in devices},
        hardware=ctx.hw,
        io_unit=ctx.unit,
        _closers=closers,
        _services=ctx.services,
        sim_devices=ctx.sim_dev,
        **devices,
    )


def _calibrations(
    c: CalibrationSection, source: str, base: Path
) -> tuple[Calibration, Calibration]:
    """The calibration the driver applies and the simulated sensor's true transfer."""
    # The validators have checked the numbers; the range means nothing to the truth.
    true = LinearCalibration(c.sim_true_gain_nm_per_v, c.sim_true_zero_v)
    if c.file is None:
        try:
            return LinearCalibration(c.gain_nm_per_v, c.zero_v, c.range_v), true
        except ValueError as e:
            raise RigFileError(f"{source}: calibration: {e}") from e
    try:
        return load_calibration(base / c.file), true
    except CalibrationFileError as e:
        raise RigFileError(f"{source}: calibration.file: {e}") from None


def _make_hardware(cfg: RigConfig, source: str, base: Path) -> SimHardware:
    pl = cfg.plant
    params = None
    if pl.params is not None:
        path = (base / pl.params).resolve()
        try:
            params = load_params(path)
        except Exception as e:
            raise RigFileError(f"{source}: plant.params: {e}") from e
    try:
        plant = Plant(
            params, gear=pl.gear, motor_rpm=pl.motor_rpm, topology=pl.topology,
            synchronizer=pl.synchronizer, alignment=pl.alignment, alignment_seed=cfg.rig.seed,
        )  # fmt: skip
    except ValueError as e:
        raise RigFileError(f"{source}: plant: {e}") from e
    try:
        return SimHardware(plant, tick_s=cfg.rig.tick_s, seed=cfg.rig.seed)
    except ValueError as e:  # a tick that is no whole number of the plant's steps
        raise RigFileError(f"{source}: rig: {e}") from e
