"""The I/O unit driver against its emulator on a pseudo-terminal: frames, errors, faults."""

from __future__ import annotations

import io
import math
import struct
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np
import pytest
import serial

from calibration.transfer import LinearCalibration
from drivers.base import ENCODER_CPR, ValveState
from drivers.errors import CrcError, DeviceRejected, DeviceTimeout, DriveFault, LinkLost
from drivers.iounit import codec as c
from drivers.iounit.unit import (
    ANALOG_DRIVE_FAULT_INPUT,
    CRC_ERRORS_TO_FAIL,
    DI_DRIVE_FAULT,
    AnalogMotorController,
    IoEncoder,
    IoTorqueSensor,
    IoUnit,
    IoValve,
)
from sim.devices import (
    SimEncoder,
    SimHardware,
    SimMotorSpeedController,
    SimPneumaticValve,
    SimTorqueSensor,
)
from sim.emulators.iounit import IoUnitEmulator
from sim.simulate import Plant


@dataclass
class Link:
    hw: SimHardware
    emu: IoUnitEmulator
    unit: IoUnit
    sim_valve: SimPneumaticValve
    sim_motor: SimMotorSpeedController  # the analog drive behind DAC 0, DO 2/3, DI 2
    sim_encoder: SimEncoder


@contextmanager
def _emulated(*, connect: bool = True, sample_rate_hz: float = 10_000.0) -> Iterator[Link]:
    """A unit emulated in front of simulated devices on the default Plant (vehicle, turning)."""
    hw = SimHardware(Plant(), seed=3)
    valve, motor, encoder = SimPneumaticValve(hw), SimMotorSpeedController(hw), SimEncoder(hw)
    torque = SimTorqueSensor(hw, LinearCalibration(), sample_rate_hz=sample_rate_hz)
    emu = IoUnitEmulator(hw, torque=torque, encoder=encoder, valve=valve, motor=motor)
    unit = IoUnit(emu.port, hw.now_ns, timeout_s=0.3, link_timeout_s=0.3)
    try:
        if connect:
            unit.connect()
        yield Link(hw, emu, unit, valve, motor, encoder)
    finally:
        unit.close()
        emu.close()


@pytest.fixture
def link() -> Iterator[Link]:
    with _emulated() as lk:
        yield lk


def _ticks(link: Link, n: int) -> None:
    for _ in range(n):
        link.hw.tick()
        link.unit.service()


def test_connect_sends_hello_clear_heartbeat_stream(link: Link) -> None:
    types = [f.type for f in link.emu.received]
    assert types[:4] == [c.HELLO, c.CLEAR, c.HEARTBEAT, c.STREAM]
    assert link.emu.received[3].payload == bytes((0x07,))
    assert link.unit.version is not None and link.unit.version.protocol == (1, 1)


def test_valve_command_is_set_do_with_mask_and_is_acked(link: Link) -> None:
    v = IoValve(link.unit)
    v.engage()
    f = link.emu.received[-1]
    assert (f.type, f.payload) == (c.SET_DO, bytes((0x03, 0x01)))
    v.release()
    assert link.emu.received[-1].payload == bytes((0x03, 0x02))
    _ticks(link, 80)
    assert v.sensed() == ValveState.RELEASE


def test_samples_arrive_timestamped_on_the_bench_clock(link: Link) -> None:
    ts = IoTorqueSensor(link.unit, LinearCalibration(), link.hw.now_ns)
    enc = IoEncoder(link.unit, link.hw.now_ns)
    _ticks(link, 20)
    link.unit.service()
    bt, et = [ts.read().t_ns], [enc.read().t_ns]
    b_t, e_t = np.concatenate(bt), np.concatenate(et)
    assert len(b_t) == 200 and len(e_t) == 20
    assert b_t[-1] == link.hw.t_ns and e_t[-1] == link.hw.t_ns
    assert (b_t[1:] - b_t[:-1] == 100_000).all()
    assert ts.health().ok and enc.health().ok


def test_every_ticks_frames_are_in_when_the_host_services_that_tick(link: Link) -> None:
    # The bench clock runs the emulated unit's tick in the host's thread, and the host reads
    # right after. What the tick wrote must be there at once: a pseudo-terminal keeps
    # bytes in a kernel buffer that only a read's poll is sure to flush (TIOCINQ is not),
    # and a host that saw them a few ms late would act on data a hundred ticks old.
    enc = IoEncoder(link.unit, link.hw.now_ns)
    late = []
    for _ in range(3000):
        link.hw.tick()
        link.unit.service()
        st = link.unit.status
        counts = enc.read()
        if st is None or st.t_ns != link.hw.t_ns or counts.t_ns[-1:].tolist() != [link.hw.t_ns]:
            late.append(link.hw.t_ns)
    assert late == []


def test_a_port_without_a_descriptor_waits_with_timed_reads(
    link: Link, monkeypatch: pytest.MonkeyPatch
) -> None:
    # pyserial on Windows has no fileno() to poll: the unit falls back to in_waiting and a
    # read with a 2 ms timeout, as before the pseudo-terminal fix. Commands still get
    # their ACKs and the stream still arrives (TIOCINQ may lag a pty, so within a bound).
    def no_fileno(self: serial.Serial) -> int:
        raise io.UnsupportedOperation("fileno")

    monkeypatch.setattr(serial.Serial, "fileno", no_fileno)
    unit = IoUnit(link.emu.port, link.hw.now_ns, timeout_s=0.3, link_timeout_s=0.3)
    try:
        assert unit._fd is None and unit._ser.timeout == pytest.approx(0.002)
        link.unit.close()
        unit.connect()
        IoValve(unit).engage()
        assert link.sim_valve.commanded == ValveState.ENGAGE
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            link.hw.tick()
            unit.service()
            if unit.status is not None and unit.status.t_ns >= 50 * link.hw.tick_ns:
                break
        assert unit.status is not None and unit.status.t_ns >= 50 * link.hw.tick_ns
    finally:
        unit.close()


def test_dac_out_of_range_is_an_error_reply(link: Link) -> None:
    with pytest.raises(DeviceRejected) as e:
        link.unit.command(c.SET_DAC, c.SET_DAC_FMT.pack(0, 12.0))
    assert e.value.code == c.E_RANGE


def test_corrupt_frame_is_counted_and_shows_as_dropout(link: Link) -> None:
    ts = IoTorqueSensor(link.unit, LinearCalibration(), link.hw.now_ns)
    _ticks(link, 5)
    ts.read()
    link.emu.corrupt_next = 1  # the next ADC block
    _ticks(link, 5)
    ts.read()
    assert link.unit.crc_errors == 1
    assert link.unit.lost_frames == 1
    assert ts.health().dropout_count == 1


def test_mute_unit_times_out_then_link_lost(link: Link) -> None:
    link.emu.mute = True
    with pytest.raises(DeviceTimeout):
        IoValve(link.unit).engage()
    with pytest.raises(LinkLost):
        link.unit.service()  # nothing for longer than link_timeout_s


def test_disconnect_is_link_lost(link: Link) -> None:
    link.emu.disconnect()
    with pytest.raises(LinkLost):
        for _ in range(50):
            link.unit.service()
            IoValve(link.unit).engage()


def test_missing_heartbeat_trips_watchdog_to_safe_state(link: Link) -> None:
    IoValve(link.unit).engage()
    for _ in range(400):  # 0.4 s of hardware time, no service(): no heartbeat
        link.hw.tick()
    assert link.sim_valve.commanded == ValveState.RELEASE
    # The host learns of the trip from the unit's STATUS, once, as a lost link.
    with pytest.raises(LinkLost, match="watchdog tripped"):
        _ticks(link, 30)  # drain what queued up while nobody read (the rest was an overrun)
    assert link.unit.status is not None and link.unit.status.watchdog == c.WD_TRIPPED
    _ticks(link, 5)  # reported once: the safe state that follows still has its link
    # The unit holds the valve released: the host's release is already done ...
    IoValve(link.unit).release()
    # ... but anything else is refused until CLEAR.
    with pytest.raises(DeviceRejected) as e:
        IoValve(link.unit).engage()
    assert e.value.code == c.E_WATCHDOG
    link.unit.command(c.CLEAR, b"")
    link.unit.heartbeat()
    IoValve(link.unit).engage()
    assert link.sim_valve.commanded == ValveState.ENGAGE


def test_heartbeat_counts_at_the_next_tick_however_late_the_unit_thread_wakes(
    link: Link,
) -> None:
    # The emulated unit's watchdog runs on bench time, which runs many times faster than
    # the wall clock. Its tick reads the host's frames itself (as firmware drains its UART
    # in the interrupt), so a starved reader thread cannot make heartbeats arrive late.
    link.emu._stop.set()
    link.emu._thread.join(timeout=2.0)
    assert not link.emu._thread.is_alive()
    before = link.sim_valve.commanded
    _ticks(link, 1000)  # 1 s of bench time, 4 watchdog periods
    assert link.unit.status is not None and link.unit.status.watchdog == c.WD_ARMED
    assert link.sim_valve.commanded == before  # never dropped to the safe state


def test_host_stall_longer_than_the_link_timeout_is_not_a_lost_link(link: Link) -> None:
    _ticks(link, 10)
    time.sleep(0.4)  # the host stalls (a slow disk, a busy machine): link_timeout_s is 0.3
    # The unit's next frames are a little late on the wire; the host listens before judging.
    late = threading.Timer(0.05, link.hw.tick)
    late.start()
    try:
        link.unit.service()
    finally:
        late.join()
    assert link.unit.last_counter_ns >= link.hw.t_ns - link.hw.tick_ns


def test_a_new_session_after_the_last_hosts_close_can_command(link: Link) -> None:
    # Closing stops the heartbeat: the unit trips and holds its outputs safe. The next
    # session on the same unit (a real unit outlives the host process) clears it at connect.
    link.unit.close()
    for _ in range(400):
        link.hw.tick()
    assert link.emu._wd_state == c.WD_TRIPPED
    second = IoUnit(link.emu.port, link.hw.now_ns, timeout_s=0.3, link_timeout_s=0.3)
    try:
        second.connect()
        for _ in range(20):
            link.hw.tick()
            second.service()  # no stale trip reported against this session
        IoValve(second).engage()
        assert link.sim_valve.commanded == ValveState.ENGAGE
    finally:
        second.close()


# --- CRC, counter, signal valid ----------------------------------------------------------


def test_a_run_of_corrupt_frames_is_a_crc_error(link: Link) -> None:
    # A few bad frames are dropped and counted (a dropout); a good frame ends the run.
    link.emu.corrupt_next = CRC_ERRORS_TO_FAIL - 1
    _ticks(link, 5)
    assert 0 < link.unit.crc_errors < CRC_ERRORS_TO_FAIL
    # A run of them and the link is not trusted any more: a typed error, not silence.
    link.emu.corrupt_next = 4 * CRC_ERRORS_TO_FAIL
    with pytest.raises(CrcError, match="frames in a row failed their CRC"):
        _ticks(link, 10)


def test_the_counter_unwraps_across_the_32_bit_wrap(link: Link) -> None:
    # The counter is an i32 on the wire. Start the count just below 2^31 (an offset in the
    # simulated counter) and let the shaft turn it past: the wire wraps to -2^31, the host's
    # count goes on.
    start = 2**31 - 300
    link.sim_encoder.inject_glitch(start)
    enc = IoEncoder(link.unit, link.hw.now_ns)
    blocks = []
    for _ in range(40):
        _ticks(link, 1)
        blocks.append(enc.read().values)
    counts = np.concatenate(blocks)
    assert counts[0] < 2**31 < counts[-1]  # it did cross the wrap
    assert (np.diff(counts) > 0).all() and (np.diff(counts) < 100).all()
    true = math.floor(link.hw.out.encoder_angle_rad * (ENCODER_CPR / (2.0 * math.pi))) + start
    assert enc.counts == true
    assert enc.speed_rpm == pytest.approx(link.hw.out.encoder_rad_s * 30 / math.pi, abs=5)
    assert enc.health().ok and enc.health().glitch_count == 0


def test_signal_valid_cleared_is_a_dropout_then_stale(link: Link) -> None:
    # The receiver's status line low (no carrier): the unit still sends ADC 0 blocks, without
    # the signal-valid flag, and the host must not take their voltage for torque.
    ts = IoTorqueSensor(link.unit, LinearCalibration(), link.hw.now_ns)
    _ticks(link, 5)
    ts.read()
    assert ts.health().ok
    link.emu.signal_valid = False
    _ticks(link, 5)
    assert len(ts.read()) == 0
    assert not ts.health().stale  # 5 ms: within stale_after_s (10 ms)
    _ticks(link, 10)
    assert len(ts.read()) == 0
    assert ts.health().stale
    link.emu.signal_valid = True
    _ticks(link, 2)
    assert len(ts.read()) == 20
    h = ts.health()
    assert h.dropout_count == 1 and not h.stale


def test_a_tick_of_more_samples_than_a_block_holds_goes_as_several_blocks() -> None:
    # 200 kHz: 200 samples a tick, more than one ADC block's 112. The unit splits them.
    assert c.MAX_SAMPLES["h"] < 200
    with _emulated(sample_rate_hz=200_000.0) as lk:
        ts = IoTorqueSensor(lk.unit, LinearCalibration(), lk.hw.now_ns, sample_rate_hz=200_000.0)
        _ticks(lk, 3)
        b = ts.read()
        assert len(b) == 600 and (np.diff(b.t_ns) == 5_000).all()
        assert b.t_ns[-1] == lk.hw.t_ns and ts.health().dropout_count == 0


# --- the analog motor transport -----------------------------------------------------------


def test_analog_motor_setpoint_enable_and_outputs_off_after_a_watchdog_trip(link: Link) -> None:
    m = AnalogMotorController(link.unit)
    m.enable()
    f = link.emu.received[-1]
    assert (f.type, f.payload) == (c.SET_DO, bytes((0x04, 0x04)))  # DO 2 only
    assert link.sim_motor.read().enabled
    m.set_speed_rpm(1234.5)
    f = link.emu.received[-1]
    assert (f.type, f.payload) == (c.SET_DAC, bytes((0,)) + struct.pack("<f", 1.2345))
    assert link.sim_motor.setpoint_rpm == pytest.approx(1234.5, abs=1e-3)  # 1000 rpm/V
    _ticks(link, 5)
    st = m.read()
    assert st.enabled and not st.fault
    assert st.speed_rpm == pytest.approx(link.sim_motor.read().speed_rpm, abs=0.5)  # ADC 1
    for _ in range(400):  # no heartbeat for 0.4 s: the watchdog (0.25 s) trips
        link.hw.tick()
    with pytest.raises(LinkLost, match="watchdog tripped"):
        _ticks(link, 30)
    st_unit = link.unit.status
    assert st_unit is not None and st_unit.watchdog == c.WD_TRIPPED
    assert st_unit.do & 0x04 == 0 and st_unit.dac0_v == 0.0  # enable off, setpoint 0 V
    assert not link.sim_motor.read().enabled and link.sim_motor.setpoint_rpm == 0.0
    assert not m.read().enabled
    m.set_speed_rpm(0.0)  # the safe state's commands: refused, but already done
    m.disable()
    with pytest.raises(DeviceRejected) as e:
        m.enable()
    assert e.value.code == c.E_WATCHDOG


def test_analog_drive_fault_shows_on_its_input_and_latches(link: Link) -> None:
    m = AnalogMotorController(link.unit)
    m.enable()
    _ticks(link, 3)
    link.sim_motor.inject_fault(0x2310)  # the drive trips: it gives no code, its relay drops
    _ticks(link, 1)
    assert link.unit.status is not None and link.unit.status.di >> DI_DRIVE_FAULT & 1
    st = m.read()
    assert st.fault and not st.enabled and st.fault_code == ANALOG_DRIVE_FAULT_INPUT
    with pytest.raises(DriveFault):
        m.enable()
    link.sim_motor.reset_fault()  # the relay closes again by itself ...
    _ticks(link, 2)
    assert not link.unit.status.di >> DI_DRIVE_FAULT & 1
    assert m.read().fault  # ... the fault stays latched until reset_fault()


def test_analog_drive_fault_reset_is_a_pulse_on_do3(link: Link) -> None:
    m = AnalogMotorController(link.unit)
    m.enable()
    _ticks(link, 3)
    link.sim_motor.inject_fault(0x2310)
    _ticks(link, 1)
    assert m.read().fault
    n = len(link.emu.received)
    m.reset_fault()  # no tick meanwhile: the STATUS after each SET_DO shows the input
    sent = [(f.type, f.payload) for f in link.emu.received[n:]]
    # Reset up with enable off (the drive stays disabled until enable()), then down.
    assert sent == [(c.SET_DO, bytes((0x0C, 0x08))), (c.SET_DO, bytes((0x08, 0x00)))]
    assert not link.sim_motor.read().fault  # the unit's output reset the drive
    st = m.read()
    assert not st.fault and st.fault_code == 0 and not st.enabled
    m.enable()
    _ticks(link, 2)
    assert m.read().enabled and link.sim_motor.read().enabled


def test_analog_drive_reset_times_out_while_the_fault_input_stays(
    link: Link, monkeypatch: pytest.MonkeyPatch
) -> None:
    m = AnalogMotorController(link.unit, reset_timeout_s=0.1)
    link.sim_motor.inject_fault(0x2310)
    _ticks(link, 1)
    monkeypatch.setattr(link.sim_motor, "reset_fault", lambda: None)  # the cause remains
    with pytest.raises(DeviceTimeout, match="analog drive fault input"):
        m.reset_fault()
    assert m.read().fault


def test_a_status_follows_each_set_do(link: Link) -> None:
    # Protocol 1.1: the unit reports its inputs once more right after acting on a SET_DO,
    # so a host can see an input follow an output without waiting for the next 1 ms STATUS.
    IoValve(link.unit).engage()
    link.unit.wait_inputs(lambda _di: True, "STATUS after the SET_DO", 0.3)  # no tick
    assert link.unit.status is not None and link.unit.status.do == 0x01


# --- power-up, watchdog 0, outputs beyond the defined ones --------------------------------


def test_the_unit_powers_up_with_every_output_off_and_moves_none_until_armed() -> None:
    with _emulated(connect=False) as lk:
        assert lk.sim_valve.commanded == ValveState.VENT  # both solenoids off
        assert not lk.sim_motor.read().enabled
        lk.unit.command(c.STREAM, bytes((c.STREAM_STATUS,)))
        _ticks(lk, 1)
        st = lk.unit.status
        assert st is not None and (st.do, st.dac0_v, st.watchdog) == (0, 0.0, c.WD_IDLE)
        for cmd, payload in (
            (c.SET_DO, c.SET_DO_FMT.pack(0x01, 0x01)),
            (c.SET_DAC, c.SET_DAC_FMT.pack(0, 1.0)),
        ):
            with pytest.raises(DeviceRejected) as e:
                lk.unit.command(cmd, payload)
            assert e.value.code == c.E_NOT_ARMED
        assert lk.sim_valve.commanded == ValveState.VENT
        lk.unit.heartbeat()  # armed: outputs now move, under the watchdog
        IoValve(lk.unit).engage()
        assert lk.sim_valve.commanded == ValveState.ENGAGE


def test_a_heartbeat_of_0_ms_is_refused_and_feeds_no_watchdog(link: Link) -> None:
    with pytest.raises(ValueError, match="watchdog_s"):
        IoUnit(link.emu.port, link.hw.now_ns, watchdog_s=0.0004)  # 0 ms on the wire
    IoValve(link.unit).engage()
    for k in range(400):
        if k % 50 == 0:
            with pytest.raises(DeviceRejected) as e:
                link.unit.command(c.HEARTBEAT, c.HEARTBEAT_FMT.pack(0))
            assert e.value.code == c.E_RANGE
        link.hw.tick()
    # "0" did not mean "no watchdog": the last valid heartbeat's 250 ms ran out.
    assert link.sim_valve.commanded == ValveState.RELEASE


def test_set_do_beyond_the_defined_outputs_is_refused_and_changes_nothing(link: Link) -> None:
    IoValve(link.unit).engage()
    with pytest.raises(DeviceRejected) as e:
        link.unit.command(c.SET_DO, c.SET_DO_FMT.pack(0x13, 0x12))  # DO 4 does not exist
    assert e.value.code == c.E_RANGE
    _ticks(link, 1)
    assert link.unit.status is not None and link.unit.status.do == 0x01
    assert link.sim_valve.commanded == ValveState.ENGAGE
