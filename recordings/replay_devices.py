"""A recording served back through the driver interfaces, in its recorded timing.

``ReplayRig`` holds a clock and the four devices of drivers/ whose readings come from a
recording instead of hardware: the encoder's counts, the torque sensor's voltage (through
the recording's calibration or any other), the drive's actual speed and torque, and the
valve's pressure switch. Commands are accepted and ignored (the recording already holds
what was commanded). So detection and analysis code written against the drivers runs
unchanged on recorded data: ``bench.redetect`` re-runs the sequencer's engagement
detection this way.
"""

from __future__ import annotations

import math

import numpy as np

from calibration.transfer import Calibration, LinearCalibration
from drivers.base import (
    Block,
    Encoder,
    IntArray,
    MotorSpeedController,
    MotorStatus,
    PneumaticValve,
    TorqueSensor,
    ValveState,
)
from recordings.reader import Recording
from recordings.types import RecordingError, SignalBlock

_VALVE = {1.0: ValveState.ENGAGE, -1.0: ValveState.RELEASE, 0.0: ValveState.VENT}


class ReplayClock:
    """Bench time of the recording; waiting moves it on (no real time passes)."""

    def __init__(self, t0_ns: int, tick_ns: int = 1_000_000) -> None:
        self._t = t0_ns
        self.tick_ns = tick_ns
        self.deadline_misses = 0

    def now_ns(self) -> int:
        """The replay's bench time."""
        return self._t

    def wait_until(self, t_ns: int) -> None:
        """Move bench time on to t_ns."""
        self._t = max(self._t, t_ns)


def _channel(rec: Recording, name: str) -> SignalBlock:
    block = rec.signals.get(name)
    if block is None:
        raise RecordingError(f"{rec.path}: no {name} channel to replay")
    return block


class _Cursor:
    """The samples of one channel up to the clock, read once each."""

    def __init__(self, block: SignalBlock, clock: ReplayClock) -> None:
        self.t, self.v = block.t_ns, block.values
        self._clock = clock
        self._i = 0

    def take(self) -> tuple[IntArray, np.ndarray]:
        j = int(np.searchsorted(self.t, self._clock.now_ns(), side="right"))
        i, self._i = self._i, max(self._i, j)
        return self.t[i:j], self.v[i:j]

    def at(self) -> float:
        j = int(np.searchsorted(self.t, self._clock.now_ns(), side="right"))
        return float(self.v[j - 1]) if j else math.nan


class ReplayMotor(MotorSpeedController):
    """The drive's recorded actual speed and torque; commands are ignored."""

    def __init__(self, rec: Recording, clock: ReplayClock) -> None:
        super().__init__("motor", max_speed_rpm=1e9, max_torque_nm=1e9)
        self._speed = _Cursor(_channel(rec, "motor_speed_rpm"), clock)
        self._torque = _Cursor(_channel(rec, "motor_torque_nm"), clock)
        self._clock = clock

    def _enable(self) -> None: ...

    def _disable(self) -> None: ...

    def _set_speed(self, speed_rpm: float) -> None: ...

    def _set_torque_limit(self, torque_nm: float) -> None: ...

    def _reset_fault(self) -> None: ...

    def _read(self) -> MotorStatus:
        return MotorStatus(
            t_ns=self._clock.now_ns(),
            enabled=True,
            fault=False,
            fault_code=0,
            speed_rpm=self._speed.at(),
            torque_nm=self._torque.at(),
        )


class ReplayValve(PneumaticValve):
    """The recorded pressure-switch state; commands are ignored."""

    def __init__(self, rec: Recording, clock: ReplayClock) -> None:
        super().__init__("valve")
        self._state = _Cursor(_channel(rec, "valve_state"), clock)

    def _apply(self, state: ValveState) -> None: ...

    def _sensed(self) -> ValveState | None:
        v = self._state.at()
        return _VALVE.get(v) if math.isfinite(v) else None


class ReplayEncoder(Encoder):
    """The recorded counts, as they arrived."""

    def __init__(self, rec: Recording, clock: ReplayClock) -> None:
        super().__init__("encoder", clock.now_ns, sample_period_s=clock.tick_ns / 1e9)
        self._counts = _Cursor(_channel(rec, "encoder_counts"), clock)

    def _read_counts(self) -> tuple[IntArray, IntArray]:
        t, v = self._counts.take()
        return t.copy(), v.astype(np.int64)


class ReplayTorqueSensor(TorqueSensor):
    """The recorded telemetry voltage, through a calibration (the recording's by default)."""

    def __init__(self, rec: Recording, clock: ReplayClock, calibration: Calibration) -> None:
        super().__init__("torque_sensor", calibration, clock.now_ns)
        self._volts = _Cursor(_channel(rec, "torque_v"), clock)

    def _read_voltage(self) -> Block:
        t, v = self._volts.take()
        return Block(t.copy(), v.copy())


class ReplayRig:
    """A clock and the four devices, serving one recording back."""

    def __init__(self, rec: Recording, calibration: Calibration | None = None) -> None:
        t0 = int(_channel(rec, "motor_speed_rpm").t_ns[0])
        self.recording = rec
        self.clock = ReplayClock(t0)
        self.motor = ReplayMotor(rec, self.clock)
        self.valve = ReplayValve(rec, self.clock)
        self.encoder = ReplayEncoder(rec, self.clock)
        self.torque_sensor = ReplayTorqueSensor(
            rec, self.clock, calibration or _recorded_calibration(rec)
        )

    @property
    def t_end_ns(self) -> int:
        """The last recorded tick."""
        return int(_channel(self.recording, "motor_speed_rpm").t_ns[-1])


def _recorded_calibration(rec: Recording) -> Calibration:
    """The calibration the run used: its attached file, else the linear stand-in it named."""
    att = rec.attachments.get("calibration.json")
    if att is not None:
        import json

        from calibration import parse_calibration

        return parse_calibration(json.loads(att.data.decode("utf-8")))
    cid = rec.metadata.calibration
    if cid.startswith("linear:"):
        gain, zero = cid.removeprefix("linear:").split("Nm/V@")
        return LinearCalibration(float(gain), float(zero.removesuffix("V")))
    return LinearCalibration()
