"""Frames of the I/O unit protocol (docs/io-unit-protocol.md): COBS, CRC-16, message layouts.

Pure functions and a streaming decoder; no I/O. The firmware side (sim/emulators/) and
the host side (drivers.iounit.unit) both use this module, so the layouts live once.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

PROTOCOL_MAJOR = 1
PROTOCOL_MINOR = 1  # 1.1: DI 2 / DO 3 (analog drive fault, reset), STATUS after SET_DO

# host -> unit
HELLO = 0x01
HEARTBEAT = 0x02
SET_DO = 0x03
SET_DAC = 0x04
STREAM = 0x05
CLEAR = 0x06
# unit -> host
ACK = 0x80
VERSION = 0x81
ADC_BLOCK = 0x90
COUNTER_BLOCK = 0x91
STATUS = 0x92
ERROR = 0xE0

# error codes (ERROR.code)
E_CRC = 0x01
E_UNKNOWN_TYPE = 0x02
E_LENGTH = 0x03
E_RANGE = 0x04
E_WATCHDOG = 0x05
E_OVERRUN = 0x06
E_NOT_ARMED = 0x07
ERROR_NAMES = {
    E_CRC: "bad CRC",
    E_UNKNOWN_TYPE: "unknown message type",
    E_LENGTH: "bad payload length",
    E_RANGE: "value out of range",
    E_WATCHDOG: "watchdog tripped: outputs in safe state until CLEAR",
    E_OVERRUN: "stream buffer overrun",
    E_NOT_ARMED: "no HEARTBEAT has armed the watchdog: outputs stay off",
}

# STREAM flags
STREAM_ADC = 0x01
STREAM_COUNTER = 0x02
STREAM_STATUS = 0x04
# block flags
BLOCK_SIGNAL_VALID = 0x01  # the telemetry receiver's signal-valid input was high
# STATUS.watchdog
WD_IDLE = 0
WD_ARMED = 1
WD_TRIPPED = 2

ADC_FULL_SCALE_V = 10.24
ADC_LSB_V = ADC_FULL_SCALE_V / 32768.0  # 16-bit signed, ±10.24 V
MAX_PAYLOAD = 240
N_DO = 4  # DO0..DO3: SET_DO mask bits above them are refused (E_RANGE)

VERSION_FMT = struct.Struct("<BBBBBBHIIQ")  # 24 bytes
ACK_FMT = struct.Struct("<BBB")
ERROR_FMT = struct.Struct("<BBB")
BLOCK_HEAD = struct.Struct("<QIBBB")  # t0_ns, period_ns, channel, flags, n: 15 bytes
# The most samples one block holds: the header and n samples within MAX_PAYLOAD.
MAX_SAMPLES = {"h": (MAX_PAYLOAD - BLOCK_HEAD.size) // 2, "i": (MAX_PAYLOAD - BLOCK_HEAD.size) // 4}
STATUS_FMT = struct.Struct("<QBBBBf")  # t_ns, do, di, watchdog, error_flags, dac0_v: 16 bytes
SET_DO_FMT = struct.Struct("<BB")
SET_DAC_FMT = struct.Struct("<Bf")
HEARTBEAT_FMT = struct.Struct("<H")


def _crc_table() -> tuple[int, ...]:
    table = []
    for b in range(256):
        c = b << 8
        for _ in range(8):
            c = ((c << 1) ^ 0x1021) if c & 0x8000 else (c << 1)
        table.append(c & 0xFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE of data.

    Poly 0x1021, init 0xFFFF, not reflected, xorout 0: "123456789" gives 0x29B1.
    """
    t = _TABLE
    for b in data:
        crc = ((crc << 8) & 0xFFFF) ^ t[(crc >> 8) ^ b]
    return crc


def cobs_encode(data: bytes) -> bytes:
    """Consistent-overhead byte stuffing: the result holds no zero byte."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes:
    """Undo cobs_encode; ValueError on a malformed run."""
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        if code == 0:
            raise ValueError("COBS: zero code byte")
        end = i + code
        if end > n:
            raise ValueError("COBS: run past the end")
        out += data[i + 1 : end]
        i = end
        if code < 255 and i < n:
            out.append(0)
    return bytes(out)


@dataclass(frozen=True, slots=True)
class Frame:
    """One decoded message: type, sequence number, payload."""

    type: int
    seq: int
    payload: bytes


def encode(msg_type: int, seq: int, payload: bytes = b"") -> bytes:
    """A frame on the wire: COBS(type, seq, payload, CRC little-endian) + 0x00."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes: at most {MAX_PAYLOAD}")
    body = bytes((msg_type, seq & 0xFF)) + payload
    return cobs_encode(body + struct.pack("<H", crc16(body))) + b"\x00"


class Decoder:
    """Split a byte stream into frames; count the ones that fail COBS or CRC."""

    def __init__(self) -> None:
        self._buf = bytearray()
        self.crc_errors = 0
        self.framing_errors = 0

    def feed(self, data: bytes) -> list[Frame]:
        """Frames completed by data (bad ones are counted and dropped)."""
        self._buf += data
        frames: list[Frame] = []
        while True:
            k = self._buf.find(0)
            if k < 0:
                if len(self._buf) > 4 * (MAX_PAYLOAD + 8):  # no delimiter: garbage
                    self._buf.clear()
                    self.framing_errors += 1
                return frames
            raw = bytes(self._buf[:k])
            del self._buf[: k + 1]
            if not raw:
                continue
            try:
                body = cobs_decode(raw)
            except ValueError:
                self.framing_errors += 1
                continue
            if len(body) < 4:
                self.framing_errors += 1
                continue
            if crc16(body[:-2]) != struct.unpack_from("<H", body, len(body) - 2)[0]:
                self.crc_errors += 1
                continue
            frames.append(Frame(body[0], body[1], body[2:-2]))


def block_payload(
    t0_ns: int, period_ns: int, channel: int, flags: int, values: bytes, n: int
) -> bytes:
    """ADC_BLOCK / COUNTER_BLOCK payload: header then the packed samples."""
    return BLOCK_HEAD.pack(t0_ns, period_ns, channel, flags, n) + values


def parse_block(payload: bytes, item: str) -> tuple[int, int, int, int, tuple[int, ...]]:
    """(t0_ns, period_ns, channel, flags, samples) of a block; item is 'h' (ADC) or 'i'."""
    t0, period, ch, flags, n = BLOCK_HEAD.unpack_from(payload)
    if n > MAX_SAMPLES[item]:
        raise ValueError(f"block of {n} samples: at most {MAX_SAMPLES[item]}")
    size = struct.calcsize("<" + item)
    if len(payload) != BLOCK_HEAD.size + n * size:
        raise ValueError(f"block of {n} samples with {len(payload)} payload bytes")
    return t0, period, ch, flags, struct.unpack_from(f"<{n}{item}", payload, BLOCK_HEAD.size)
