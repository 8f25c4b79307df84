"""The I/O unit's firmware, emulated on a pseudo-terminal in front of the simulated devices.

The bench's clock steps the hardware; after every tick the emulator streams that tick's
ADC, counter and status blocks (as the firmware's 1 kHz interrupt would). A reader thread
takes the host's commands, applies them to the simulated devices and answers. The watchdog
runs on hardware time: no heartbeat for its timeout and the outputs go to the safe state
(valve released, drive disabled, DAC 0 V) until CLEAR. It powers up with every output off
(the valve vents) and refuses output commands until a HEARTBEAT arms the watchdog.
"""

from __future__ import annotations

import os
import select
import struct
import threading
import tty

import numpy as np

from drivers.base import ValveState
from drivers.iounit import codec as c
from drivers.iounit.unit import (
    DI_DRIVE_FAULT,
    DI_ENGAGED,
    DI_RELEASED,
    DO_DRIVE_ENABLE,
    DO_DRIVE_RESET,
    DO_ENGAGE,
    DO_RELEASE,
)
from sim.devices import (
    SimEncoder,
    SimHardware,
    SimMotorSpeedController,
    SimPneumaticValve,
    SimTorqueSensor,
)

FIRMWARE = (0, 2, 0)  # 0.2: protocol 1.1
SAFE_DO = 1 << DO_RELEASE


class IoUnitEmulator:
    """Firmware of the I/O unit, on the master side of a pseudo-terminal."""

    def __init__(
        self,
        hw: SimHardware,
        *,
        torque: SimTorqueSensor,
        encoder: SimEncoder,
        valve: SimPneumaticValve,
        motor: SimMotorSpeedController | None = None,
        rpm_per_v: float = 1000.0,
        nm_per_v: float = 10.0,
    ) -> None:
        self.hw = hw
        self.torque, self.encoder, self.valve, self.motor = torque, encoder, valve, motor
        self._rpm_per_v, self._nm_per_v = rpm_per_v, nm_per_v
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)
        # A host that stops reading must not stall the hardware's tick: the firmware drops
        # frames it cannot send (an overrun), it never waits.
        os.set_blocking(self._master, False)
        self.overruns = 0
        self._resync = False
        self.port = os.ttyname(self._slave)
        self._dec = c.Decoder()
        self._wlock = threading.Lock()
        self._seq = 0
        self._stream = 0
        self._do = 0
        self._set_do(0)  # power-up: every output off (docs/io-unit-protocol.md, "Safe state")
        self._dac0 = 0.0
        self._wd_ms = 0
        self._wd_state = c.WD_IDLE
        self._last_hb_ns = 0
        self._raw_count = 0
        self.corrupt_next = 0  # tests: flip a byte in this many of the next frames
        self.mute = False  # tests: stop answering and streaming (a hung unit)
        self.signal_valid = True  # tests: False, the telemetry receiver has lost its carrier
        self.received: list[c.Frame] = []  # every command, for wire-level tests
        self._stop = threading.Event()
        self._closed = False
        hw.take_inputs(self._on_tick_start)
        hw.after_tick(self._on_tick)
        self._thread = threading.Thread(target=self._run, name="io-unit-emulator", daemon=True)
        self._thread.start()

    # --- lifecycle ------------------------------------------------------------------

    def disconnect(self) -> None:
        """Pull the USB cable: close both ends, the host's reads fail."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._close_fds()

    def close(self) -> None:
        """Stop the thread and close the terminal."""
        self.disconnect()

    def _close_fds(self) -> None:
        # Under the hardware lock too: a tick reading the terminal must not see it closed
        # (or its fd number reused) halfway. Lock order as everywhere: hw.lock, then _wlock.
        with self.hw.lock, self._wlock:
            if self._closed:
                return
            self._closed = True
            for fd in (self._master, self._slave):
                try:
                    os.close(fd)
                except OSError:
                    pass

    # --- wire -----------------------------------------------------------------------

    def _send(self, msg_type: int, payload: bytes) -> None:
        if self.mute:
            return
        with self._wlock:
            if self._closed:
                return
            self._seq = (self._seq + 1) & 0xFF
            frame = c.encode(msg_type, self._seq, payload)
            if self.corrupt_next > 0:
                self.corrupt_next -= 1
                b = bytearray(frame)
                b[len(b) // 2] ^= 0x55 if b[len(b) // 2] != 0x55 else 0x0F
                frame = bytes(b)
            if self._resync:
                frame = b"\x00" + frame  # end the frame cut short before
            try:
                n = os.write(self._master, frame)
            except BlockingIOError:
                n = 0
            except OSError:
                return  # nobody reading (the host closed): the bytes are lost, as on a cable
            if n < len(frame):
                self.overruns += 1
                self._resync = n > 0
            else:
                self._resync = False

    def _run(self) -> None:
        # Between ticks (the host waiting for an ACK does not tick), this thread answers.
        while not self._stop.is_set():
            try:
                r, _, _ = select.select([self._master], [], [], 0.05)
            except (OSError, ValueError):
                return
            if r and not self._receive():
                return

    def _receive(self) -> bool:
        """Take in and act on all the host has sent; False once the terminal is gone.

        Called by the thread and first in every tick (``take_inputs``, before the devices
        act), both under the hardware's lock (one decoder, one order). Reading at the tick
        is what firmware does with its UART buffer at the start of the 1 kHz interrupt: a
        heartbeat or command the host sent before a tick counts at that tick, however late
        a busy machine would have woken the thread.
        """
        with self.hw.lock:
            while True:
                if self._closed:
                    return False
                try:
                    data = os.read(self._master, 4096)
                except BlockingIOError:
                    return True
                except (OSError, ValueError):
                    return False
                if not data:
                    return True
                for f in self._dec.feed(data):
                    self.received.append(f)
                    if not self.mute:
                        self._handle(f)
                if self._dec.crc_errors:
                    self._dec.crc_errors = 0
                    self._send(c.ERROR, c.ERROR_FMT.pack(c.E_CRC, 0, 0))

    def _ack(self, f: c.Frame) -> None:
        self._send(c.ACK, c.ACK_FMT.pack(f.type, f.seq, self._do))

    def _error(self, f: c.Frame, code: int) -> None:
        self._send(c.ERROR, c.ERROR_FMT.pack(code, f.type, f.seq))

    def _handle(self, f: c.Frame) -> None:
        with self.hw.lock:
            try:
                self._handle_locked(f)
            except struct.error:
                self._error(f, c.E_LENGTH)

    def _handle_locked(self, f: c.Frame) -> None:
        t = f.type
        if t == c.HELLO:
            payload = c.VERSION_FMT.pack(
                c.PROTOCOL_MAJOR, c.PROTOCOL_MINOR, *FIRMWARE, 3, 0,
                round(self.torque.sample_rate_hz), round(1 / self.hw.tick_s), self.hw.t_ns,
            )  # fmt: skip
            self._send(c.VERSION, payload)
        elif t == c.HEARTBEAT:
            (wd_ms,) = c.HEARTBEAT_FMT.unpack(f.payload)
            if wd_ms == 0:  # never "no watchdog": refused, and it feeds no armed watchdog
                self._error(f, c.E_RANGE)
                return
            self._wd_ms = wd_ms
            self._last_hb_ns = self.hw.t_ns
            if self._wd_state == c.WD_IDLE:
                self._wd_state = c.WD_ARMED
        elif t == c.STREAM:
            if len(f.payload) != 1:
                self._error(f, c.E_LENGTH)
                return
            self._stream = f.payload[0]
            self._ack(f)
        elif t == c.CLEAR:
            if self._wd_state == c.WD_TRIPPED:
                self._wd_state = c.WD_IDLE
            self._ack(f)
        elif t in (c.SET_DO, c.SET_DAC) and self._wd_state != c.WD_ARMED:
            # Outputs move only while a watchdog guards them: not after a trip until CLEAR,
            # nor before a HEARTBEAT has armed it.
            self._error(f, c.E_WATCHDOG if self._wd_state == c.WD_TRIPPED else c.E_NOT_ARMED)
        elif t == c.SET_DO:
            mask, value = c.SET_DO_FMT.unpack(f.payload)
            if mask >> c.N_DO:  # an output this unit does not have
                self._error(f, c.E_RANGE)
                return
            self._set_do((self._do & ~mask) | (value & mask))
            self._ack(f)
            if self._stream & c.STREAM_STATUS:
                self._status()  # 1.1: the inputs as they are once the outputs have changed
        elif t == c.SET_DAC:
            ch, volts = c.SET_DAC_FMT.unpack(f.payload)
            if ch != 0 or not (-10.0 <= volts <= 10.0):
                self._error(f, c.E_RANGE)
                return
            self._dac0 = volts
            if self.motor is not None:
                self.motor.set_speed_rpm(volts * self._rpm_per_v)
            self._ack(f)
        else:
            self._error(f, c.E_UNKNOWN_TYPE)

    def _set_do(self, do: int) -> None:
        rose = do & ~self._do
        self._do = do
        eng, rel = do >> DO_ENGAGE & 1, do >> DO_RELEASE & 1
        if eng and not rel:
            self.valve.engage()
        elif rel and not eng:
            self.valve.release()
        else:
            self.valve.vent()
        m = self.motor
        if m is not None:
            # The analog drive acts on edges: the reset input's rising edge clears its fault;
            # the enable input's rising edge enables it unless it is faulted, so after a
            # reset it needs a new edge (a drive never restarts on an input left high).
            if rose >> DO_DRIVE_RESET & 1:
                m.reset_fault()
            if not do >> DO_DRIVE_ENABLE & 1:
                m.disable()
            elif rose >> DO_DRIVE_ENABLE & 1 and not m.read().fault:
                m.enable()

    def _di(self) -> int:
        """The digital inputs: pressure switches, the analog drive's fault relay."""
        sensed = self.valve.sensed()
        di = (sensed == ValveState.ENGAGE) << DI_ENGAGED | (
            sensed == ValveState.RELEASE
        ) << DI_RELEASED
        if self.motor is not None and self.motor.read().fault:
            di |= 1 << DI_DRIVE_FAULT
        return di

    def _status(self) -> None:
        self._send(
            c.STATUS,
            c.STATUS_FMT.pack(self.hw.t_ns, self._do, self._di(), self._wd_state, 0, self._dac0),
        )

    def _send_block(
        self,
        msg_type: int,
        t0_ns: int,
        period_ns: int,
        channel: int,
        flags: int,
        values: np.ndarray,
    ) -> None:
        """Samples as blocks of at most MAX_SAMPLES each (the payload's limit)."""
        most = c.MAX_SAMPLES["h" if msg_type == c.ADC_BLOCK else "i"]
        for k in range(0, len(values), most):
            part = values[k : k + most]
            self._send(
                msg_type,
                c.block_payload(
                    t0_ns + k * period_ns, period_ns, channel, flags, part.tobytes(), len(part)
                ),
            )

    # --- the 1 kHz interrupt ----------------------------------------------------------

    def _on_tick_start(self, t_ns: int) -> None:
        self._receive()

    def _on_tick(self, t_ns: int) -> None:
        if self._wd_state == c.WD_ARMED and t_ns - self._last_hb_ns > self._wd_ms * 1_000_000:
            self._wd_state = c.WD_TRIPPED
            self._set_do(SAFE_DO)
            self._dac0 = 0.0
            if self.motor is not None:
                self.motor.set_speed_rpm(0.0)
        s = self._stream
        if not s or self._closed:
            self.torque.sample_voltage()  # the ADC runs anyway; unread samples are gone
            self.encoder._read_counts()
            return
        if s & c.STREAM_ADC:
            v = self.torque.sample_voltage()
            if len(v):
                codes = np.clip(np.round(v.values / c.ADC_LSB_V), -32768, 32767).astype("<i2")
                # The sample period, not the tick over the samples: a block that a dropout
                # has cut short still has its samples 1/rate apart.
                per = round(1e9 / self.torque.sample_rate_hz)
                flags = c.BLOCK_SIGNAL_VALID if self.signal_valid else 0
                self._send_block(c.ADC_BLOCK, int(v.t_ns[0]), per, 0, flags, codes)
            if self.motor is not None:
                st = self.motor.read()
                for ch, x in (
                    (1, st.speed_rpm / self._rpm_per_v),
                    (2, st.torque_nm / self._nm_per_v),
                ):
                    code = max(-32768, min(32767, round(x / c.ADC_LSB_V)))
                    self._send(
                        c.ADC_BLOCK,
                        c.block_payload(t_ns, self.hw.tick_ns, ch, 1, struct.pack("<h", code), 1),
                    )
        if s & c.STREAM_COUNTER:
            t, counts = self.encoder._read_counts()
            if len(t):
                raw = (counts & 0xFFFFFFFF).astype(np.uint32).astype("<i4", casting="unsafe")
                self._send_block(c.COUNTER_BLOCK, int(t[0]), self.hw.tick_ns, 0, 0, raw)
        if s & c.STREAM_STATUS:
            self._status()
