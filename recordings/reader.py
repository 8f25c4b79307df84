"""Load a recording, finished or not, into numpy arrays, events, results and metadata."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError
from mcap.records import Attachment, Channel, Header, Message, Schema
from mcap.records import Metadata as McapMetadata

from recordings import codec, scan
from recordings.types import (
    Event,
    Metadata,
    RecordingError,
    ResultRow,
    RunState,
    RunStatus,
    Sample,
    SignalBlock,
)


@dataclass(slots=True)
class AttachedFile:
    """An attachment: a file stored in the recording."""

    name: str
    media_type: str
    data: bytes


@dataclass(slots=True)
class Recording:
    """Everything a recording holds.

    ``status`` is what to report: the last recorded status if the file was finished,
    ``unfinished`` (with the last recorded status in the reason) if it was not.
    ``signals`` and ``plant`` map channel names to one SignalBlock each, the whole run.
    ``problems`` lists what the reader had to skip or could not read, one line each (a
    line that would repeat is written once, with the count). A recording with problems, or
    an unfinished one, is ``partial``: what it holds is not the whole run.
    """

    path: Path
    finished: bool
    status: RunStatus
    recorded_status: RunStatus | None
    metadata: Metadata
    signals: dict[str, SignalBlock]
    plant: dict[str, SignalBlock]
    events: list[Event]
    results: list[ResultRow]
    attachments: dict[str, AttachedFile]
    statuses: list[RunStatus] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    lost_bytes: int = 0
    message_count: int = 0

    def channels(self) -> Iterator[SignalBlock]:
        """Yield every channel, bench signals first, then the plant's."""
        yield from self.signals.values()
        yield from self.plant.values()

    @property
    def t_start_ns(self) -> int | None:
        """First sample or event time on the bench clock, None for an empty recording."""
        ts = [int(c.t_ns[0]) for c in self.channels() if len(c)]
        ts += [e.t_ns for e in self.events[:1]] + [r.t_ns for r in self.results[:1]]
        return min(ts) if ts else None

    @property
    def t_end_ns(self) -> int | None:
        """Last sample or event time on the bench clock, None for an empty recording."""
        ts = [int(c.t_ns[-1]) for c in self.channels() if len(c)]
        ts += [e.t_ns for e in self.events[-1:]] + [r.t_ns for r in self.results[-1:]]
        return max(ts) if ts else None

    @property
    def partial(self) -> bool:
        """True if the file is unfinished or the reader found problems in it."""
        return not self.finished or bool(self.problems)

    @property
    def duration_s(self) -> float:
        """Time from the first to the last sample or event."""
        a, b = self.t_start_ns, self.t_end_ns
        return 0.0 if a is None or b is None else (b - a) / 1e9

    def summary(self) -> dict[str, Any]:
        """Return what `harpoon-bench replay --json` and `info --json` print."""
        return {
            "path": str(self.path),
            "finished": self.finished,
            "partial": self.partial,
            "status": self.status.state.value,
            "reason": self.status.reason,
            "recorded_status": None
            if self.recorded_status is None
            else self.recorded_status.state.value,
            "duration_s": self.duration_s,
            "t_start_ns": self.t_start_ns,
            "t_end_ns": self.t_end_ns,
            "metadata": self.metadata.to_json(),
            "channels": {c.topic: {"unit": c.unit, "samples": len(c)} for c in self.channels()},
            "events": len(self.events),
            "results": [
                {
                    "engagement": r.engagement,
                    "t_ns": r.t_ns,
                    "passed": r.passed,
                    "reason": r.reason,
                    "values": dict(r.values),
                    "units": dict(r.units),
                }
                for r in self.results
            ],
            "attachments": sorted(self.attachments),
            "problems": list(self.problems),
        }


@dataclass(slots=True)
class _Walk:
    """Raw content of a file, as the scanner found it, with decoded samples."""

    state: scan.ScanState
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    metadata: list[McapMetadata] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    skipped_topics: set[str] = field(default_factory=set)
    message_count: int = 0
    counts: dict[int, int] = field(default_factory=dict)  # channel id -> messages read
    summary_counts: dict[int, int] | None = None  # the same, from a finished file's summary
    unknown: dict[int, int] = field(default_factory=dict)  # channel id -> messages skipped
    undecodable: dict[str, tuple[int, int, str]] = field(default_factory=dict)


class _Walker:
    """Decode the records of a file into samples, collecting the rest on the side."""

    def __init__(self, path: Path) -> None:
        self.w = _Walk(scan.ScanState(Path(path)))

    def samples(self, raw: list[Message] | None = None) -> Iterator[tuple[int, Sample]]:
        """Yield (log_time, sample) in file order; keep raw messages in ``raw`` if given."""
        w = self.w
        # A finished file's summary repeats its schemas and channels: with them, a chunk
        # lost to damage does not take the channels it registered, and later chunks read.
        summary = scan.read_summary(w.state.path)
        if summary is not None:
            w.schemas.update((sc.id, sc) for sc in summary.schemas)
            w.channels.update((ch.id, ch) for ch in summary.channels)
            w.summary_counts = summary.message_counts
        counts = w.counts
        for rec in scan.records(w.state):
            if isinstance(rec, Message):
                cid = rec.channel_id
                ch = w.channels.get(cid)
                sc = w.schemas.get(ch.schema_id) if ch is not None else None
                if ch is None or sc is None:
                    w.unknown[cid] = w.unknown.get(cid, 0) + 1
                    continue
                if raw is not None:
                    raw.append(rec)
                w.message_count += 1
                counts[cid] = counts.get(cid, 0) + 1
                if sc.name not in (codec.SIGNAL_SCHEMA, codec.EVENT_SCHEMA, codec.RESULT_SCHEMA):
                    if ch.topic not in w.skipped_topics:
                        w.skipped_topics.add(ch.topic)
                        w.state.problems.append(
                            f"topic {ch.topic}: schema {sc.name!r} is not a harpoon-bench "
                            "schema, skipped"
                        )
                    continue
                try:
                    sample = codec.decode(sc.name, ch.topic, rec.data)
                except (DecodeError, ValueError, KeyError) as exc:
                    n, t, why = w.undecodable.get(ch.topic, (0, rec.log_time, str(exc)))
                    w.undecodable[ch.topic] = (n + 1, t, why)
                    continue
                yield rec.log_time, sample
            elif isinstance(rec, Channel):
                w.channels[rec.id] = rec
            elif isinstance(rec, Schema):
                w.schemas[rec.id] = rec
            elif isinstance(rec, McapMetadata):
                w.metadata.append(rec)
            elif isinstance(rec, Attachment):
                w.attachments.append(rec)
            elif isinstance(rec, Header):
                w.header = rec
        for cid, n in w.unknown.items():
            w.state.problems.append(
                f"{_count(n, 'message')} on unknown channel {cid} skipped "
                "(its Channel record was lost)"
            )
        for topic, (n, t, why) in w.undecodable.items():
            w.state.problems.append(
                f"topic {topic}: {_count(n, 'message')} undecodable, skipped "
                f"(the first at t={t} ns: {why})"
            )

    def check_is_recording(self) -> None:
        """Raise RecordingError unless the file is one of ours (by header, metadata or schema)."""
        w = self.w
        ours = (
            (w.header is not None and w.header.library.startswith(codec.LIBRARY))
            or any(m.name == codec.RUN_RECORD for m in w.metadata)
            or any(s.name.startswith("harpoon.recordings.") for s in w.schemas.values())
        )
        if not ours and w.header is None and not w.state.finished:
            raise RecordingError(
                f"{w.state.path}: truncated: the file ends after {w.state.size} bytes, "
                "inside its first record; nothing of a recording is left to read"
            )
        if not ours:
            raise RecordingError(
                f"{w.state.path}: an MCAP file, but not a harpoon-bench recording "
                "(no harpoon.run metadata and no harpoon.recordings schema)"
            )


def read(
    path: str | Path, *, on_block: Callable[[SignalBlock, Metadata], None] | None = None
) -> Recording:
    """Load a recording; tolerate an unfinished or truncated file and say so.

    ``on_block(block, metadata)``, if given, gets each signal block as it is decoded, with
    the run's metadata (written before any sample): a consumer can start on the data while
    the rest of the file is still being read.

    Raise RecordingError for a missing, empty or non-MCAP file or an MCAP file that is not
    a harpoon-bench recording.
    """
    walker = _Walker(Path(path))
    blocks: dict[str, list[SignalBlock]] = {}
    events: list[Event] = []
    results: list[ResultRow] = []
    early, seen = Metadata(), 0
    for _, s in walker.samples():
        if isinstance(s, SignalBlock):
            blocks.setdefault(s.topic, []).append(s)
            if on_block is not None:
                if len(walker.w.metadata) != seen:  # the writer puts them first; recover last
                    seen = len(walker.w.metadata)
                    early = _provenance(walker.w, report=False)[0]
                on_block(s, early)
        elif isinstance(s, Event):
            events.append(s)
        else:
            results.append(s)
    walker.check_is_recording()
    w = walker.w
    meta, statuses = _provenance(w)
    problems = w.state.problems
    # Channels registered but never written to (declared, or the run ended first) show empty.
    for ch in w.channels.values():
        sc = w.schemas.get(ch.schema_id)
        if sc is not None and sc.name == codec.SIGNAL_SCHEMA and ch.topic not in blocks:
            blocks[ch.topic] = []
            problems.append(f"channel {ch.topic}: no samples")
    found = {ch.topic for ch in w.channels.values()}
    for topic in meta.channels:
        if topic not in found:
            problems.append(f"channel {topic}: in the run's channel list, but not in the file")
    # The recorder writes the run record and registers both topics before any sample: a
    # file without them lost its provenance, or its events or result rows, not just a tail.
    if not any(m.name == codec.RUN_RECORD for m in w.metadata):
        problems.append(
            f"no run record ({codec.RUN_RECORD} metadata): the run's provenance and channel "
            "list are unknown"
        )
    for topic, what in ((codec.EVENTS_TOPIC, "events"), (codec.RESULTS_TOPIC, "result rows")):
        if topic not in found:
            problems.append(f"topic {topic}: not in the file; the run's {what} are lost")
    if w.summary_counts is not None:
        lost = {
            w.channels[cid].topic: (n - w.counts.get(cid, 0), n)
            for cid, n in sorted(w.summary_counts.items())
            if n > w.counts.get(cid, 0) and cid in w.channels
        }
        if lost:
            problems.append(
                f"{_count(sum(a for a, _ in lost.values()), 'message')} lost (the file's "
                "summary counts them, its data section does not hold them): "
                + ", ".join(f"{topic} {a} of {n}" for topic, (a, n) in lost.items())
            )
    units = {ch.topic: ch.metadata.get("unit", "") for ch in w.channels.values()}
    signals: dict[str, SignalBlock] = {}
    plant: dict[str, SignalBlock] = {}
    for topic, bs in blocks.items():
        is_plant = topic.startswith(codec.PLANT_PREFIX)
        name = topic.removeprefix(codec.PLANT_PREFIX if is_plant else codec.SIGNAL_PREFIX)
        unit = bs[0].unit if bs else units.get(topic, "")
        t = np.concatenate([b.t_ns for b in bs]) if bs else np.empty(0, np.int64)
        v = np.concatenate([b.values for b in bs]) if bs else np.empty(0, np.float64)
        (plant if is_plant else signals)[name] = SignalBlock(name, unit, t, v, is_plant)

    recorded = statuses[-1] if statuses else None
    if w.state.finished:
        status = recorded or RunStatus(RunState.unfinished, "no status record in the file")
    else:
        last = recorded.state.value if recorded else "none"
        status = RunStatus(
            RunState.unfinished,
            f"the file was not finished (writer killed or lost); last recorded status: {last}",
        )
    return Recording(
        path=w.state.path,
        finished=w.state.finished,
        status=status,
        recorded_status=recorded,
        metadata=meta,
        signals=signals,
        plant=plant,
        events=events,
        results=results,
        attachments={a.name: AttachedFile(a.name, a.media_type, a.data) for a in w.attachments},
        statuses=statuses,
        problems=_once(problems),
        lost_bytes=w.state.lost_bytes,
        message_count=w.message_count,
    )


def _provenance(w: _Walk, *, report: bool = True) -> tuple[Metadata, list[RunStatus]]:
    meta = Metadata()
    statuses: list[RunStatus] = []
    for m in w.metadata:
        try:
            if m.name == codec.RUN_RECORD:
                rec = dict(m.metadata)
                rec.pop("recording_format", None)
                meta = Metadata.from_record(rec)
            elif m.name == codec.STATUS_RECORD:
                statuses.append(RunStatus.from_record(m.metadata))
        except (KeyError, ValueError) as exc:
            if report:
                w.state.problems.append(f"metadata record {m.name!r} unreadable ({exc})")
    return meta, statuses


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _once(lines: list[str]) -> list[str]:
    """Each line once, in first-seen order, with the count where it repeated."""
    seen: dict[str, int] = {}
    for line in lines:
        seen[line] = seen.get(line, 0) + 1
    return [line if n == 1 else f"{line} ({n} times)" for line, n in seen.items()]


def iter_samples(path: str | Path) -> Iterator[tuple[int, Sample]]:
    """Yield (log_time_ns, sample) in file order, as recorded (blocks of about 100 ms)."""
    walker = _Walker(Path(path))
    yield from walker.samples()
    walker.check_is_recording()
