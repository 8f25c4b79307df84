"""The CiA 402 driver against its emulator on a python-can virtual bus: frames, states, faults."""

from __future__ import annotations

import itertools
import math
import struct
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

import can
import pytest

from drivers import cia402 as d
from drivers.errors import BusOff, DeviceRejected, DeviceTimeout, DriveFault
from sim.devices import RPM, SimHardware, SimMotorSpeedController
from sim.emulators.cia402 import Cia402Emulator
from sim.simulate import Plant

_CH = itertools.count()
NODE = 1
NMT, RPDO1, TPDO1, TPDO2, EMCY = 0x000, 0x201, 0x181, 0x281, 0x081
SDO_RX, SDO_TX = 0x601, 0x581


@dataclass
class Link:
    hw: SimHardware
    motor: SimMotorSpeedController
    emu: Cia402Emulator
    drv: d.Cia402Motor
    sniff: can.BusABC  # a third node on the bus: sees every frame of host and drive

    def frames(self, can_id: int | None = None) -> list[tuple[int, bytes]]:
        out = []
        while (m := self.sniff.recv(0.0)) is not None:
            if can_id is None or m.arbitration_id == can_id:
                out.append((m.arbitration_id, bytes(m.data)))
        return out

    def ticks(self, n: int) -> None:
        for _ in range(n):
            self.hw.tick()
            self.drv.service()


@contextmanager
def _linked(**drv_kw: float) -> Iterator[Link]:
    """A drive emulator, the driver connected to it, and a sniffer, on a fresh bus."""
    hw = SimHardware(Plant(topology="rig", synchronizer="unilateral", motor_rpm=0.0))
    motor = SimMotorSpeedController(hw)
    ch = f"wire-{next(_CH)}"
    emu = Cia402Emulator(hw, motor, channel=ch, node_id=NODE)
    sniff = can.Bus(interface="virtual", channel=ch)
    drv = d.Cia402Motor(hw.now_ns, interface="virtual", channel=ch, node_id=NODE, **drv_kw)  # type: ignore[arg-type]
    try:
        drv.connect()
        yield Link(hw, motor, emu, drv, sniff)
    finally:
        drv.close()
        emu.close()
        sniff.shutdown()
    assert not emu._thread.is_alive()


@pytest.fixture
def link() -> Iterator[Link]:
    with _linked(timeout_s=0.2) as lk:
        yield lk


def cws(frames: list[tuple[int, bytes]]) -> list[int]:
    return [struct.unpack_from("<H", data)[0] for cid, data in frames if cid == RPDO1]


def test_connect_preop_mapping_mode_then_nmt_start(link: Link) -> None:
    f = link.frames()
    assert f[0] == (NMT, bytes((0x80, NODE)))  # pre-operational first
    start = f.index((NMT, bytes((0x01, NODE))))
    sdo = [data for cid, data in f[:start] if cid == SDO_RX]
    # expedited download of 0x6060:00 = 3 (profile velocity), one byte
    assert bytes((0x2F, 0x60, 0x60, 0x00, 3, 0, 0, 0)) in sdo
    # TPDO2 (0x1A01) mapping entry 1 = 0x606C:00, 32 bits
    assert bytes((0x23, 0x01, 0x1A, 0x01, 0x20, 0x00, 0x6C, 0x60)) in sdo
    assert any(cid == TPDO1 for cid, _ in f[start:])  # the drive answers with its statusword
    assert link.emu.nmt_state == 5
    assert link.drv.state == d.SWITCH_ON_DISABLED
    assert link.drv.rated_torque_nm == pytest.approx(link.motor.max_torque_nm)


def test_enable_walks_the_state_machine(link: Link) -> None:
    link.frames()
    link.drv.enable()
    f = link.frames()
    assert cws(f) == [d.CW_SHUTDOWN, d.CW_SWITCH_ON, d.CW_ENABLE_OPERATION]
    states = [d.state_of(struct.unpack_from("<H", x)[0]) for cid, x in f if cid == TPDO1]
    assert states == [d.READY, d.SWITCHED_ON, d.OPERATION_ENABLED]
    assert link.emu.state == d.OPERATION_ENABLED and link.motor.read().enabled
    link.ticks(1)
    assert link.drv.read().enabled
    link.drv.enable()  # already enabled: nothing on the wire
    assert cws(link.frames()) == []


def test_target_velocity_frame_acts_in_the_next_tick(link: Link) -> None:
    link.drv.enable()
    link.frames()
    link.drv.set_speed_rpm(300.0)
    assert link.frames(RPDO1) == [(RPDO1, struct.pack("<Hi", 0x0F, 3000))]  # 0.1 rpm units
    link.ticks(1)
    assert link.motor.setpoint_rpm == 300.0
    link.ticks(400)
    st = link.drv.read()
    assert st.speed_rpm == pytest.approx(link.hw.out.motor_rad_s * RPM, abs=0.06)
    assert st.torque_nm == pytest.approx(link.motor.read().torque_nm, abs=0.06)
    assert st.speed_rpm > 250.0  # spun up (the rig loop overshoots; physics, not the wire)


def test_a_setpoint_ramps_in_the_next_tick_whoever_takes_the_frame_in(link: Link) -> None:
    # The emulator's thread takes frames between ticks, and the tick takes what the thread
    # has not. Either way the drive's ramp must act on the new setpoint in the next tick,
    # or a run's trajectory would hang on thread timing (and differ on a busy machine).
    link.drv.enable()
    step = 2000.0 * link.hw.tick_s  # the drive's ramp per tick
    start = link.motor._ramp_rpm
    link.emu._stop.set()
    link.emu._thread.join(timeout=2.0)
    assert not link.emu._thread.is_alive()
    link.drv.set_speed_rpm(start + 100.0)
    link.ticks(1)  # only the tick took the frame in
    assert link.motor._ramp_rpm == pytest.approx(start + step)
    link.drv.set_speed_rpm(start - 100.0)
    with link.hw.lock:
        link.emu._drain()  # what the thread does between ticks
    link.ticks(1)
    assert link.motor._ramp_rpm == pytest.approx(start)


def test_tpdo2_once_per_tick(link: Link) -> None:
    link.frames()
    link.ticks(10)
    assert len(link.frames(TPDO2)) == 10


def test_disable_and_torque_limit(link: Link) -> None:
    link.drv.enable()
    link.frames()
    link.drv.set_torque_limit_nm(40.0)
    assert (SDO_RX, bytes((0x2B, 0x72, 0x60, 0x00)) + struct.pack("<H", 400) + b"\0\0") in (
        link.frames()
    )
    assert link.motor.torque_limit_nm == pytest.approx(40.0)
    link.drv.disable()
    assert cws(link.frames()) == [d.CW_SHUTDOWN]
    assert link.drv.state == d.READY and not link.motor.read().enabled


def test_fault_emcy_and_reset(link: Link) -> None:
    link.drv.enable()
    link.frames()
    link.emu.inject_fault(0x2310)
    link.ticks(1)
    st = link.drv.read()
    assert st.fault and not st.enabled and st.fault_code == 0x2310
    emcy = link.frames(EMCY)
    assert emcy and struct.unpack_from("<H", emcy[0][1])[0] == 0x2310
    with pytest.raises(DriveFault) as e:
        link.drv.enable()
    assert e.value.code == 0x2310
    link.drv.reset_fault()
    f = link.frames()
    assert cws(f)[-2:] == [0x00, d.CW_FAULT_RESET]  # bit 7 low, then its rising edge
    assert (EMCY, bytes(8)) in f  # error reset
    assert link.drv.state == d.SWITCH_ON_DISABLED
    link.drv.enable()
    assert link.drv.read().enabled and not link.drv.read().fault


def test_sdo_abort_is_rejected_with_its_code(link: Link) -> None:
    with pytest.raises(DeviceRejected) as e:
        link.drv._sdo_write(d.MODES_OF_OPERATION, 1)  # profile position: not this drive
    assert e.value.code == 0x06090030


def test_timeout_when_the_drive_stops_answering(link: Link) -> None:
    link.emu.mute = True
    t0 = time.monotonic()
    with pytest.raises(DeviceTimeout, match="ready to switch on"):
        link.drv.enable()
    assert time.monotonic() - t0 < 1.0
    link.hw.tick()
    link.hw.tick()
    for _ in range(60):  # 60 ms of bench time without TPDO2: stale, not a silent zero
        link.hw.tick()
    with pytest.raises(DeviceTimeout, match="TPDO2"):
        link.drv.read()
    with pytest.raises(DeviceTimeout):
        link.drv.set_torque_limit_nm(10.0)  # SDO: no reply


def test_corrupt_and_unexpected_frames_are_counted_not_used(link: Link) -> None:
    link.ticks(2)
    good = link.drv.read()
    link.emu.send_raw(TPDO2, b"\x01\x02")  # short TPDO2
    link.emu.send_raw(TPDO1, b"\x27")  # short TPDO1
    link.emu.send_raw(0x1234567, b"\x00", is_extended_id=True)
    link.drv.service()
    assert link.drv.bad_frames == 3
    assert link.drv.read().speed_rpm == good.speed_rpm
    assert link.drv.state == d.SWITCH_ON_DISABLED
    # towards the drive: a short RPDO and a garbage SDO request change nothing
    link.sniff.send(can.Message(arbitration_id=RPDO1, data=b"\x0f\x00\x00", is_extended_id=False))
    link.sniff.send(can.Message(arbitration_id=SDO_RX, data=b"\xff", is_extended_id=False))
    link.ticks(1)
    assert link.emu.bad_frames == 1 and link.emu.state == d.SWITCH_ON_DISABLED
    link.drv.enable()  # the link still works
    assert link.drv.read().enabled


def test_error_frame_bus_off_raises(link: Link) -> None:
    link.emu.send_raw(0x40, bytes(8), is_error_frame=True)  # SocketCAN CAN_ERR_BUSOFF class
    with pytest.raises(BusOff):
        link.drv.service()


def test_drive_disconnected_times_out(link: Link) -> None:
    link.emu.disconnect()
    with pytest.raises(DeviceTimeout):
        link.drv.enable()


def test_host_adapter_gone_is_bus_off() -> None:
    hw = SimHardware(Plant(topology="rig", synchronizer="unilateral", motor_rpm=0.0))
    ch = f"wire-{next(_CH)}"
    emu = Cia402Emulator(hw, SimMotorSpeedController(hw), channel=ch)
    bus = can.Bus(interface="virtual", channel=ch)
    drv = d.Cia402Motor(hw.now_ns, bus=bus, timeout_s=0.2)
    try:
        drv.connect()
        bus.shutdown()  # the USB adapter is pulled
        with pytest.raises(BusOff):
            drv.set_speed_rpm(100.0)
        with pytest.raises(BusOff):
            drv.read()
    finally:
        drv.close()
        emu.close()
        bus.shutdown()


def test_no_bus_is_bus_off() -> None:
    drv = d.Cia402Motor(lambda: 0, interface="socketcan", channel="nosuchcan9")
    with pytest.raises(BusOff, match="nosuchcan9"):
        drv.connect()


def test_statusword_decoding() -> None:
    assert d.state_of(0x0250) == d.SWITCH_ON_DISABLED
    assert d.state_of(0x0231) == d.READY
    assert d.state_of(0x0233) == d.SWITCHED_ON
    assert d.state_of(0x0637) == d.OPERATION_ENABLED
    assert d.state_of(0x0217) == d.QUICK_STOP
    assert d.state_of(0x0218) == d.FAULT
    assert d.state_of(0x021F) == d.FAULT_REACTION
    assert math.isclose(d.RPM_PER_UNIT, 0.1)


HOST = 127
HEARTBEAT = 0x700 + HOST


def test_connect_sets_the_drives_heartbeat_consumer_and_its_reaction() -> None:
    with _linked() as lk:
        f = lk.frames()
    sdo = [data for cid, data in f if cid == SDO_RX]
    # 0x1016:01 = host 127 << 16 | 250 ms; 0x6007 = 3 (quick stop)
    assert bytes((0x23, 0x16, 0x10, 0x01, 250, 0, HOST, 0)) in sdo
    assert bytes((0x2B, 0x07, 0x60, 0x00, 3, 0, 0, 0)) in sdo
    assert bytes((0x2B, 0x5A, 0x60, 0x00, 2, 0, 0, 0)) in sdo  # 0x605A = 2: stay off after
    assert (HEARTBEAT, b"\x05") not in f  # none before the motor is to turn


def test_the_host_sends_its_heartbeat_from_enable_on_every_quarter_timeout(link: Link) -> None:
    link.ticks(500)  # connected, not enabled: the drive is not watching yet
    assert link.frames(HEARTBEAT) == []
    link.drv.enable()
    f = link.frames()
    first_cw = next(i for i, (cid, _) in enumerate(f) if cid == RPDO1)
    assert f.index((HEARTBEAT, b"\x05")) < first_cw  # the heartbeat before the first command
    link.ticks(1000)  # 1 s of hardware time, 1 ms ticks
    beats = link.frames(HEARTBEAT)
    # Due 62.5 ms (a quarter of 250 ms) after the last, sent at the next tick: every 63 ms.
    assert beats == [(HEARTBEAT, b"\x05")] * (1000 // 63)


def test_a_silent_host_gets_the_motor_quick_stopped_by_the_drive(link: Link) -> None:
    # A killed process, a hung loop, a pulled cable: the host says nothing, the hardware
    # goes on. After the 250 ms consumer timeout the drive stops the motor itself.
    link.drv.enable()
    link.drv.set_speed_rpm(1500.0)
    link.ticks(1500)  # at speed, heartbeats going
    assert link.motor.read().speed_rpm == pytest.approx(1500.0, abs=20.0)
    assert link.emu.heartbeat_losses == 0
    link.frames()
    for _ in range(180):  # 180 ms (+ < 63 since the last beat): nothing happens yet
        link.hw.tick()
    assert link.emu.state == d.OPERATION_ENABLED and link.emu.heartbeat_losses == 0
    for _ in range(100):  # past the timeout: quick stop, ramping down
        link.hw.tick()
    assert link.emu.heartbeat_losses == 1 and link.emu.state == d.QUICK_STOP
    # The host comes back after its stall and sends its setpoint (controlword 0x0F): with
    # the quick-stop option code 2 that connect() set, the drive stays in its quick stop.
    link.drv.set_speed_rpm(1500.0)
    link.hw.tick()
    assert link.emu.state != d.OPERATION_ENABLED
    for _ in range(3000):
        link.hw.tick()
    assert link.emu.heartbeat_losses == 1
    assert link.emu.state == d.SWITCH_ON_DISABLED  # quick stop ramp done, then off
    assert abs(link.motor.read().speed_rpm) < 10.0 and not link.motor.read().enabled
    emcy = [data for cid, data in link.frames(EMCY)]
    assert emcy and struct.unpack_from("<H", emcy[0])[0] == d.HEARTBEAT_ERROR
    link.drv.service()
    assert not link.drv.read().enabled  # the host sees the drive off when it comes back


def test_close_switches_the_consumer_off_so_a_clean_exit_is_no_lost_host(link: Link) -> None:
    link.drv.enable()
    link.drv.set_speed_rpm(300.0)
    link.ticks(300)
    link.drv.disable()
    link.ticks(50)
    link.frames()
    link.drv.close()
    f = link.frames()
    sdo = [data for cid, data in f if cid == SDO_RX]
    assert bytes((0x23, 0x16, 0x10, 0x01, 0, 0, 0, 0)) in sdo  # 0x1016:01 = 0: not watching
    for _ in range(1000):  # 1 s after the host went: four consumer timeouts
        link.hw.tick()
    assert link.emu.heartbeat_losses == 0
    assert link.frames(EMCY) == []


def test_close_of_an_enabled_drive_switches_it_off_first(link: Link) -> None:
    # close() without disable() (a path where that failed): the shutdown controlword goes
    # out, and the heartbeat consumer is switched off only once the drive says it is off.
    link.drv.enable()
    link.drv.set_speed_rpm(300.0)
    link.ticks(1500)
    assert link.emu.state == d.OPERATION_ENABLED
    link.frames()
    link.drv.close()
    f = link.frames()
    assert d.CW_SHUTDOWN in cws(f)
    assert link.emu.state != d.OPERATION_ENABLED
    sdo = [data for cid, data in f if cid == SDO_RX]
    assert bytes((0x23, 0x16, 0x10, 0x01, 0, 0, 0, 0)) in sdo
    for _ in range(2000):
        link.hw.tick()
    assert not link.motor.read().enabled


def test_close_of_a_host_that_never_enabled_writes_nothing(link: Link) -> None:
    link.ticks(100)
    link.frames()
    link.drv.close()
    assert [cid for cid, _ in link.frames() if cid == SDO_RX] == []  # the drive never watched


def test_heartbeat_off_configures_nothing() -> None:
    with _linked(heartbeat_timeout_s=0) as lk:
        lk.ticks(300)
        f = lk.frames()
    assert not any(cid == HEARTBEAT for cid, _ in f)
    assert not any(data[1:3] == bytes((0x16, 0x10)) for cid, data in f if cid == SDO_RX)
    with pytest.raises(ValueError, match="host_node_id"):
        d.Cia402Motor(lambda: 0, interface="virtual", channel="x", node_id=5, host_node_id=5)


def test_every_wait_keeps_the_rigs_other_heartbeats_going() -> None:
    # On a rig the I/O unit's heartbeat must not stop while a drive's state change is
    # waited for (its watchdog would take that for a dead host).
    calls: list[int] = []
    with _linked(idle=lambda: calls.append(1)) as lk:  # type: ignore[arg-type]
        lk.drv.enable()
    assert calls  # called while the three state changes were awaited
