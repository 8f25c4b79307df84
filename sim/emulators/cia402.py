"""A CiA 402 drive on a python-can virtual bus, in front of the simulated motor.

A canopen ``LocalNode`` serves the drive's object dictionary (drivers.cia402) by SDO and
keeps its NMT state; this class adds the drive: the CiA 402 state machine on the
controlword, the profile-velocity setpoint into SimMotorSpeedController, TPDOs from the
simulated motor after every hardware tick, EMCYs on faults.

Time: the bench clock steps the hardware. First in each tick (``take_inputs``, before
the simulated motor's ramp) the emulator takes every frame waiting on its bus, so a
command the host sent before the tick acts in that tick; between ticks a thread polls
the bus every ``poll_s`` so that SDO transfers and state changes (which the host waits
for) are answered while nobody ticks. Both run under ``hw.lock``: no frame is
half-handled when a tick starts.
"""

from __future__ import annotations

import math
import struct
import threading
from collections import deque
from dataclasses import dataclass

import can
import canopen
from canopen.sdo.exceptions import SdoAbortedError

from drivers import cia402 as d
from sim.devices import SimHardware, SimMotorSpeedController

NMT_OPERATIONAL = 5
SYNC_COB = 0x080
VELOCITY_WINDOW_RPM = 10.0  # target reached (statusword bit 10) within this


@dataclass(slots=True)
class _Tpdo:
    cob_id: int
    trans_type: int
    event_ticks: int
    entries: list[tuple[int, int, int]]  # index, subindex, bits
    last: bytes | None = None
    ticks: int = 0
    syncs: int = 0


@dataclass(slots=True)
class _Rpdo:
    entries: list[tuple[int, int, int]]
    size: int


class Cia402Emulator:
    """A CiA 402 profile-velocity drive on ``can.Bus(interface="virtual", channel=...)``."""

    def __init__(
        self,
        hw: SimHardware,
        motor: SimMotorSpeedController,
        *,
        channel: str,
        node_id: int = 1,
        poll_s: float = 0.0005,
    ) -> None:
        self.hw = hw
        self.motor = motor
        self.channel = channel
        self.node_id = node_id
        self._poll_s = poll_s
        self.rated_torque_nm = motor.max_torque_nm
        od = d.object_dictionary(
            node_id, rated_torque_nm=self.rated_torque_nm, max_speed_rpm=motor.max_speed_rpm
        )
        self.node = canopen.LocalNode(node_id, od)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.network = canopen.Network(self.bus)  # no notifier: the emulator takes frames
        self.network.add_node(self.node)
        self.node.add_read_callback(self._on_read)
        self.node.add_write_callback(self._on_write)
        self.state = d.SWITCH_ON_DISABLED
        self._cw = 0
        self._error_code = 0
        self._tpdos: list[_Tpdo] = []
        self._rpdos: dict[int, _Rpdo] = {}
        self.mute = False  # tests: a drive that stopped answering (takes frames, says nothing)
        # Heartbeat consumer (0x1016:1, CiA 301): the host's node and timeout, the hardware
        # time of its last heartbeat, and whether this silence has been acted on (0x6007).
        self._hb_host = 0
        self._hb_timeout_ns = 0
        self._hb_last_ns: int | None = None
        self._hb_lost = False
        self.heartbeat_losses = 0
        self.received: deque[can.Message] = deque(maxlen=4096)  # for wire-level tests
        self.bad_frames = 0
        self._closed = False
        self._stop = threading.Event()
        with hw.lock:
            self.node.nmt.send_command(0x81)  # reset: boot-up message
            self.node.nmt.send_command(0x80)  # -> pre-operational
        hw.take_inputs(self._before_tick)
        hw.after_tick(self._after_tick)
        self._thread = threading.Thread(target=self._run, name="cia402-emulator", daemon=True)
        self._thread.start()

    # --- lifecycle ------------------------------------------------------------------

    def close(self) -> None:
        """Stop the thread and leave the bus (the hardware hooks then do nothing)."""
        self._stop.set()
        self._thread.join(timeout=2.0)
        with self.hw.lock:
            if not self._closed:
                self._closed = True
                self.bus.shutdown()

    def disconnect(self) -> None:
        """Pull the drive's CAN connector: it neither hears nor says anything from now."""
        self.close()

    def inject_fault(self, code: int = 0x2310) -> None:
        """Trip the drive (default: continuous over-current); EMCY and statusword follow."""
        with self.hw.lock:
            self.motor.inject_fault(code)
            self._check_fault()

    def send_raw(self, can_id: int, data: bytes, **kw: bool) -> None:
        """Put any frame on the bus (tests: corrupt or unexpected frames, error frames)."""
        self.bus.send(can.Message(arbitration_id=can_id, data=data, **kw))

    @property
    def nmt_state(self) -> int:
        """The node's NMT state code (5 operational, 127 pre-operational, 4 stopped)."""
        return int(self.node.nmt._state)

    # --- frames in ------------------------------------------------------------------

    def _run(self) -> None:
        while not self._stop.wait(self._poll_s):
            with self.hw.lock:
                self._drain()

    def _before_tick(self, t_ns: int) -> None:
        self._drain()

    def _drain(self) -> None:
        if self._closed:
            return
        for _ in range(4096):
            try:
                msg = self.bus.recv(0.0)
            except can.CanError:
                return
            if msg is None:
                return
            self.received.append(msg)
            if not self.mute:
                self._dispatch(msg)

    def _dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            self.bad_frames += 1
            return
        cid = msg.arbitration_id
        operational = self.nmt_state == NMT_OPERATIONAL
        rp = self._rpdos.get(cid)
        if rp is not None:
            if not operational:
                return  # PDOs only count in operational
            if len(msg.data) != rp.size:
                self.bad_frames += 1
                return
            off = 0
            for index, sub, bits in rp.entries:
                n = bits // 8
                try:
                    self.node.set_data(index, sub, bytes(msg.data[off : off + n]))
                except SdoAbortedError:
                    self.bad_frames += 1
                off += n
            self._send_changed()
            return
        if cid == SYNC_COB and operational:
            self._on_sync()
            return
        if self._hb_host and cid == d.HEARTBEAT_COB + self._hb_host:
            self._hb_last_ns = self.hw.t_ns  # monitoring starts at the first one (CiA 301)
            self._hb_lost = False
            return
        before = self.nmt_state
        try:
            self.network.notify(cid, msg.data, msg.timestamp)
        except (struct.error, ValueError, IndexError):  # a malformed NMT or SDO frame
            self.bad_frames += 1
            return
        after = self.nmt_state
        if after != before:
            self._on_nmt(after)
        elif operational:
            self._send_changed()

    def _on_nmt(self, state: int) -> None:
        if state == 0:  # reset node / communication: boot again, drive off
            self._set_state(d.SWITCH_ON_DISABLED)
            self.node.nmt.send_command(0x81)
            self.node.nmt.send_command(0x80)
        elif state == NMT_OPERATIONAL:
            self._load_pdos()
            self._send_changed(force=True)

    # --- object dictionary ----------------------------------------------------------

    def _on_read(self, index: int, subindex: int, od: object) -> int | None:
        if index == d.STATUSWORD:
            return self._statusword()
        if index == d.VELOCITY_ACTUAL:
            return round(self.hw.out.motor_rad_s * 30.0 / math.pi / d.RPM_PER_UNIT)
        if index == d.TORQUE_ACTUAL:
            st = self.motor.read()
            v = round(st.torque_nm / self.rated_torque_nm * d.PER_MILLE)
            return max(-32768, min(32767, v))
        if index == d.ERROR_CODE:
            return self._error_code
        if index == d.ERROR_REGISTER:
            return 0x01 if self.state == d.FAULT else 0
        if index == d.MODES_DISPLAY:
            return int.from_bytes(
                self.node.get_data(d.MODES_OF_OPERATION, 0), "little", signed=True
            )
        return None

    def _on_write(self, index: int, subindex: int, od: object, data: bytes) -> None:
        if index == d.CONTROLWORD:
            (cw,) = struct.unpack("<H", data)
            self._controlword(cw)
        elif index == d.TARGET_VELOCITY:
            (v,) = struct.unpack("<i", data)
            if self.state == d.OPERATION_ENABLED:
                self._apply_target(v)
        elif index == d.MODES_OF_OPERATION:
            if struct.unpack("<b", data)[0] != d.PROFILE_VELOCITY:
                raise SdoAbortedError(0x06090030)  # value range exceeded: only mode 3
        elif index == d.MAX_TORQUE:
            (pm,) = struct.unpack("<H", data)
            nm = min(pm / d.PER_MILLE * self.rated_torque_nm, self.motor.max_torque_nm)
            self.motor.set_torque_limit_nm(nm)
        elif index == d.HEARTBEAT_TIME:
            raise SdoAbortedError(0x08000020)  # heartbeat producer not emulated
        elif index == d.CONSUMER_HEARTBEAT and subindex == 1:
            (v,) = struct.unpack("<I", data)
            self._hb_host, self._hb_timeout_ns = (v >> 16) & 0x7F, (v & 0xFFFF) * 1_000_000
            self._hb_last_ns, self._hb_lost = None, False
        elif index == d.ABORT_CONNECTION:
            (code,) = struct.unpack("<h", data)
            if code not in (0, 1, 2, 3):
                raise SdoAbortedError(0x06090030)  # value range exceeded

    def _apply_target(self, units: int) -> None:
        # Beyond the max profile velocity the drive limits, as a real one does.
        top = min(self._u32(d.MAX_PROFILE_VELOCITY) * d.RPM_PER_UNIT, self.motor.max_speed_rpm)
        self.motor.set_speed_rpm(max(-top, min(top, units * d.RPM_PER_UNIT)))

    def _u32(self, index: int, sub: int = 0) -> int:
        return int.from_bytes(self.node.get_data(index, sub), "little")

    def _target_units(self) -> int:
        return int.from_bytes(self.node.get_data(d.TARGET_VELOCITY, 0), "little", signed=True)

    # --- CiA 402 state machine ------------------------------------------------------

    def _controlword(self, cw: int) -> None:
        prev, self._cw = self._cw, cw
        s = self.state
        if s in (d.FAULT, d.FAULT_REACTION):
            if cw & d.CW_FAULT_RESET and not prev & d.CW_FAULT_RESET:  # rising edge
                self.motor.reset_fault()
                self._error_code = 0
                self.node.emcy.reset()
                self._set_state(d.SWITCH_ON_DISABLED)
            return
        new = s
        if not cw & 0x02:  # disable voltage
            new = d.SWITCH_ON_DISABLED
        elif not cw & 0x04:  # quick stop
            new = d.QUICK_STOP if s == d.OPERATION_ENABLED else d.SWITCH_ON_DISABLED
        elif cw & 0x07 == 0x06:  # shutdown
            if s in (d.SWITCH_ON_DISABLED, d.SWITCHED_ON, d.OPERATION_ENABLED, d.READY):
                new = d.READY
        elif cw & 0x0F == 0x07:  # switch on (or disable operation)
            if s in (d.READY, d.OPERATION_ENABLED, d.SWITCHED_ON):
                new = d.SWITCHED_ON
        elif cw & 0x0F == 0x0F and s == d.SWITCHED_ON:  # enable operation
            new = d.OPERATION_ENABLED
        elif cw & 0x0F == 0x0F and s == d.QUICK_STOP:
            # Back to operation enabled only with a quick-stop option code of 5-8 (CiA 402
            # transition 16); 0-4 finish the ramp and go to switch-on disabled.
            code = int.from_bytes(self.node.get_data(d.QUICK_STOP_OPTION, 0), "little")
            if 5 <= code <= 8:
                new = d.OPERATION_ENABLED
        self._set_state(new)

    def _set_state(self, new: str) -> None:
        old = self.state
        if new == old:
            return
        if new == d.OPERATION_ENABLED:
            self.motor.enable()  # bumpless: the ramp starts at the actual speed
            self._apply_target(self._target_units())
        elif new == d.QUICK_STOP:
            self.motor.set_speed_rpm(0.0)
        elif old in (d.OPERATION_ENABLED, d.QUICK_STOP):
            self.motor.disable()
        self.state = new

    def _check_fault(self) -> None:
        st = self.motor.read()
        if st.fault and self.state != d.FAULT:
            self.state = d.FAULT
            self.motor.disable()
            self._error_code = st.fault_code
            if self.nmt_state != 4 and not self._closed:
                self.node.emcy.send(st.fault_code, 0x01)
            self._send_changed()

    def _statusword(self) -> int:
        sw = d.STATE_BITS[self.state] | d.SW_VOLTAGE_ENABLED | d.SW_REMOTE
        if self.state == d.OPERATION_ENABLED:
            act = self.hw.out.motor_rad_s * 30.0 / math.pi
            if abs(act - self._target_units() * d.RPM_PER_UNIT) <= VELOCITY_WINDOW_RPM:
                sw |= d.SW_TARGET_REACHED
        return sw

    # --- frames out -----------------------------------------------------------------

    def _load_pdos(self) -> None:
        """Read the PDO configuration the host wrote (or the defaults) from the OD."""
        self._tpdos, self._rpdos = [], {}
        tick_ms = self.hw.tick_s * 1e3
        for com, mapping, is_tx in ((0x1400, 0x1600, False), (0x1800, 0x1A00, True)):
            for k in range(2):
                cob = self._u32(com + k, 1)
                if cob & 0x80000000:
                    continue
                n = self.node.get_data(mapping + k, 0)[0]
                entries = []
                for j in range(1, n + 1):
                    e = self._u32(mapping + k, j)
                    entries.append((e >> 16, (e >> 8) & 0xFF, e & 0xFF))
                if is_tx:
                    ev = self._u32(com + k, 5) & 0xFFFF
                    self._tpdos.append(
                        _Tpdo(
                            cob & 0x7FF,
                            self.node.get_data(com + k, 2)[0],
                            max(1, round(ev / tick_ms)) if ev else 0,
                            entries,
                        )
                    )
                else:
                    self._rpdos[cob & 0x7FF] = _Rpdo(entries, sum(b for *_x, b in entries) // 8)

    def _payload(self, p: _Tpdo) -> bytes:
        return b"".join(self.node.get_data(i, s)[: b // 8] for i, s, b in p.entries)

    def _send_changed(self, *, force: bool = False) -> None:
        """Event-driven TPDOs (type 254/255) whose data changed: the change-of-state event."""
        if self.mute or self._closed or self.nmt_state != NMT_OPERATIONAL:
            return
        for p in self._tpdos:
            if p.trans_type >= 254:
                data = self._payload(p)
                if force or data != p.last:
                    self._tx(p, data)

    def _tx(self, p: _Tpdo, data: bytes) -> None:
        p.last, p.ticks = data, 0
        try:
            self.network.send_message(p.cob_id, data)
        except can.CanError:
            pass  # nobody listening: the frame is lost, as on a bus without a host

    def _on_sync(self) -> None:
        for p in self._tpdos:
            if 1 <= p.trans_type <= 240:
                p.syncs += 1
                if p.syncs >= p.trans_type:
                    p.syncs = 0
                    self._tx(p, self._payload(p))

    def _check_heartbeat(self, t_ns: int) -> None:
        """The host's heartbeat overdue: EMCY 0x8130, then the reaction of 0x6007."""
        last = self._hb_last_ns
        if not self._hb_timeout_ns or last is None or self._hb_lost:
            return
        if t_ns - last <= self._hb_timeout_ns:
            return
        self._hb_lost = True
        self.heartbeat_losses += 1
        code = int.from_bytes(self.node.get_data(d.ABORT_CONNECTION, 0), "little", signed=True)
        if self.nmt_state != 4 and not self.mute:
            self.node.emcy.send(d.HEARTBEAT_ERROR, 0x10)  # communication error
        if code == 1:  # fault
            self.state = d.FAULT
            self.motor.disable()
            self._error_code = d.HEARTBEAT_ERROR
        elif code == 2:  # disable voltage
            self._set_state(d.SWITCH_ON_DISABLED)
        elif code == 3 and self.state == d.OPERATION_ENABLED:  # quick stop: ramp to zero
            self._set_state(d.QUICK_STOP)
        elif code == 3:
            self._set_state(d.SWITCH_ON_DISABLED)
        self._send_changed()

    def _after_tick(self, t_ns: int) -> None:
        if self._closed:
            return
        self._check_fault()
        self._check_heartbeat(t_ns)
        if self.state == d.QUICK_STOP and abs(self.hw.out.motor_rad_s) < 1.0:
            self._set_state(d.SWITCH_ON_DISABLED)
        if self.mute or self.nmt_state != NMT_OPERATIONAL:
            return
        for p in self._tpdos:
            if p.trans_type < 254:
                continue
            p.ticks += 1
            data = self._payload(p)
            if data != p.last or (p.event_ticks and p.ticks >= p.event_ticks):
                self._tx(p, data)
