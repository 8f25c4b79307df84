"""The four device interfaces, the sample block they deliver and their signal health.

Each interface is an ABC whose public methods hold the shared logic (argument checks,
range flags, health bookkeeping, speed from counts) and call a private transport part
that each backend implements, as python-can's ``BusABC.recv`` calls ``_recv_internal``.
Times are bench-clock nanoseconds (``int``) from the ``now_ns`` callable a backend is given.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import NamedTuple

import numpy as np
import numpy.typing as npt

from calibration.transfer import Calibration
from drivers.errors import DriveFault

FloatArray = npt.NDArray[np.float64]
IntArray = npt.NDArray[np.int64]
BoolArray = npt.NDArray[np.bool_]
NowNs = Callable[[], int]

ENCODER_PPR = 1024  # Kuebler 05.2400.1122.1024 (model-notes "Rig facts")
ENCODER_CPR = 4 * ENCODER_PPR  # x4 quadrature
ENCODER_MAX_COUNT_RATE = 4 * 160_000  # 160 kHz max pulse frequency, x4 edges


_new = object.__new__
_set = object.__setattr__  # how a frozen dataclass sets its fields


@dataclass(frozen=True, slots=True)
class Block:
    """Samples that arrived since the last read: bench-clock times and values."""

    t_ns: IntArray
    values: FloatArray

    def __post_init__(self) -> None:
        if self.t_ns.shape != self.values.shape or self.t_ns.ndim != 1:
            raise ValueError(
                f"Block: t_ns {self.t_ns.shape} and values {self.values.shape} must be "
                "1-D arrays of one length"
            )

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @staticmethod
    def of(t_ns: IntArray, values: FloatArray) -> Block:
        """A block of two 1-D arrays known to be of one length, without the shape check.

        For the every-tick paths of the drivers' own code, where the arrays are made one
        beside the other; anything else goes through Block(...).
        """
        b = _new(Block)
        _set(b, "t_ns", t_ns)
        _set(b, "values", values)
        return b

    @staticmethod
    def empty() -> Block:
        """A block with no samples."""
        return Block(np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64))


@dataclass(frozen=True, slots=True)
class TorqueBlock:
    """A torque-sensor block: raw voltage, torque through the calibration, range flags.

    torque_nm is NaN where the voltage is outside the calibration's valid range: flagged,
    never extrapolated. in_range is read-only (blocks may share one).
    """

    voltage: Block
    torque_nm: FloatArray
    in_range: BoolArray
    calibration_id: str

    def __len__(self) -> int:
        return len(self.voltage)

    @property
    def t_ns(self) -> IntArray:
        """Sample times (bench-clock ns)."""
        return self.voltage.t_ns

    def torque(self) -> Block:
        """The torque as a Block (NaN where out of range)."""
        return Block(self.voltage.t_ns, self.torque_nm)


@dataclass(frozen=True, slots=True)
class SignalHealth:
    """What a sensor's stream looks like: staleness, range, dropouts, glitches."""

    stale: bool
    out_of_range: bool  # the last block had a sample outside the valid range
    out_of_range_count: int
    dropout_count: int  # gaps in the stream (missing samples or frames)
    glitch_count: int  # physically impossible jumps (encoder)
    last_t_ns: int | None
    samples: int

    @property
    def ok(self) -> bool:
        """True when the stream is fresh and in range."""
        return not self.stale and not self.out_of_range and self.last_t_ns is not None


@dataclass(slots=True)
class _Tracker:
    """Bookkeeping behind SignalHealth, shared by the sensors."""

    period_ns: int
    stale_after_ns: int
    last_t_ns: int | None = None
    samples: int = 0
    dropouts: int = 0
    glitches: int = 0
    out_of_range_count: int = 0
    out_of_range: bool = False
    extra_dropouts: int = field(default=0)

    def update(self, t_ns: IntArray) -> None:
        n = t_ns.shape[0]
        if n == 0:
            return
        period = self.period_ns
        first = int(t_ns.item(0))
        prev = self.last_t_ns
        if prev is not None and first - prev > 1.5 * period:
            self.dropouts += 1
        last = int(t_ns.item(n - 1))
        # Cheap test first (this runs every tick): with the other intervals nominal, a
        # gap of 1.5 periods makes the block at least half a period longer than nominal.
        if n > 1 and last - first > (n - 1 + 0.4) * period:
            self.dropouts += int(np.count_nonzero(np.diff(t_ns) > 1.5 * period))
        self.last_t_ns = last
        self.samples += n

    def health(self, now_ns: int) -> SignalHealth:
        stale = self.last_t_ns is None or now_ns - self.last_t_ns > self.stale_after_ns
        return SignalHealth(
            stale=stale,
            out_of_range=self.out_of_range,
            out_of_range_count=self.out_of_range_count,
            dropout_count=self.dropouts + self.extra_dropouts,
            glitch_count=self.glitches,
            last_t_ns=self.last_t_ns,
            samples=self.samples,
        )


# --- motor speed controller -----------------------------------------------------------


class MotorStatus(NamedTuple):
    """The drive's state as last reported (a NamedTuple: one is made every tick, more
    cheaply than a frozen dataclass; docs/decisions.md)."""

    t_ns: int
    enabled: bool
    fault: bool
    fault_code: int
    speed_rpm: float
    torque_nm: float


class MotorSpeedController(ABC):
    """Enable/disable, speed setpoint (rpm), torque limit, actual speed and torque, faults."""

    def __init__(self, name: str, *, max_speed_rpm: float, max_torque_nm: float) -> None:
        self.name = name
        self.max_speed_rpm = float(max_speed_rpm)
        self.max_torque_nm = float(max_torque_nm)
        self._setpoint_rpm = 0.0
        self._torque_limit_nm = float(max_torque_nm)

    @property
    def setpoint_rpm(self) -> float:
        """The last speed commanded."""
        return self._setpoint_rpm

    @property
    def torque_limit_nm(self) -> float:
        """The last torque limit commanded."""
        return self._torque_limit_nm

    def enable(self) -> None:
        """Switch the drive on in speed mode; raise DriveFault while a fault is latched."""
        st = self.read()
        if st.fault:
            msg = f"cannot enable: fault 0x{st.fault_code:04x} latched (reset_fault first)"
            raise DriveFault(self.name, msg, st.fault_code)
        self._enable()

    def disable(self) -> None:
        """Switch the drive off (no torque); allowed in any state."""
        self._disable()

    def set_speed_rpm(self, speed_rpm: float) -> None:
        """Command a speed; the drive ramps to it within its torque limit."""
        if not (math.isfinite(speed_rpm) and abs(speed_rpm) <= self.max_speed_rpm):
            raise ValueError(
                f"{self.name}: speed_rpm = {speed_rpm!r}: must be within "
                f"±{self.max_speed_rpm:g} rpm"
            )
        self._set_speed(float(speed_rpm))
        self._setpoint_rpm = float(speed_rpm)

    def set_torque_limit_nm(self, torque_nm: float) -> None:
        """Limit the torque the speed loop may use."""
        if not (math.isfinite(torque_nm) and 0.0 <= torque_nm <= self.max_torque_nm):
            raise ValueError(
                f"{self.name}: torque_nm = {torque_nm!r}: must be in [0, {self.max_torque_nm:g}] Nm"
            )
        self._set_torque_limit(float(torque_nm))
        self._torque_limit_nm = float(torque_nm)

    def read(self) -> MotorStatus:
        """The drive's latest state (actual speed and torque, enabled, fault)."""
        return self._read()

    def reset_fault(self) -> None:
        """Clear a latched fault; the drive stays disabled until enable()."""
        self._reset_fault()

    def close(self) -> None:  # noqa: B027 - most backends have nothing to close
        """Release the transport."""

    @abstractmethod
    def _enable(self) -> None: ...

    @abstractmethod
    def _disable(self) -> None: ...

    @abstractmethod
    def _set_speed(self, speed_rpm: float) -> None: ...

    @abstractmethod
    def _set_torque_limit(self, torque_nm: float) -> None: ...

    @abstractmethod
    def _read(self) -> MotorStatus: ...

    @abstractmethod
    def _reset_fault(self) -> None: ...


# --- pneumatic valve ----------------------------------------------------------------


class ValveState(StrEnum):
    """Positions of the shift cylinder's 5/3 valve."""

    ENGAGE = "engage"  # pressure pushes the sleeve towards the gear
    RELEASE = "release"  # pressure pulls the sleeve back to neutral
    VENT = "vent"  # both chambers to exhaust: no force


class PneumaticValve(ABC):
    """Engage, release or vent the shift cylinder; commanded and sensed state."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._commanded = ValveState.VENT

    @property
    def commanded(self) -> ValveState:
        """The last state commanded."""
        return self._commanded

    def engage(self) -> None:
        """Push the sleeve towards the target gear."""
        self._command(ValveState.ENGAGE)

    def release(self) -> None:
        """Pull the sleeve back to neutral (the safe state)."""
        self._command(ValveState.RELEASE)

    def vent(self) -> None:
        """Exhaust both chambers: no force either way."""
        self._command(ValveState.VENT)

    def sensed(self) -> ValveState | None:
        """The state the cylinder's pressure switches report; None while in between."""
        return self._sensed()

    def close(self) -> None:  # noqa: B027
        """Release the transport."""

    def _command(self, state: ValveState) -> None:
        self._apply(state)
        self._commanded = state

    @abstractmethod
    def _apply(self, state: ValveState) -> None: ...

    @abstractmethod
    def _sensed(self) -> ValveState | None: ...


# --- encoder ------------------------------------------------------------------------


class Encoder(ABC):
    """Quadrature counts with timestamps; angle and speed from them.

    Speed is counts over time across a window (speed_window_s) rather than per sample: one
    count is 1.5 mrad, so a 1 ms difference would quantise speed to 15 rpm.
    """

    def __init__(
        self,
        name: str,
        now_ns: NowNs,
        *,
        counts_per_rev: int = ENCODER_CPR,
        sample_period_s: float = 1e-3,
        stale_after_s: float = 0.02,
        speed_window_s: float = 0.01,
    ) -> None:
        self.name = name
        self.counts_per_rev = counts_per_rev
        self._now_ns = now_ns
        self._trk = _Tracker(round(sample_period_s * 1e9), round(stale_after_s * 1e9))
        self._window_ns = round(speed_window_s * 1e9)
        self._hist: deque[tuple[int, int]] = deque()

    def read(self) -> Block:
        """Cumulative counts that arrived since the last read (values are whole numbers)."""
        t, c = self._read_counts()
        n = t.shape[0]
        hist = self._hist
        if n == 1 and c.shape[0] == 1:  # every tick: in Python scalars, the tests below
            ti, ci = t.item(0), c.item(0)
            if hist:
                p_t, p_c = hist[-1]
                if abs(ci - p_c) > ENCODER_MAX_COUNT_RATE * (ti - p_t) * 1e-9 + 2:
                    self._trk.glitches += 1
            hist.append((ti, ci))
            t_first = ti - self._window_ns
            while hist[0][0] < t_first:
                hist.popleft()
            self._trk.update(t)
            return Block.of(t, c.astype(np.float64))
        if n:
            prev = hist[-1] if hist else None
            for ti, ci in zip(t.tolist(), c.tolist(), strict=True):
                # More counts than the encoder can give in the time: noise pulses, not motion.
                if prev is not None and abs(ci - prev[1]) > (
                    ENCODER_MAX_COUNT_RATE * (ti - prev[0]) * 1e-9 + 2
                ):
                    self._trk.glitches += 1
                prev = (ti, ci)
                hist.append(prev)
            t_first = prev[0] - self._window_ns  # type: ignore[index]
            while hist[0][0] < t_first:
                hist.popleft()
            self._trk.update(t)
        return Block(t, c.astype(np.float64))

    @property
    def counts(self) -> int:
        """The last count read (0 before any)."""
        return self._hist[-1][1] if self._hist else 0

    @property
    def angle_rad(self) -> float:
        """The shaft angle from the last count."""
        return self.counts * 2.0 * math.pi / self.counts_per_rev

    @property
    def speed_rad_s(self) -> float:
        """Speed from counts over the window; NaN before two samples."""
        if len(self._hist) < 2:
            return math.nan
        (t0, c0), (t1, c1) = self._hist[0], self._hist[-1]
        dt = (t1 - t0) * 1e-9
        dc = float(c1 - c0)
        return dc / self.counts_per_rev * 2.0 * math.pi / dt

    @property
    def speed_rpm(self) -> float:
        """Speed in rpm."""
        return self.speed_rad_s * 30.0 / math.pi

    def health(self) -> SignalHealth:
        """Staleness, dropouts and glitches of the count stream."""
        return self._trk.health(self._now_ns())

    def close(self) -> None:  # noqa: B027
        """Release the transport."""

    @abstractmethod
    def _read_counts(self) -> tuple[IntArray, IntArray]:
        """Times (bench ns) and cumulative counts (unwrapped) since the last call."""


# --- torque sensor ------------------------------------------------------------------


class TorqueSensor(ABC):
    """Telemetry voltage and torque through the active calibration, with signal health."""

    def __init__(
        self,
        name: str,
        calibration: Calibration,
        now_ns: NowNs,
        *,
        sample_rate_hz: float = 10_000.0,
        stale_after_s: float = 0.01,
    ) -> None:
        self.name = name
        self._cal = calibration
        self._now_ns = now_ns
        self._cal_id = calibration.id  # read every tick: looked up once per calibration
        self.sample_rate_hz = float(sample_rate_hz)
        self._trk = _Tracker(round(1e9 / sample_rate_hz), round(stale_after_s * 1e9))
        self._all_in_range: dict[int, BoolArray] = {}

    @property
    def calibration(self) -> Calibration:
        """The calibration applied to the voltage."""
        return self._cal

    def set_calibration(self, calibration: Calibration) -> None:
        """Apply another calibration from the next read on."""
        self._cal = calibration
        self._cal_id = calibration.id

    def read(self) -> TorqueBlock:
        """Samples since the last read: voltage, torque (NaN out of range), range flags."""
        v = self._read_voltage()
        cal = self._cal
        lo, hi = cal.valid_range_v
        x = v.values
        n = x.shape[0]
        torque = cal.torque_nm(x)
        # Python's min and max on a list: for the few samples of a tick cheaper than the
        # array reductions; a NaN (which they may pass over) makes the sum NaN.
        xs = x.tolist()
        total = sum(xs)
        if n and lo <= min(xs) and max(xs) <= hi and total == total:
            ok = self._all_in_range.get(n)
            if ok is None:  # one array per (usual) block length, shared by the blocks
                ok = np.ones(n, dtype=np.bool_)
                ok.flags.writeable = False
                if n <= 1024:
                    self._all_in_range[n] = ok
            self._trk.out_of_range = False
        else:
            ok = (x >= lo) & (x <= hi)
            ok.flags.writeable = False
            n_bad = n - int(np.count_nonzero(ok))
            torque = np.where(ok, torque, np.nan)
            self._trk.out_of_range_count += n_bad
            if n:
                self._trk.out_of_range = n_bad > 0
        self._trk.update(v.t_ns)
        return TorqueBlock(v, torque, ok, self._cal_id)

    def health(self) -> SignalHealth:
        """Staleness, range and dropouts of the telemetry stream."""
        return self._trk.health(self._now_ns())

    def close(self) -> None:  # noqa: B027
        """Release the transport."""

    @abstractmethod
    def _read_voltage(self) -> Block:
        """Voltage samples (bench ns, V) since the last call."""
