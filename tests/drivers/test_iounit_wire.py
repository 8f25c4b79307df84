"""The I/O unit driver against its emulator on a pseudo-terminal: frames, errors, faults."""

from __future__ import annotations

import io
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest
import serial

from calibration.transfer import LinearCalibration
from drivers.base import ValveState
from drivers.errors import DeviceRejected, DeviceTimeout, LinkLost
from drivers.iounit import codec as c
from drivers.iounit.unit import IoEncoder, IoTorqueSensor, IoUnit, IoValve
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


@pytest.fixture
def link() -> Iterator[Link]:
    hw = SimHardware(Plant(), seed=3)
    cal = LinearCalibration()
    valve = SimPneumaticValve(hw)
    emu = IoUnitEmulator(
        hw,
        torque=SimTorqueSensor(hw, cal),
        encoder=SimEncoder(hw),
        valve=valve,
        motor=SimMotorSpeedController(hw),
    )
    unit = IoUnit(emu.port, hw.now_ns, timeout_s=0.3, link_timeout_s=0.3)
    try:
        unit.connect()
        yield Link(hw, emu, unit, valve)
    finally:
        unit.close()
        emu.close()


def _ticks(link: Link, n: int) -> None:
    for _ in range(n):
        link.hw.tick()
        link.unit.service()


def test_connect_sends_hello_clear_heartbeat_stream(link: Link) -> None:
    types = [f.type for f in link.emu.received]
    assert types[:4] == [c.HELLO, c.CLEAR, c.HEARTBEAT, c.STREAM]
    assert link.emu.received[3].payload == bytes((0x07,))
    assert link.unit.version is not None and link.unit.version.protocol == (1, 0)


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
