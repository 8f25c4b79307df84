"""Walk an MCAP file record by record, tolerating files that were never finished.

The mcap library's readers either need the summary at the end (which an unfinished file
lacks) or stop with an exception at a record cut short. This walker reads the data section
in order, decodes every complete record, and stops cleanly at the first incomplete or
corrupt one, saying where and why.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    Chunk,
    Footer,
    Header,
    McapRecord,
    Message,
    Metadata,
    Schema,
    Statistics,
)
from mcap.stream_reader import breakup_chunk
from zstandard import ZstdError

from recordings.types import RecordingError

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")
_FOOTER = struct.Struct("<QQI")  # summary_start, summary_offset_start, summary_crc
# What decoding a damaged record raises: a bad byte in a chunk's zstd data fails the
# decompression (ZstdError), or the CRC after it (McapError); lz4 raises RuntimeError.
_DAMAGED = (McapError, ZstdError, RuntimeError, struct.error, ValueError, UnicodeDecodeError)


@dataclass(slots=True)
class ScanState:
    """What the walk found about the file as a whole (complete once the walk has ended)."""

    path: Path
    size: int = 0
    header: Header | None = None
    finished: bool = False  # footer and closing magic read
    good_bytes: int = 0  # offset just past the last complete record
    problems: list[str] = field(default_factory=list)

    @property
    def lost_bytes(self) -> int:
        """Bytes after the last complete record (0 for a finished file)."""
        return 0 if self.finished else self.size - self.good_bytes


def open_checked(path: Path) -> BinaryIO:
    """Open a file that must exist and start with the MCAP magic; RecordingError otherwise."""
    try:
        f = open(path, "rb")  # the caller closes it
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{path}: is a folder, not a recording") from None
    except OSError as exc:
        raise RecordingError(f"{path}: cannot open: {exc.strerror}") from None
    magic = f.read(len(MAGIC))
    if len(magic) == 0:
        f.close()
        raise RecordingError(f"{path}: the file is empty (0 bytes), not a recording")
    if magic != MAGIC:
        f.close()
        raise RecordingError(f"{path}: not an MCAP file (it does not start with the MCAP magic)")
    return f


def records(state: ScanState) -> Iterator[McapRecord]:
    """Yield Header, Schema, Channel, Message, Metadata and Attachment records in file order.

    Chunks are opened and their records yielded in place; summary-section records are
    skipped. ``state`` is updated as the walk goes.
    """
    with open_checked(state.path) as f:
        state.size = os.fstat(f.fileno()).st_size
        pos = len(MAGIC)
        state.good_bytes = pos
        in_summary = False
        crc = zlib.crc32(MAGIC)  # of the data section, to check against DataEnd's
        while True:
            head = f.read(_HEAD.size)
            if not head:
                state.problems.append(
                    f"unfinished: the file ends after {pos} bytes without the MCAP footer"
                )
                return
            if len(head) < _HEAD.size:
                state.problems.append(f"unfinished: cut short in a record header at byte {pos}")
                return
            opcode, length = _HEAD.unpack(head)
            name = _opcode_name(opcode)
            if opcode == 0:
                state.problems.append(f"corrupt: invalid record (opcode 0) at byte {pos}")
                return
            if pos + _HEAD.size + length > state.size:
                state.problems.append(
                    f"unfinished: the {name} record at byte {pos} is cut short "
                    f"({state.size - pos - _HEAD.size} of {length} bytes)"
                )
                return
            body = f.read(length)
            start, pos = pos, pos + _HEAD.size + length
            if opcode == Opcode.FOOTER:
                Footer.read(ReadDataStream(BytesIO(body)))
                state.good_bytes = pos
                state.finished = f.read(len(MAGIC)) == MAGIC
                if not state.finished:
                    state.problems.append("corrupt: the footer is not followed by the MCAP magic")
                return
            if opcode == Opcode.DATA_END and not in_summary:
                in_summary = True
                # Records without a CRC of their own (metadata, a status) are covered here.
                written = struct.unpack_from("<I", body)[0] if len(body) >= 4 else 0
                if written and written != crc:
                    state.problems.append(
                        "corrupt: the data section fails its CRC (a byte changed after writing)"
                    )
            if in_summary:
                state.good_bytes = pos
                continue
            crc = zlib.crc32(body, zlib.crc32(head, crc))
            try:
                yield from _decode(opcode, body)
            except _DAMAGED as exc:
                # Complete in length but not decodable: an error at write time or on disk.
                state.problems.append(f"corrupt: the {name} record at byte {start} ({exc})")
            state.good_bytes = pos


@dataclass(slots=True)
class Summary:
    """What a finished file's summary section says about its channels."""

    schemas: list[Schema]
    channels: list[Channel]
    message_counts: dict[int, int] | None  # channel id -> messages, from the statistics


def read_summary(path: Path) -> Summary | None:
    """Return the schemas, channels and message counts of a finished file's summary section.

    A finished file whose data section is damaged still has these: a chunk lost to a bad
    byte then takes only its own messages with it, not the channels it registered, and the
    counts tell how many messages are missing. None for a file without a sound summary
    (unfinished, written without one, or failing its CRC).
    """
    tail_len = _HEAD.size + _FOOTER.size + len(MAGIC)
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size < len(MAGIC) + tail_len:
                return None
            f.seek(size - tail_len)
            tail = f.read(tail_len)
            opcode, length = _HEAD.unpack_from(tail)
            start, _, crc = _FOOTER.unpack_from(tail, _HEAD.size)
            end = size - tail_len
            ok = tail.endswith(MAGIC) and opcode == Opcode.FOOTER and length == _FOOTER.size
            if not ok or not len(MAGIC) < start <= end:
                return None
            f.seek(start)
            data = f.read(end - start)
    except OSError:
        return None
    # The CRC covers the summary and the footer up to the CRC field itself.
    if crc and zlib.crc32(tail[: tail_len - len(MAGIC) - 4], zlib.crc32(data)) != crc:
        return None
    out = Summary([], [], None)
    pos = 0
    try:
        while pos < len(data):
            opcode, length = _HEAD.unpack_from(data, pos)
            body = data[pos + _HEAD.size : pos + _HEAD.size + length]
            pos += _HEAD.size + length
            stream = ReadDataStream(BytesIO(body))
            if opcode == Opcode.SCHEMA:
                out.schemas.append(Schema.read(stream))
            elif opcode == Opcode.CHANNEL:
                out.channels.append(Channel.read(stream))
            elif opcode == Opcode.STATISTICS:
                out.message_counts = dict(Statistics.read(stream).channel_message_counts)
    except _DAMAGED:
        return None
    return out


def _decode(opcode: int, body: bytes) -> Iterator[McapRecord]:
    stream = ReadDataStream(BytesIO(body))
    if opcode == Opcode.CHUNK:
        yield from breakup_chunk(Chunk.read(stream), validate_crc=True)
    elif opcode == Opcode.HEADER:
        yield Header.read(stream)
    elif opcode == Opcode.SCHEMA:
        yield Schema.read(stream)
    elif opcode == Opcode.CHANNEL:
        yield Channel.read(stream)
    elif opcode == Opcode.MESSAGE:
        yield Message.read(stream, len(body))
    elif opcode == Opcode.METADATA:
        yield Metadata.read(stream)
    elif opcode == Opcode.ATTACHMENT:
        yield Attachment.read(stream)
    # indexes inside the data section and unknown records are not needed


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"unknown (opcode {opcode:#x})"
