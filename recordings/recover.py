"""Rewrite an unfinished recording into a finished one with the status ``crashed``."""

from __future__ import annotations

import os
from pathlib import Path

from mcap.records import Message
from mcap.writer import CompressionType, Writer

from recordings import codec
from recordings.reader import _provenance, _Walker
from recordings.types import RecordingError, RunState, RunStatus


def default_output(path: Path) -> Path:
    """Return where ``recover`` writes by default: RUN.recovered.mcap beside RUN.mcap."""
    return path.with_name(path.stem + ".recovered" + path.suffix)


def recover(path: str | Path, out: str | Path | None = None, *, force: bool = False) -> Path:
    """Copy every complete record of an unfinished file into a finished file; return its path.

    The original is left as it is (it is the evidence). The copy holds the same schemas,
    channels, messages, metadata and attachments, then a status record ``crashed`` whose
    reason names the last status the run had recorded, and a full summary and index.
    """
    src = Path(path)
    dst = Path(out) if out is not None else default_output(src)
    if dst.resolve() == src.resolve():
        raise RecordingError(f"{dst}: recover writes a new file; choose another output")
    if dst.exists() and not force:
        raise RecordingError(f"{dst}: exists already (use --force to replace it)")
    walker = _Walker(src)
    raw: list[Message] = []
    for _ in walker.samples(raw):
        pass
    walker.check_is_recording()
    w = walker.w
    if w.state.finished:
        _, statuses = _provenance(w)
        last = statuses[-1].state.value if statuses else "none"
        raise RecordingError(f"{src}: the file is finished (status {last}); nothing to recover")
    _, statuses = _provenance(w)
    last = statuses[-1].state.value if statuses else "none"
    t_end = max((m.log_time for m in raw), default=0)
    reason = (
        f"recovered from an unfinished file; last recorded status: {last}; "
        f"data up to t={t_end / 1e9:.3f} s; {w.state.lost_bytes} bytes after the last "
        "complete record dropped"
    )
    tmp = dst.with_name(dst.name + ".part")
    with open(tmp, "wb") as f:
        mw = Writer(f, compression=CompressionType.ZSTD, enable_data_crcs=True)
        library = w.header.library if w.header is not None else codec.LIBRARY
        mw.start(profile=w.header.profile if w.header is not None else "", library=library)
        schema_ids = {
            sid: mw.register_schema(s.name, s.encoding, s.data) for sid, s in w.schemas.items()
        }
        channel_ids = {
            cid: mw.register_channel(
                c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), dict(c.metadata)
            )
            for cid, c in w.channels.items()
        }
        for m in raw:
            mw.add_message(
                channel_ids[m.channel_id], m.log_time, m.data, m.publish_time, m.sequence
            )
        for a in w.attachments:
            mw.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for md in w.metadata:
            mw.add_metadata(md.name, dict(md.metadata))
        mw.add_metadata(codec.STATUS_RECORD, RunStatus(RunState.crashed, reason, t_end).to_record())
        mw.finish()
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, dst)
    return dst
