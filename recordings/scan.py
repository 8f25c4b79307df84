"""Walk an MCAP file record by record, tolerating files that were never finished.

The mcap library's readers either need the summary at the end (which an unfinished file
lacks) or stop with an exception at a record cut short. This walker reads the data section
in order, decodes every complete record, and stops cleanly at the first incomplete or
corrupt one, saying where and why.
"""

from __future__ import annotations

import os
import struct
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
)
from mcap.stream_reader import breakup_chunk

from recordings.types import RecordingError

MAGIC = b"\x89MCAP0\r\n"
_HEAD = struct.Struct("<BQ")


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
            pos += _HEAD.size + length
            if opcode == Opcode.FOOTER:
                Footer.read(ReadDataStream(BytesIO(body)))
                state.good_bytes = pos
                state.finished = f.read(len(MAGIC)) == MAGIC
                if not state.finished:
                    state.problems.append("corrupt: the footer is not followed by the MCAP magic")
                return
            if opcode == Opcode.DATA_END:
                in_summary = True
            if in_summary:
                state.good_bytes = pos
                continue
            try:
                yield from _decode(opcode, body)
            except (McapError, struct.error, ValueError, UnicodeDecodeError) as exc:
                # Complete in length but not decodable: an error at write time or on disk.
                state.problems.append(f"corrupt: the {name} record at byte {pos} ({exc})")
            state.good_bytes = pos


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
