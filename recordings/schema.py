"""The recording's protobuf schema, built in Python (no protoc step, no generated code).

``docs/recording-format.md`` holds the same schema as ``.proto`` text; a test checks the two
agree. The descriptors live in a private pool so they cannot clash with other protobuf users.
"""

from __future__ import annotations

import functools
import struct
from typing import Any

import numpy as np
import numpy.typing as npt
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.message import Message

PACKAGE = "harpoon.recordings.v1"
FILE_NAME = "harpoon/recordings/v1/recording.proto"

_F = descriptor_pb2.FieldDescriptorProto
# (message, [(field, number, type, repeated)]); packed is the proto3 default for scalars.
_MESSAGES: list[tuple[str, list[tuple[str, int, int, bool]]]] = [
    (
        "SignalBlock",
        [
            ("channel", 1, _F.TYPE_STRING, False),
            ("unit", 2, _F.TYPE_STRING, False),
            ("t_ns", 3, _F.TYPE_SFIXED64, True),
            ("values", 4, _F.TYPE_DOUBLE, True),
        ],
    ),
    (
        "Event",
        [
            ("t_ns", 1, _F.TYPE_INT64, False),
            ("kind", 2, _F.TYPE_STRING, False),
            ("name", 3, _F.TYPE_STRING, False),
            ("value", 4, _F.TYPE_STRING, False),
            ("number", 5, _F.TYPE_DOUBLE, False),
            ("detail", 6, _F.TYPE_STRING, False),
        ],
    ),
    (
        "ResultField",
        [
            ("name", 1, _F.TYPE_STRING, False),
            ("value", 2, _F.TYPE_DOUBLE, False),
            ("unit", 3, _F.TYPE_STRING, False),
        ],
    ),
    (
        "ResultRow",
        [
            ("t_ns", 1, _F.TYPE_INT64, False),
            ("engagement", 2, _F.TYPE_UINT32, False),
            ("fields", 3, _F.TYPE_MESSAGE, True),
            ("verdict", 4, _F.TYPE_STRING, False),  # "pass", "fail" or "" (not checked)
            ("reason", 5, _F.TYPE_STRING, False),
        ],
    ),
]


def file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    """Return the schema as a FileDescriptorProto."""
    fd = descriptor_pb2.FileDescriptorProto(name=FILE_NAME, package=PACKAGE, syntax="proto3")
    for msg_name, msg_fields in _MESSAGES:
        m = fd.message_type.add(name=msg_name)
        for name, number, ftype, repeated in msg_fields:
            f = m.field.add(name=name, number=number, type=ftype)
            f.label = _F.LABEL_REPEATED if repeated else _F.LABEL_OPTIONAL
            if ftype == _F.TYPE_MESSAGE:
                f.type_name = f".{PACKAGE}.ResultField"
    return fd


def schema_data() -> bytes:
    """Return the serialized FileDescriptorSet that MCAP's protobuf profile stores."""
    return descriptor_pb2.FileDescriptorSet(file=[file_descriptor()]).SerializeToString()


_pool = descriptor_pool.DescriptorPool()
_pool.Add(file_descriptor())
CLASSES: dict[str, type[Message]] = {
    name: message_factory.GetMessageClass(_pool.FindMessageTypeByName(f"{PACKAGE}.{name}"))
    for name, _ in _MESSAGES
    if name != "ResultField"
}
SCHEMA_NAMES = {f"{PACKAGE}.{name}": name for name in CLASSES}


def proto_text() -> str:
    """Render the schema as .proto text (what docs/recording-format.md shows)."""
    names = {v: k for k, v in vars(_F).items() if k.startswith("TYPE_")}
    lines = ['syntax = "proto3";', "", f"package {PACKAGE};"]
    for msg_name, msg_fields in _MESSAGES:
        lines += ["", f"message {msg_name} {{"]
        for name, number, ftype, repeated in msg_fields:
            t = "ResultField" if ftype == _F.TYPE_MESSAGE else names[ftype][5:].lower()
            lines.append(f"  {'repeated ' if repeated else ''}{t} {name} = {number};")
        lines.append("}")
    return "\n".join(lines) + "\n"


# The signal blocks are most of the data; encoding them by hand with numpy writes the packed
# arrays as one memory copy each, where the protobuf runtime converts element by element.
# The bytes are exactly what SerializeToString gives (tests/recordings/test_schema.py).


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


def _len_field(number: int, payload: bytes) -> bytes:
    return _varint(number << 3 | 2) + _varint(len(payload)) + payload


_TAG_T_NS = _varint(3 << 3 | 2)
_TAG_VALUES = _varint(4 << 3 | 2)


@functools.lru_cache(maxsize=256)
def _signal_head(channel: str, unit: str) -> bytes:
    """Fields 1 and 2 of a SignalBlock: the same for every block of a channel."""
    head = _len_field(1, channel.encode()) if channel else b""
    return head + (_len_field(2, unit.encode()) if unit else b"")


def encode_signal_block(
    channel: str, unit: str, t_ns: npt.NDArray[np.int64], values: npt.NDArray[np.float64]
) -> bytes:
    """Serialize one SignalBlock message."""
    head = _signal_head(channel, unit)
    if not t_ns.size:
        return head
    t = t_ns.astype("<i8", copy=False).tobytes()
    v = values.astype("<f8", copy=False).tobytes()
    # Fields 3 and 4, length-delimited; each array copied once, into the joined message.
    return b"".join((head, _TAG_T_NS, _varint(len(t)), t, _TAG_VALUES, _varint(len(v)), v))


def decode_signal_block(
    data: bytes,
) -> tuple[str, str, npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    """Parse one SignalBlock message into (channel, unit, t_ns, values)."""
    try:
        return _decode_signal_block_fast(data)
    except (ValueError, IndexError, struct.error):
        # Valid protobuf the fast path does not expect (e.g. unpacked repeated fields).
        msg: Any = CLASSES["SignalBlock"].FromString(data)
        return (
            msg.channel,
            msg.unit,
            np.array(msg.t_ns, dtype=np.int64),
            np.array(msg.values, dtype=np.float64),
        )


def _read_varint(data: bytes, pos: int) -> tuple[int, int]:
    n = shift = 0
    while True:
        b = data[pos]
        pos += 1
        n |= (b & 0x7F) << shift
        if not b & 0x80:
            return n, pos
        shift += 7


def _join(parts: list[Any], dtype: type) -> Any:
    if not parts:
        return np.empty(0, dtype)
    joined = np.concatenate(parts) if len(parts) > 1 else parts[0].copy()
    return joined.astype(dtype, copy=False)


def _decode_signal_block_fast(
    data: bytes,
) -> tuple[str, str, npt.NDArray[np.int64], npt.NDArray[np.float64]]:
    channel = unit = ""
    # A repeated field may come in several pieces; protobuf concatenates them.
    t_parts: list[npt.NDArray[np.int64]] = []
    v_parts: list[npt.NDArray[np.float64]] = []
    pos = 0
    end = len(data)
    view = memoryview(data)  # the arrays are read in place, not sliced out as bytes first
    while pos < end:
        key, pos = _read_varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire != 2:
            raise ValueError("not a length-delimited field")
        n, pos = _read_varint(data, pos)
        if pos + n > end:
            raise ValueError("field runs past the message")
        chunk = view[pos : pos + n]
        pos += n
        if number == 1:
            channel = bytes(chunk).decode()
        elif number == 2:
            unit = bytes(chunk).decode()
        elif number == 3:
            t_parts.append(np.frombuffer(chunk, "<i8"))
        elif number == 4:
            v_parts.append(np.frombuffer(chunk, "<f8"))
        else:
            raise ValueError("unknown field")
    # One copy out of the message (which may be reused), in native byte order.
    t_ns = _join(t_parts, np.int64)
    values = _join(v_parts, np.float64)
    if t_ns.shape != values.shape:
        raise ValueError("t_ns and values differ in length")
    return channel, unit, t_ns, values
