"""The motor speed controller as a CANopen CiA 402 drive in profile-velocity mode.

``Cia402Motor`` talks to one drive over python-can with the ``canopen`` package: it puts
the node in pre-operational, checks the device profile, writes its PDO mapping by SDO,
selects profile velocity (0x6060 = 3), starts the node (NMT) and walks the CiA 402 state
machine (shutdown 0x06 -> switch on 0x07 -> enable operation 0x0F; fault reset on a
rising edge of controlword bit 7). Controlword and target velocity go out in RPDO1;
statusword comes in TPDO1 (on change), actual velocity and torque in TPDO2 (cyclic).

Frames are taken in by the caller's thread (``service()``, ``read()`` and every wait),
not by a notifier thread: a read then sees every frame that reached the adapter before
it, which keeps the emulated rig tick-accurate and leaves no thread behind. Every wait
has a deadline: DeviceTimeout, BusOff, DriveFault (with the CiA 402 error code) or
DeviceRejected (SDO abort code) instead of a hang or a silent zero.

Scaling (docs/drivers.md): velocity objects in 0.1 rpm (INTEGER32), torque objects in
per mille of the rated torque 0x6076 (which the drive reports in mNm).
"""

from __future__ import annotations

import math
import queue
import struct
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import can
import canopen
from canopen import objectdictionary as odm
from canopen.emcy import EMCY_STRUCT
from canopen.sdo.exceptions import SdoAbortedError, SdoCommunicationError

from drivers.base import MotorSpeedController, MotorStatus, NowNs
from drivers.errors import (
    BusOff,
    DeviceError,
    DeviceRejected,
    DeviceTimeout,
    DriveFault,
    ProtocolError,
)

# --- objects -------------------------------------------------------------------------

DEVICE_TYPE = 0x1000
ERROR_REGISTER = 0x1001
CONSUMER_HEARTBEAT = 0x1016  # sub 1: host node id << 16 | timeout in ms
HEARTBEAT_TIME = 0x1017
ABORT_CONNECTION = 0x6007  # the drive's reaction to a lost host (heartbeat timeout)
QUICK_STOP_OPTION = 0x605A  # 2: quick-stop ramp, then switch-on disabled (stays off)
ERROR_CODE = 0x603F
CONTROLWORD = 0x6040
STATUSWORD = 0x6041
MODES_OF_OPERATION = 0x6060
MODES_DISPLAY = 0x6061
VELOCITY_ACTUAL = 0x606C
MAX_TORQUE = 0x6072
RATED_TORQUE = 0x6076
TORQUE_ACTUAL = 0x6077
MAX_PROFILE_VELOCITY = 0x607F
TARGET_VELOCITY = 0x60FF

PROFILE_VELOCITY = 3
ABORT_QUICK_STOP = 3  # 0x6007 = 3: quick stop (ramp to zero, then switch-on disabled)
HEARTBEAT_COB = 0x700  # + node id; one byte, the NMT state (0x05: operational)
HEARTBEAT_ERROR = 0x8130  # EMCY: life guard or heartbeat error
CIA402_PROFILE = 402  # low 16 bits of the device type
RPM_PER_UNIT = 0.1  # velocity objects are in 0.1 rpm
PER_MILLE = 1000.0  # torque objects are in per mille of the rated torque

# --- controlword commands and statusword states (CiA 402, Table 30 / Figure 6) ---------

CW_DISABLE_VOLTAGE = 0x0000
CW_SHUTDOWN = 0x0006
CW_SWITCH_ON = 0x0007
CW_ENABLE_OPERATION = 0x000F
CW_FAULT_RESET = 0x0080

NOT_READY = "not ready to switch on"
SWITCH_ON_DISABLED = "switch on disabled"
READY = "ready to switch on"
SWITCHED_ON = "switched on"
OPERATION_ENABLED = "operation enabled"
QUICK_STOP = "quick stop active"
FAULT_REACTION = "fault reaction active"
FAULT = "fault"

# (mask, value, state); the first match wins.
_SW_STATES = (
    (0x4F, 0x00, NOT_READY),
    (0x4F, 0x40, SWITCH_ON_DISABLED),
    (0x6F, 0x21, READY),
    (0x6F, 0x23, SWITCHED_ON),
    (0x6F, 0x27, OPERATION_ENABLED),
    (0x6F, 0x07, QUICK_STOP),
    (0x4F, 0x0F, FAULT_REACTION),
    (0x4F, 0x08, FAULT),
)
STATE_BITS = {s: v for _m, v, s in _SW_STATES}
SW_VOLTAGE_ENABLED = 0x0010
SW_REMOTE = 0x0200
SW_TARGET_REACHED = 0x0400


def state_of(statusword: int) -> str:
    """The CiA 402 state a statusword shows."""
    for mask, value, state in _SW_STATES:
        if statusword & mask == value:
            return state
    return NOT_READY


# --- the PDO mapping the driver writes (and the emulator's defaults) ----------------------

# (PDO number, objects mapped); byte-aligned, so the frames are plain structs.
RPDO_MAP = {1: ((CONTROLWORD, 16), (TARGET_VELOCITY, 32))}
TPDO_MAP = {
    1: ((STATUSWORD, 16), (MODES_DISPLAY, 8)),
    2: ((VELOCITY_ACTUAL, 32), (TORQUE_ACTUAL, 16)),
}
TPDO_EVENT_TIMER_MS = {1: 10, 2: 1}  # TPDO1 also on every change of the statusword
RPDO1 = struct.Struct("<Hi")
TPDO1 = struct.Struct("<Hb")
TPDO2 = struct.Struct("<ih")
EVENT_DRIVEN = 255


def cob_rpdo(n: int, node_id: int) -> int:
    """Predefined connection set COB-ID of RPDO n."""
    return 0x100 + 0x100 * n + node_id


def cob_tpdo(n: int, node_id: int) -> int:
    """Predefined connection set COB-ID of TPDO n."""
    return 0x080 + 0x100 * n + node_id


def _var(
    name: str, index: int, sub: int, dtype: int, access: str, default: int = 0
) -> odm.ODVariable:
    v = odm.ODVariable(name, index, sub)
    v.data_type = dtype
    v.access_type = access
    v.default = default
    return v


def object_dictionary(
    node_id: int = 1, *, rated_torque_nm: float = 100.0, max_speed_rpm: float = 9000.0
) -> odm.ObjectDictionary:
    """The drive's object dictionary: the objects both ends use, with CiA 402 defaults.

    The host uses it for names, types and the PDO mapping; the emulator's LocalNode
    serves it (its defaults are the drive's factory settings).
    """
    od = odm.ObjectDictionary()
    od.node_id = node_id
    u8, u16, u32 = odm.UNSIGNED8, odm.UNSIGNED16, odm.UNSIGNED32
    i8, i16, i32 = odm.INTEGER8, odm.INTEGER16, odm.INTEGER32
    for v in (
        _var("Device type", DEVICE_TYPE, 0, u32, "const", 0x00020000 | CIA402_PROFILE),
        _var("Error register", ERROR_REGISTER, 0, u8, "ro"),
        _var("Producer heartbeat time", HEARTBEAT_TIME, 0, u16, "rw"),
        _var("Abort connection option code", ABORT_CONNECTION, 0, i16, "rw", 1),
        _var("Quick stop option code", QUICK_STOP_OPTION, 0, i16, "rw", 2),
        _var("Error code", ERROR_CODE, 0, u16, "ro"),
        _var("Controlword", CONTROLWORD, 0, u16, "rw"),
        _var("Statusword", STATUSWORD, 0, u16, "ro", STATE_BITS[SWITCH_ON_DISABLED]),
        _var("Modes of operation", MODES_OF_OPERATION, 0, i8, "rw", PROFILE_VELOCITY),
        _var("Modes of operation display", MODES_DISPLAY, 0, i8, "ro", PROFILE_VELOCITY),
        _var("Velocity actual value", VELOCITY_ACTUAL, 0, i32, "ro"),
        _var("Max torque", MAX_TORQUE, 0, u16, "rw", 1000),
        _var("Motor rated torque", RATED_TORQUE, 0, u32, "ro", round(rated_torque_nm * 1000)),
        _var("Torque actual value", TORQUE_ACTUAL, 0, i16, "ro"),
        _var(
            "Max profile velocity",
            MAX_PROFILE_VELOCITY,
            0,
            u32,
            "rw",
            round(max_speed_rpm / RPM_PER_UNIT),
        ),
        _var("Target velocity", TARGET_VELOCITY, 0, i32, "rw"),
    ):
        od.add_object(v)
    hb = odm.ODArray("Consumer heartbeat time", CONSUMER_HEARTBEAT)
    hb.add_member(_var("Number of entries", CONSUMER_HEARTBEAT, 0, u8, "const", 1))
    hb.add_member(_var("Consumer heartbeat time 1", CONSUMER_HEARTBEAT, 1, u32, "rw"))
    od.add_object(hb)
    for kind, com, mapping, maps, cob in (
        ("RPDO", 0x1400, 0x1600, RPDO_MAP, cob_rpdo),
        ("TPDO", 0x1800, 0x1A00, TPDO_MAP, cob_tpdo),
    ):
        for n in (1, 2):
            rec = odm.ODRecord(f"{kind}{n} communication parameter", com + n - 1)
            rec.add_member(_var("Highest sub-index supported", com + n - 1, 0, u8, "const", 5))
            valid = 0 if n in maps else 0x80000000
            rec.add_member(_var("COB-ID", com + n - 1, 1, u32, "rw", cob(n, node_id) | valid))
            rec.add_member(_var("Transmission type", com + n - 1, 2, u8, "rw", EVENT_DRIVEN))
            rec.add_member(_var("Inhibit time", com + n - 1, 3, u16, "rw"))
            rec.add_member(
                _var(
                    "Event timer", com + n - 1, 5, u16, "rw",
                    TPDO_EVENT_TIMER_MS.get(n, 0) if kind == "TPDO" else 0,
                )
            )  # fmt: skip
            od.add_object(rec)
            arr = odm.ODRecord(f"{kind}{n} mapping parameter", mapping + n - 1)
            entries = maps.get(n, ())
            arr.add_member(
                _var("Number of mapped objects", mapping + n - 1, 0, u8, "rw", len(entries))
            )
            for k in range(1, 9):
                ent = entries[k - 1] if k <= len(entries) else (0, 0)
                arr.add_member(
                    _var(f"Mapping entry {k}", mapping + n - 1, k, u32, "rw", ent[0] << 16 | ent[1])
                )
            od.add_object(arr)
    return od


# --- the driver ----------------------------------------------------------------------


class _PumpedResponses(queue.Queue[bytes]):
    """The SDO client's response queue, filled by pumping the bus in the waiting thread.

    canopen's SdoClient waits on ``responses.get(timeout=...)``; with no notifier thread
    nobody else would fill it. ``empty()`` drops stale replies and answers True, so the
    client keeps this queue instead of swapping in a plain one.
    """

    def __init__(self, pump: Callable[[float], int]) -> None:
        super().__init__()
        self._pump = pump

    def get(self, block: bool = True, timeout: float | None = None) -> bytes:
        deadline = time.monotonic() + (timeout if timeout is not None else 1.0)
        while True:
            try:
                return super().get(block=False)
            except queue.Empty:
                pass
            left = deadline - time.monotonic()
            if not block or left <= 0:
                raise queue.Empty
            self._pump(min(left, 0.01))

    def empty(self) -> bool:
        with self.mutex:
            self.queue.clear()
        return True


class Cia402Motor(MotorSpeedController):
    """A CiA 402 drive in profile-velocity mode on a CAN bus (see the module docstring)."""

    def __init__(
        self,
        now_ns: NowNs,
        *,
        node_id: int = 1,
        interface: str = "socketcan",
        channel: str | None = None,
        bitrate: int = 500_000,
        bus: can.BusABC | None = None,
        name: str = "motor",
        max_speed_rpm: float = 9000.0,
        max_torque_nm: float | None = None,
        timeout_s: float = 0.25,
        stale_after_s: float = 0.05,
        heartbeat_timeout_s: float = 0.25,
        host_node_id: int = 127,
        idle: Callable[[], None] | None = None,
    ) -> None:
        super().__init__(name, max_speed_rpm=max_speed_rpm, max_torque_nm=max_torque_nm or 0.0)
        if not 1 <= node_id <= 127:
            raise ValueError(f"{name}: node_id = {node_id!r}: must be in 1..127")
        if not 1 <= host_node_id <= 127 or host_node_id == node_id:
            raise ValueError(
                f"{name}: host_node_id = {host_node_id!r}: must be in 1..127, not the drive's"
            )
        if heartbeat_timeout_s and not 0.01 <= heartbeat_timeout_s <= 65.535:
            raise ValueError(
                f"{name}: heartbeat_timeout_s = {heartbeat_timeout_s!r}: must be 0 (off) or "
                "0.01..65.535 s"
            )
        # The host's heartbeat, sent from the loop's service() (so a hung loop stops it as
        # surely as a killed process), at a quarter of the time the drive waits for it.
        self._hb_timeout_ms = round(heartbeat_timeout_s * 1000)
        self._hb_period_ns = round(heartbeat_timeout_s * 1e9 / 4)
        self._hb_sent_ns: int | None = None
        self.host_node_id = host_node_id
        # Called in every wait (a state change, an SDO reply): what else must keep going
        # meanwhile, such as the I/O unit's heartbeat on the same rig.
        self._idle = idle
        self._now_ns = now_ns
        self.node_id = node_id
        self._iface, self._channel, self._bitrate = interface, channel, bitrate
        self._bus = bus
        self._own_bus = bus is None
        self._max_torque_arg = max_torque_nm
        self._timeout_s = timeout_s
        self._stale_ns = round(stale_after_s * 1e9)
        self._net: canopen.Network | None = None
        self._node: canopen.RemoteNode | None = None
        self.rated_torque_nm = math.nan
        self._cw = CW_DISABLE_VOLTAGE
        self._target = 0
        self._sw: int | None = None
        self._mode: int | None = None
        self._speed = math.nan
        self._torque = math.nan
        self._t_act: int | None = None  # bench time of the last TPDO2
        self._t_connect = 0
        self._emcy_code = 0
        self._fault_code = 0
        self.bad_frames = 0  # PDOs of the wrong length, remote or extended frames
        self.error_frames = 0
        self.emcy_log: list[tuple[int, int]] = []  # (code, error register)
        self._closed = False

    # --- connection -----------------------------------------------------------------

    def connect(self) -> None:
        """Open the bus, configure the drive (SDO), select profile velocity, start it (NMT)."""
        if self._bus is None:
            try:
                self._bus = can.Bus(
                    interface=self._iface, channel=self._channel, bitrate=self._bitrate
                )
            except (can.CanError, OSError, ValueError, ImportError) as e:
                raise BusOff(
                    self.name, f"cannot open CAN {self._iface}:{self._channel}: {e}"
                ) from e
        net = canopen.Network(self._bus)  # no connect(): no notifier thread, we pump
        node = canopen.RemoteNode(self.node_id, object_dictionary(self.node_id))
        net.add_node(node)
        node.sdo.responses = _PumpedResponses(self._pump)
        node.sdo.RESPONSE_TIMEOUT = self._timeout_s
        node.sdo.MAX_RETRIES = 1
        self._net, self._node = net, node
        net.subscribe(cob_tpdo(1, self.node_id), self._on_tpdo1)
        net.subscribe(cob_tpdo(2, self.node_id), self._on_tpdo2)
        net.subscribe(0x80 + self.node_id, self._on_emcy)
        self._nmt(0x80)  # pre-operational: no PDOs while the mapping changes
        dt = self._sdo_read(DEVICE_TYPE)
        if dt & 0xFFFF != CIA402_PROFILE:
            raise ProtocolError(self.name, f"device type 0x{dt:08x} is not a CiA 402 drive")
        self.rated_torque_nm = self._sdo_read(RATED_TORQUE) / 1000.0
        if not self.rated_torque_nm > 0:
            raise ProtocolError(self.name, "rated torque 0x6076 is 0")
        top = self._sdo_read(MAX_TORQUE) * self.rated_torque_nm / PER_MILLE
        self.max_torque_nm = self._max_torque_arg or top
        self._torque_limit_nm = min(top, self.max_torque_nm)
        self._map_pdos(node)
        if self._hb_timeout_ms:
            # The drive stops the motor itself (quick stop) when the host's heartbeat stops:
            # a killed process, a hung loop or a pulled cable, whatever the host can do.
            self._sdo_write(
                CONSUMER_HEARTBEAT, (self.host_node_id << 16) | self._hb_timeout_ms, sub=1
            )
            self._sdo_write(ABORT_CONNECTION, ABORT_QUICK_STOP)
            # ... and after it the drive stays off: the host's next controlword (it comes
            # back after a stall) must not take it out of the quick stop again.
            self._sdo_write(QUICK_STOP_OPTION, 2)
        self._sdo_write(MODES_OF_OPERATION, PROFILE_VELOCITY)
        mode = self._sdo_read(MODES_DISPLAY, signed=True)
        if mode != PROFILE_VELOCITY:
            raise ProtocolError(self.name, f"drive shows mode {mode}, not profile velocity (3)")
        self._t_connect = self._now_ns()
        self._nmt(0x01)  # operational
        self._wait(lambda: self._sw is not None, "the first statusword (TPDO1)")

    def _map_pdos(self, node: canopen.RemoteNode) -> None:
        with self._sdo_errors("PDO mapping"):
            for maps, pdos, cob in (
                (RPDO_MAP, node.rpdo, cob_rpdo),
                (TPDO_MAP, node.tpdo, cob_tpdo),
            ):
                for n, entries in maps.items():
                    m = pdos[n]
                    m.clear()
                    for index, bits in entries:
                        m.add_variable(index, 0, bits)
                    m.cob_id = cob(n, self.node_id)
                    m.trans_type = EVENT_DRIVEN
                    m.event_timer = TPDO_EVENT_TIMER_MS.get(n) if pdos is node.tpdo else None
                    m.enabled = True
                    m.save()
                    if pdos is node.tpdo:  # our handlers check the length before decoding
                        assert self._net is not None
                        self._net.unsubscribe(m.cob_id, m.on_message)

    def close(self) -> None:
        """Switch the drive off (shutdown), its heartbeat consumer too once it is off, and
        release the bus."""
        if self._closed:
            return
        try:
            off = False
            if self._net is not None:
                try:
                    self._send_rpdo(CW_SHUTDOWN)  # before _closed: _send refuses after it
                    self._wait(lambda: self.state != OPERATION_ENABLED, "the drive off")
                    off = True
                except DeviceError:
                    pass  # not known to be off: its heartbeat consumer stays the backstop
            if off and self._hb_timeout_ms and self._hb_sent_ns is not None:
                # A host that leaves on purpose is not a lost one: with the drive off, its
                # heartbeat consumer goes off too (0x1016:01 = 0), or it would time out
                # after we go and log a heartbeat error (EMCY 0x8130). Best effort.
                try:
                    self._sdo_write(CONSUMER_HEARTBEAT, 0, sub=1)
                except DeviceError:
                    pass
        finally:
            self._closed = True
            if self._own_bus and self._bus is not None:
                self._bus.shutdown()

    def service(self) -> None:
        """Send the host's heartbeat when due, take in what arrived; call once per tick."""
        self._heartbeat_if_due()
        self._pump(0.0)

    def _heartbeat(self) -> None:
        self._send(HEARTBEAT_COB + self.host_node_id, b"\x05")  # the host is operational
        self._hb_sent_ns = self._now_ns()

    def _heartbeat_if_due(self) -> None:
        if self._hb_timeout_ms and self._hb_sent_ns is not None:
            if self._now_ns() - self._hb_sent_ns >= self._hb_period_ns:
                self._heartbeat()

    # --- MotorSpeedController -------------------------------------------------------

    def _enable(self) -> None:
        st = self.state
        if st == OPERATION_ENABLED:
            return
        if self._hb_timeout_ms and self._hb_sent_ns is None:
            # The drive watches the host from its first heartbeat on (CiA 301): sent now,
            # when the motor is about to turn, not at connect(), so that the set-up before
            # a run's first tick (a recorder, a viewer starting) cannot look like a lost
            # host to a drive that has nothing to stop yet.
            self._heartbeat()
        if st in (NOT_READY, SWITCH_ON_DISABLED, QUICK_STOP):
            self._step(CW_SHUTDOWN, READY)
            st = READY
        if st == READY:
            self._step(CW_SWITCH_ON, SWITCHED_ON)
        self._step(CW_ENABLE_OPERATION, OPERATION_ENABLED)

    def _disable(self) -> None:
        self._pump(0.0)
        st = self.state
        self._send_rpdo(CW_SHUTDOWN)
        if st in (OPERATION_ENABLED, SWITCHED_ON, QUICK_STOP):
            self._wait(lambda: self.state not in (OPERATION_ENABLED, SWITCHED_ON), "shutdown")

    def _set_speed(self, speed_rpm: float) -> None:
        self._target = round(speed_rpm / RPM_PER_UNIT)
        self._send_rpdo(self._cw)

    def _set_torque_limit(self, torque_nm: float) -> None:
        self._sdo_write(MAX_TORQUE, round(torque_nm / self.rated_torque_nm * PER_MILLE))

    def _read(self) -> MotorStatus:
        self._pump(0.0)
        now = self._now_ns()
        last = self._t_act if self._t_act is not None else self._t_connect
        if now - last > self._stale_ns:
            raise DeviceTimeout(
                self.name,
                f"no actual velocity/torque (TPDO2) for {(now - last) * 1e-6:.0f} ms",
            )
        st = self.state
        fault = st in (FAULT, FAULT_REACTION)
        if fault and not self._fault_code:
            self._fault_code = self._emcy_code or self._sdo_read(ERROR_CODE) or 0x1000
        return MotorStatus(
            t_ns=self._t_act if self._t_act is not None else now,
            enabled=st == OPERATION_ENABLED,
            fault=fault,
            fault_code=self._fault_code if fault else 0,
            speed_rpm=self._speed,
            torque_nm=self._torque,
        )

    def _reset_fault(self) -> None:
        self._pump(0.0)
        if self.state not in (FAULT, FAULT_REACTION):
            return
        self._send_rpdo(CW_DISABLE_VOLTAGE)  # bit 7 low first: the reset is its rising edge
        self._send_rpdo(CW_FAULT_RESET)
        self._wait(lambda: self.state not in (FAULT, FAULT_REACTION), "fault reset", fault_ok=True)
        self._fault_code = self._emcy_code = 0

    # --- state machine --------------------------------------------------------------

    @property
    def statusword(self) -> int | None:
        """The last statusword received (None before the first)."""
        return self._sw

    @property
    def state(self) -> str:
        """The drive's CiA 402 state from the last statusword."""
        return NOT_READY if self._sw is None else state_of(self._sw)

    def _step(self, cw: int, target: str) -> None:
        self._send_rpdo(cw)
        self._wait(lambda: self.state == target, f"'{target}' after controlword 0x{cw:02x}")

    def _wait(self, done: Callable[[], bool], what: str, *, fault_ok: bool = False) -> None:
        deadline = time.monotonic() + self._timeout_s
        while True:
            if done():
                return
            if not fault_ok and self.state in (FAULT, FAULT_REACTION):
                code = self._emcy_code
                raise DriveFault(self.name, f"fault 0x{code:04x} while waiting for {what}", code)
            self._heartbeat_if_due()  # a long state change must not look like a lost host
            if self._idle is not None:
                try:
                    self._idle()
                except Exception:  # that device's own service() reports it; this wait goes on
                    pass
            left = deadline - time.monotonic()
            if left <= 0:
                sw = "none" if self._sw is None else f"0x{self._sw:04x} ({self.state})"
                raise DeviceTimeout(
                    self.name, f"no {what} within {self._timeout_s:g} s (statusword {sw})"
                )
            self._pump(min(left, 0.005))

    # --- wire -----------------------------------------------------------------------

    def _send(self, can_id: int, data: bytes) -> None:
        if self._bus is None or self._closed:
            raise BusOff(self.name, "not connected")
        try:
            self._bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except can.CanError as e:
            raise BusOff(self.name, f"send of 0x{can_id:03x} failed: {e}") from e

    def _send_rpdo(self, cw: int) -> None:
        self._cw = cw
        self._send(cob_rpdo(1, self.node_id), RPDO1.pack(cw, self._target))

    def _nmt(self, command: int) -> None:
        self._send(0x000, bytes((command, self.node_id)))

    def _pump(self, timeout: float) -> int:
        """Dispatch received frames: wait up to timeout for the first, then take the rest."""
        bus, net = self._bus, self._net
        if bus is None or net is None:
            raise BusOff(self.name, "not connected")
        n = 0
        t: float | None = timeout
        while n < 4096:  # bounded: a flood must not hang the loop
            try:
                msg = bus.recv(t)
            except (can.CanError, OSError, ValueError) as e:
                raise BusOff(self.name, f"receive failed: {e}") from e
            if msg is None:
                break
            t = 0.0
            n += 1
            if msg.is_error_frame:
                self.error_frames += 1
                if msg.arbitration_id & 0x40:  # CAN_ERR_BUSOFF (SocketCAN error class)
                    raise BusOff(self.name, "controller is bus-off")
                continue
            if msg.is_remote_frame or msg.is_extended_id:
                self.bad_frames += 1
                continue
            net.notify(msg.arbitration_id, msg.data, msg.timestamp)
        return n

    def _on_tpdo1(self, can_id: int, data: bytearray, ts: float) -> None:
        if len(data) != TPDO1.size:
            self.bad_frames += 1
            return
        self._sw, self._mode = TPDO1.unpack(data)

    def _on_tpdo2(self, can_id: int, data: bytearray, ts: float) -> None:
        if len(data) != TPDO2.size:
            self.bad_frames += 1
            return
        v, tq = TPDO2.unpack(data)
        self._speed = v * RPM_PER_UNIT
        self._torque = tq / PER_MILLE * self.rated_torque_nm
        self._t_act = self._now_ns()

    def _on_emcy(self, can_id: int, data: bytearray, ts: float) -> None:
        if len(data) != 8:
            self.bad_frames += 1
            return
        code, register, _ = EMCY_STRUCT.unpack(data)
        self.emcy_log.append((code, register))
        self._emcy_code = code

    @contextmanager
    def _sdo_errors(self, what: str) -> Iterator[None]:
        """Turn canopen's and python-can's exceptions into the typed device errors."""
        try:
            yield
        except SdoCommunicationError as e:
            raise DeviceTimeout(
                self.name, f"{what}: no SDO reply within {self._timeout_s:g} s"
            ) from e
        except SdoAbortedError as e:
            raise DeviceRejected(self.name, f"{what}: {e}", e.code) from e
        except can.CanError as e:
            raise BusOff(self.name, f"{what}: send failed: {e}") from e

    def _sdo_read(self, index: int, *, signed: bool = False) -> int:
        node = self._sdo_node()
        with self._sdo_errors(f"SDO read of 0x{index:04x}"):
            raw = node.sdo.upload(index, 0)
        return int.from_bytes(raw, "little", signed=signed)

    def _sdo_write(self, index: int, value: int, *, sub: int = 0) -> None:
        node = self._sdo_node()
        obj: Any = node.object_dictionary[index]
        if sub:
            obj = obj[sub]
        with self._sdo_errors(f"SDO write of 0x{index:04x}:{sub} = {value}"):
            node.sdo.download(index, sub, obj.encode_raw(value))

    def _sdo_node(self) -> canopen.RemoteNode:
        if self._node is None or self._closed:
            raise BusOff(self.name, "not connected")
        return self._node
