"""The I/O unit over USB serial, and the devices on its channels.

``IoUnit`` owns the port: it sends the heartbeat, decodes the streamed blocks into
per-channel queues and turns acks, error replies, CRC failures and a vanished port
into typed errors. The devices (valve on DO, encoder on a counter, torque sensor on an
ADC channel, analog motor setpoint on a DAC) are thin layers over it.
"""

from __future__ import annotations

import io
import math
import select
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import serial

from calibration.transfer import Calibration
from drivers.base import (
    Block,
    Encoder,
    IntArray,
    MotorSpeedController,
    MotorStatus,
    NowNs,
    PneumaticValve,
    TorqueSensor,
    ValveState,
)
from drivers.errors import CrcError, DeviceRejected, DeviceTimeout, LinkLost, ProtocolError
from drivers.iounit import codec as c

CRC_ERRORS_TO_FAIL = 10  # this many in a row and the link is not trusted any more
_READ_CHUNK = 65536  # bytes per read call
_WAIT_S = 0.002  # how long a waiting read sleeps on the port at most


def _descriptor(ser: serial.Serial) -> int | None:
    """The port's file descriptor, or None where it has none to poll (Windows)."""
    try:
        return int(ser.fileno())
    except (AttributeError, io.UnsupportedOperation):
        return None


@dataclass(frozen=True, slots=True)
class UnitStatus:
    """The unit's last STATUS message."""

    t_ns: int  # bench time
    do: int
    di: int
    watchdog: int
    error_flags: int
    dac0_v: float


@dataclass(frozen=True, slots=True)
class UnitVersion:
    """The unit's VERSION reply."""

    protocol: tuple[int, int]
    firmware: tuple[int, int, int]
    n_adc: int
    adc_rate_hz: int
    counter_rate_hz: int


class IoUnit:
    """One I/O unit on a serial port (a USB CDC device or an emulator's pseudo-terminal)."""

    def __init__(
        self,
        port: str,
        now_ns: NowNs,
        *,
        name: str = "io_unit",
        baudrate: int = 2_000_000,
        timeout_s: float = 0.25,
        heartbeat_s: float = 0.05,
        watchdog_s: float = 0.25,
        link_timeout_s: float = 0.5,
    ) -> None:
        self.name = name
        self._now_ns = now_ns
        self._timeout_s = timeout_s
        self._hb_ns = round(heartbeat_s * 1e9)
        self._watchdog_ms = round(watchdog_s * 1000)
        if not 1 <= self._watchdog_ms <= 0xFFFF:  # HEARTBEAT's u16; the unit refuses 0
            raise ValueError(f"{name}: watchdog_s = {watchdog_s!r}: must be within 0.001..65.535 s")
        self._link_timeout_s = link_timeout_s
        try:
            self._ser = serial.Serial(port, baudrate=baudrate, timeout=0, write_timeout=timeout_s)
        except (serial.SerialException, OSError) as e:
            raise LinkLost(name, f"cannot open {port}: {e}") from e
        self.port = port
        self._fd = _descriptor(self._ser)
        if self._fd is None:
            # No descriptor to poll (pyserial on Windows): wait with a timed read instead.
            self._ser.timeout = _WAIT_S
        self._dec = c.Decoder()
        self._seq = 0
        self._rx_seq: int | None = None
        self.lost_frames = 0
        # Bench time of the newest counter sample received (the unit streams one per tick).
        self.last_counter_ns = -1
        self._crc_seen = 0
        self._crc_run = 0
        self._acks: dict[int, c.Frame] = {}
        self._adc: dict[int, deque[tuple[int, int, int, tuple[int, ...]]]] = {}
        self._cnt: dict[int, deque[tuple[int, int, int, tuple[int, ...]]]] = {}
        self.status: UnitStatus | None = None
        self._n_status = 0  # STATUS frames taken in
        self._n_status_at_ack = 0  # ... when the last ACK came
        self.do_state: int | None = None  # outputs as last reported (ACK or STATUS)
        self.errors: deque[tuple[int, int, int]] = deque(maxlen=32)
        self._offset_ns = 0
        self._last_hb_ns: int | None = None
        self._last_rx_wall = time.monotonic()
        self._trip_reported = False
        self.version: UnitVersion | None = None
        self._closed = False

    # --- connection -----------------------------------------------------------------

    def connect(self) -> UnitVersion:
        """Ask the version, align the unit's clock to the bench clock, start streaming."""
        f = self._request(c.HELLO, b"", reply=c.VERSION)
        # The unit answers in order: a reply that came before VERSION answers a former
        # session's request (its closing STREAM), and its seq may be one of ours to come.
        self._acks.clear()
        pmaj, pmin, fmaj, fmin, fpat, n_adc, _r, adc_hz, cnt_hz, unit_t = c.VERSION_FMT.unpack(
            f.payload
        )
        if pmaj != c.PROTOCOL_MAJOR:
            raise ProtocolError(
                self.name, f"unit speaks protocol {pmaj}.{pmin}, host {c.PROTOCOL_MAJOR}.x"
            )
        self._offset_ns = self._now_ns() - unit_t
        self.version = UnitVersion((pmaj, pmin), (fmaj, fmin, fpat), n_adc, adc_hz, cnt_hz)
        # A session starts cleared: the last host's close stopped its heartbeat, so the unit
        # has tripped since and holds its outputs safe. CLEAR changes no output; it only lets
        # this session command them (a no-op when the unit is idle).
        self._request(c.CLEAR, b"")
        self.heartbeat()
        self._request(c.STREAM, bytes((c.STREAM_ADC | c.STREAM_COUNTER | c.STREAM_STATUS,)))
        return self.version

    def close(self) -> None:
        """Stop streaming and close the port (the unit's watchdog then drops the outputs)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._ser.write(c.encode(c.STREAM, self._next_seq(), b"\x00"))
        except (serial.SerialException, OSError):
            pass
        self._ser.close()

    # --- traffic --------------------------------------------------------------------

    def heartbeat(self) -> None:
        """Re-arm the unit's watchdog."""
        self._send(c.HEARTBEAT, c.HEARTBEAT_FMT.pack(self._watchdog_ms))
        self._last_hb_ns = self._now_ns()

    def _heartbeat_if_due(self) -> None:
        if self._last_hb_ns is not None and self._now_ns() - self._last_hb_ns >= self._hb_ns:
            self.heartbeat()

    def keep_alive(self) -> None:
        """Send the heartbeat if it is due, nothing else: for another device's long wait
        (a drive's state change), so the unit's watchdog does not take it for a dead host."""
        self._heartbeat_if_due()

    def service(self) -> None:
        """Send the heartbeat when due, take in what arrived; call once per tick."""
        self._heartbeat_if_due()
        for _ in range(64):  # all that is waiting, but bounded: a flood must not hang the loop
            if not self._pump(wait=False):
                break
        if time.monotonic() - self._last_rx_wall > self._link_timeout_s:
            # Listen before judging: a host that stalled (a slow disk, a busy machine) must
            # not take its own silence for the unit's; a live unit's stream is waiting.
            deadline = time.monotonic() + self._timeout_s
            while not self._pump(wait=True) and time.monotonic() < deadline:
                pass
            if time.monotonic() - self._last_rx_wall > self._link_timeout_s:
                raise LinkLost(self.name, f"nothing from the unit for {self._link_timeout_s:g} s")
        st = self.status
        if st is not None:
            tripped, reported = st.watchdog == c.WD_TRIPPED, self._trip_reported
            self._trip_reported = tripped
            if tripped and not reported:
                # Reported once: the run stops on it, and its safe state still needs the link.
                raise LinkLost(
                    self.name,
                    f"the unit's watchdog tripped (no heartbeat within {self._watchdog_ms} ms): "
                    "it has released the valve and disabled its outputs",
                )

    def command(self, msg_type: int, payload: bytes) -> c.Frame:
        """Send a command and wait for its ACK; DeviceRejected on an ERROR reply."""
        return self._request(msg_type, payload)

    def command_safe(self, msg_type: int, payload: bytes, held: Callable[[], bool]) -> None:
        """A command toward the safe state: done if the unit refuses it after a watchdog
        trip but already holds what it asks (``held()``, from the outputs it reports)."""
        try:
            self._request(msg_type, payload)
        except DeviceRejected as e:
            if e.code != c.E_WATCHDOG or not held():
                raise

    def wait_inputs(self, done: Callable[[int], bool], what: str, timeout_s: float) -> None:
        """Take in frames until a STATUS sent after the last ACK shows inputs (DI) that
        satisfy ``done``; DeviceTimeout after timeout_s.

        Only a STATUS after the ACK can show what an output command did: the unit sends one
        right after each SET_DO (protocol 1.1) and one every 1 ms.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            st = self.status
            if st is not None and self._n_status > self._n_status_at_ack and done(st.di):
                return
            if time.monotonic() > deadline:
                di = "none" if st is None else f"0x{st.di:02x}"
                raise DeviceTimeout(self.name, f"no {what} within {timeout_s:g} s (DI {di})")
            self._heartbeat_if_due()
            self._pump(wait=True)

    def take_adc(self, channel: int) -> list[tuple[int, int, int, tuple[int, ...]]]:
        """ADC blocks (t0 bench ns, period ns, flags, codes) of a channel since the last call."""
        q = self._adc.setdefault(channel, deque())
        out = list(q)
        q.clear()
        return out

    def take_counter(self, channel: int) -> list[tuple[int, int, int, tuple[int, ...]]]:
        """Counter blocks of a channel since the last call."""
        q = self._cnt.setdefault(channel, deque())
        out = list(q)
        q.clear()
        return out

    @property
    def crc_errors(self) -> int:
        """Frames dropped for a bad CRC so far."""
        return self._dec.crc_errors

    def _next_seq(self) -> int:
        self._seq = (self._seq + 1) & 0xFF
        return self._seq

    def _send(self, msg_type: int, payload: bytes) -> int:
        seq = self._next_seq()
        try:
            self._ser.write(c.encode(msg_type, seq, payload))
        except (serial.SerialException, OSError) as e:
            raise LinkLost(self.name, f"write to {self.port} failed: {e}") from e
        return seq

    def _request(self, msg_type: int, payload: bytes, reply: int = c.ACK) -> c.Frame:
        seq = self._send(msg_type, payload)
        deadline = time.monotonic() + self._timeout_s
        while True:
            f = self._acks.pop(seq, None)
            if f is not None:
                if f.type == c.ERROR:
                    code = f.payload[0]
                    raise DeviceRejected(
                        self.name,
                        f"0x{msg_type:02x} refused: {c.ERROR_NAMES.get(code, 'error')} "
                        f"(code 0x{code:02x})",
                        code,
                    )
                if f.type != reply:
                    raise ProtocolError(self.name, f"0x{msg_type:02x} answered by 0x{f.type:02x}")
                return f
            if time.monotonic() > deadline:
                raise DeviceTimeout(
                    self.name, f"no reply to 0x{msg_type:02x} within {self._timeout_s:g} s"
                )
            self._pump(wait=True)

    def _pump(self, *, wait: bool) -> bool:
        try:
            data = self._read_available(wait)
        except (serial.SerialException, OSError, TypeError) as e:
            # TypeError: pyserial's read on a port whose fd vanished under it.
            raise LinkLost(self.name, f"read from {self.port} failed: {e}") from e
        if not data:
            return False
        self._last_rx_wall = time.monotonic()
        before = self._dec.crc_errors
        frames = self._dec.feed(data)
        if self._dec.crc_errors > before:
            self._crc_run += self._dec.crc_errors - before
            if self._crc_run >= CRC_ERRORS_TO_FAIL:
                raise CrcError(self.name, f"{self._crc_run} frames in a row failed their CRC")
        for f in frames:
            self._crc_run = 0
            self._dispatch(f)
        return True

    def _read_available(self, wait: bool) -> bytes:
        """What has arrived; with wait, up to _WAIT_S for the first byte."""
        fd = self._fd
        if fd is not None:
            # The port reads without blocking (timeout 0): the read's poll is what moves
            # bytes still in the kernel's tty buffer into reach. ``in_waiting`` (TIOCINQ)
            # does not, so on a pseudo-terminal a frame written before this call could look
            # absent for milliseconds on a busy machine, a hundred ticks of bench time.
            data: bytes = self._ser.read(_READ_CHUNK)
            if not data and wait:
                select.select([fd], [], [], _WAIT_S)
                data = self._ser.read(_READ_CHUNK)
            return data
        n = self._ser.in_waiting
        if n == 0 and not wait:
            return b""
        data = self._ser.read(max(1, n))  # timed: returns at the first byte or after _WAIT_S
        if data:
            n = self._ser.in_waiting
            if n:
                data += self._ser.read(n)
        return data

    def _dispatch(self, f: c.Frame) -> None:
        if self._rx_seq is not None:
            gap = (f.seq - self._rx_seq - 1) & 0xFF
            self.lost_frames += gap
        self._rx_seq = f.seq
        t = f.type
        try:
            if t == c.ADC_BLOCK or t == c.COUNTER_BLOCK:
                t0, per, ch, flags, vals = c.parse_block(
                    f.payload, "h" if t == c.ADC_BLOCK else "i"
                )
                q = (self._adc if t == c.ADC_BLOCK else self._cnt).setdefault(ch, deque())
                q.append((t0 + self._offset_ns, per, flags, vals))
                if t == c.COUNTER_BLOCK and vals:
                    end = t0 + self._offset_ns + per * (len(vals) - 1)
                    self.last_counter_ns = max(self.last_counter_ns, end)
            elif t == c.STATUS:
                ut, do, di, wd, ef, dac = c.STATUS_FMT.unpack(f.payload)
                self.status = UnitStatus(ut + self._offset_ns, do, di, wd, ef, dac)
                self.do_state = do
                self._n_status += 1
            elif t == c.ACK:
                _typ, ref_seq, self.do_state = c.ACK_FMT.unpack(f.payload)
                self._acks[ref_seq] = f
                self._n_status_at_ack = self._n_status
            elif t == c.VERSION:
                self._acks[self._seq] = f  # the reply to the one HELLO in flight
            elif t == c.ERROR:
                code, ref_type, ref_seq = c.ERROR_FMT.unpack(f.payload)
                self.errors.append((code, ref_type, ref_seq))
                if ref_type:
                    self._acks[ref_seq] = f
            else:
                raise ProtocolError(self.name, f"unknown message type 0x{t:02x}")
        except (struct.error, ValueError) as e:
            raise ProtocolError(self.name, f"malformed 0x{t:02x}: {e}") from e


# --- devices on the unit ---------------------------------------------------------------

DO_ENGAGE = 0  # engage solenoid of the 5/3 valve
DO_RELEASE = 1  # release solenoid
DO_DRIVE_ENABLE = 2  # the analog drive's enable input
DO_DRIVE_RESET = 3  # the analog drive's fault-reset input (a pulse)
DI_ENGAGED = 0  # pressure switch, engage chamber
DI_RELEASED = 1  # pressure switch, release chamber
DI_DRIVE_FAULT = 2  # the analog drive's ready/fault relay: 1 = fault (or not ready)
# MotorStatus.fault_code of the analog drive, which gives no code of its own: "analog drive
# fault input", from the device-specific range of CiA 301's error codes (0xFF00..0xFFFF).
ANALOG_DRIVE_FAULT_INPUT = 0xFF01


class IoValve(PneumaticValve):
    """The shift valve on two digital outputs; sensed through two pressure switches."""

    def __init__(self, unit: IoUnit, name: str = "valve") -> None:
        super().__init__(name)
        self._unit = unit

    def _apply(self, state: ValveState) -> None:
        value = {ValveState.ENGAGE: 1 << DO_ENGAGE, ValveState.RELEASE: 1 << DO_RELEASE}.get(
            state, 0
        )
        mask = (1 << DO_ENGAGE) | (1 << DO_RELEASE)
        unit = self._unit
        # After a watchdog trip the unit holds the valve released itself and refuses
        # outputs until CLEAR: a release is then already done, anything else is not.
        unit.command_safe(
            c.SET_DO,
            c.SET_DO_FMT.pack(mask, value),
            lambda: (
                state is ValveState.RELEASE
                and unit.do_state is not None
                and unit.do_state & mask == value
            ),
        )

    def _sensed(self) -> ValveState | None:
        self._unit.service()
        st = self._unit.status
        if st is None:
            return None
        eng, rel = st.di >> DI_ENGAGED & 1, st.di >> DI_RELEASED & 1
        if eng and not rel:
            return ValveState.ENGAGE
        if rel and not eng:
            return ValveState.RELEASE
        if not eng and not rel:
            return ValveState.VENT
        return None


class IoEncoder(Encoder):
    """The encoder on a 32-bit counter input, unwrapped to a 64-bit count."""

    def __init__(
        self, unit: IoUnit, now_ns: NowNs, name: str = "encoder", channel: int = 0, **kw: float
    ) -> None:
        super().__init__(name, now_ns, **kw)  # type: ignore[arg-type]
        self._unit = unit
        self._channel = channel
        self._raw: int | None = None
        self._acc = 0

    def _read_counts(self) -> tuple[IntArray, IntArray]:
        self._unit.service()
        ts: list[int] = []
        cs: list[int] = []
        for t0, per, _flags, vals in self._unit.take_counter(self._channel):
            for k, raw in enumerate(vals):
                if self._raw is not None:
                    self._acc += ((raw - self._raw + 2**31) % 2**32) - 2**31
                else:
                    self._acc = raw
                self._raw = raw
                ts.append(t0 + k * per)
                cs.append(self._acc)
        return np.array(ts, dtype=np.int64), np.array(cs, dtype=np.int64)


class IoTorqueSensor(TorqueSensor):
    """The telemetry receiver's output on an ADC channel.

    Blocks without the receiver's signal-valid flag are dropped (and show as a dropout
    and, if long enough, as stale): a receiver without carrier outputs a voltage that
    means nothing.
    """

    def __init__(
        self,
        unit: IoUnit,
        calibration: Calibration,
        now_ns: NowNs,
        name: str = "torque",
        channel: int = 0,
        **kw: float,
    ) -> None:
        super().__init__(name, calibration, now_ns, **kw)
        self._unit = unit
        self._channel = channel

    def _read_voltage(self) -> Block:
        self._unit.service()
        blocks = [b for b in self._unit.take_adc(self._channel) if b[2] & c.BLOCK_SIGNAL_VALID]
        if not blocks:
            return Block.empty()
        t = np.concatenate(
            [t0 + per * np.arange(len(vals), dtype=np.int64) for t0, per, _f, vals in blocks]
        )
        v = (
            np.concatenate([np.asarray(vals, dtype=np.float64) for *_x, vals in blocks])
            * c.ADC_LSB_V
        )
        return Block(t, v)


class AnalogMotorController(MotorSpeedController):
    """The thesis rig's way: speed setpoint on DAC 0, enable on a DO, monitors on ADC 1, 2.

    The drive's fault relay is on DI 2 and its fault-reset input on DO 3. The drive gives
    no fault code: a fault reads as ANALOG_DRIVE_FAULT_INPUT, latched until reset_fault()
    (a relay that drops out again must not hide it). The drive's own parameters hold the
    ramp and the torque limit; set_torque_limit_nm is accepted within the drive's limit and
    kept for the record only.
    """

    def __init__(
        self,
        unit: IoUnit,
        name: str = "motor",
        *,
        rpm_per_v: float = 1000.0,
        nm_per_v: float = 10.0,
        max_speed_rpm: float = 9000.0,
        max_torque_nm: float = 100.0,
        reset_pulse_s: float = 0.02,
        reset_timeout_s: float = 0.5,
    ) -> None:
        super().__init__(name, max_speed_rpm=max_speed_rpm, max_torque_nm=max_torque_nm)
        self._unit = unit
        self._rpm_per_v = rpm_per_v
        self._nm_per_v = nm_per_v
        self._reset_pulse_s = reset_pulse_s
        self._reset_timeout_s = reset_timeout_s
        self._enabled = False
        self._fault = False
        self._speed = math.nan
        self._torque = math.nan
        self._t = 0

    def _enable(self) -> None:
        m = 1 << DO_DRIVE_ENABLE
        self._unit.command(c.SET_DO, c.SET_DO_FMT.pack(m, m))
        self._enabled = True

    def _disable(self) -> None:
        unit = self._unit
        # After a watchdog trip the unit has cleared the enable output itself.
        unit.command_safe(
            c.SET_DO,
            c.SET_DO_FMT.pack(1 << DO_DRIVE_ENABLE, 0),
            lambda: unit.do_state is not None and not unit.do_state >> DO_DRIVE_ENABLE & 1,
        )
        self._enabled = False

    def _set_speed(self, speed_rpm: float) -> None:
        unit = self._unit
        # After a watchdog trip the unit has set the setpoint DAC to 0 V itself.
        unit.command_safe(
            c.SET_DAC,
            c.SET_DAC_FMT.pack(0, speed_rpm / self._rpm_per_v),
            lambda: speed_rpm == 0.0 and unit.status is not None and unit.status.dac0_v == 0.0,
        )

    def _set_torque_limit(self, torque_nm: float) -> None:
        pass

    def _read(self) -> MotorStatus:
        unit = self._unit
        unit.service()
        for ch, attr, k in ((1, "_speed", self._rpm_per_v), (2, "_torque", self._nm_per_v)):
            blocks = unit.take_adc(ch)
            if blocks:
                t0, per, _f, vals = blocks[-1]
                setattr(self, attr, vals[-1] * c.ADC_LSB_V * k)
                self._t = t0 + per * (len(vals) - 1)
        st = unit.status
        if st is not None and st.di >> DI_DRIVE_FAULT & 1:
            self._fault = True
        fault = self._fault
        do = unit.do_state
        # A faulted drive makes no torque whatever its enable input says.
        enabled = bool(do is not None and do >> DO_DRIVE_ENABLE & 1) and not fault
        code = ANALOG_DRIVE_FAULT_INPUT if fault else 0
        return MotorStatus(self._t, enabled, fault, code, self._speed, self._torque)

    def _reset_fault(self) -> None:
        if not self._read().fault:
            return
        unit = self._unit
        en, rst = 1 << DO_DRIVE_ENABLE, 1 << DO_DRIVE_RESET
        # Enable off with the reset's rising edge: the drive stays disabled until enable(),
        # not restarted by an enable input still high. The pulse is held for the drive's
        # input filter (docs/io-unit-protocol.md, "Channels").
        unit.command(c.SET_DO, c.SET_DO_FMT.pack(en | rst, rst))
        self._enabled = False
        try:
            time.sleep(self._reset_pulse_s)
        finally:  # the reset input never left high (an interrupt in the pulse included)
            unit.command(c.SET_DO, c.SET_DO_FMT.pack(rst, 0))
        unit.wait_inputs(
            lambda di: not di >> DI_DRIVE_FAULT & 1,
            "analog drive fault input (DI 2) clear after the reset pulse",
            self._reset_timeout_s,
        )
        self._fault = False
