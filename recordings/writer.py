"""Record the bench's stream to MCAP on a thread of its own, crash tolerant."""

from __future__ import annotations

import os
import queue
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import BinaryIO

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

from recordings import codec, schema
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
class _Pending:
    """Samples of one channel waiting to fill a block."""

    channel_id: int
    block: SignalBlock  # channel name, unit, plant flag
    t: list[np.ndarray]
    v: list[np.ndarray]
    first_t_ns: int
    count: int = 0


_STOP = object()


class Recorder:
    """Write one run to an MCAP file: a listener on the bench's stream of samples.

    Call it (or ``put``) with each SignalBlock, Event and ResultRow as the bench produces
    them; the call only queues the sample, a thread of the recorder's own encodes and writes.
    Signal blocks are merged per channel into messages of about ``block_s``; every
    ``flush_interval_s`` the recorder closes the open chunk, writes it and fsyncs, so a
    process killed at any moment leaves a readable file missing at most about that much.
    The recorder keeps references to the arrays it is given: do not modify them afterwards.

    Use it as a context manager, or call ``start`` and ``close(status)``::

        with Recorder(path, Metadata.for_this_process(backend="sim", seed=1)) as rec:
            rec.attach("rig.toml", rig_path)
            for sample in stream:
                rec(sample)
            rec.close(RunStatus(RunState.completed))

    Leaving the ``with`` block without ``close`` records ``completed``, or ``crashed`` with
    the exception if one is propagating.
    """

    def __init__(
        self,
        path: str | Path,
        metadata: Metadata,
        *,
        block_s: float = 0.1,
        flush_interval_s: float = 0.5,
        chunk_size: int = 8 * 1024 * 1024,
        fsync: bool = True,
    ) -> None:
        if not 0 < flush_interval_s <= 1.0:
            raise ValueError(f"Recorder flush_interval_s={flush_interval_s}: must be in (0, 1] s")
        if not 0 < block_s <= flush_interval_s:
            raise ValueError(
                f"Recorder block_s={block_s}: must be in (0, flush_interval_s={flush_interval_s}] s"
            )
        for topic in metadata.channels:
            try:
                codec.split_signal_topic(topic)
            except ValueError as exc:
                raise ValueError(f"Recorder metadata.channels: {exc}") from None
        self.path = Path(path)
        self.metadata = metadata
        self._block_ns = round(block_s * 1e9)
        self._flush_s = flush_interval_s
        self._chunk_size = chunk_size
        self._fsync = fsync
        self._queue: queue.SimpleQueue[object] = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._closed = False
        self._pending: dict[str, _Pending] = {}
        self._channels: dict[str, tuple[int, str]] = {}  # topic -> (channel id, unit)
        self._last_t_ns = 0
        self._file: BinaryIO | None = None
        self._writer: Writer | None = None
        self.status: RunStatus | None = None

    # -- the bench's side ---------------------------------------------------------------------

    def start(self) -> Recorder:
        """Create the file, write header, schemas, metadata and ``running``; start the thread."""
        if self._thread is not None:
            raise RecordingError(f"{self.path}: recorder already started")
        try:  # "x": a recording is never written over, even by a run that raced for the name
            self._file = open(self.path, "xb")  # closed in _finish
        except FileExistsError:
            raise RecordingError(
                f"{self.path}: exists already; a recording is never overwritten"
            ) from None
        try:
            self._begin()
        except BaseException:
            # Nothing of a run is in it yet (a full disk at the header): no file is left
            # to be taken for one, or to make the next run's name look taken.
            self._file.close()
            self.path.unlink(missing_ok=True)
            self._file = self._writer = None
            raise
        self._thread = threading.Thread(target=self._run, name="harpoon-recorder", daemon=True)
        self._thread.start()
        for topic, unit in self.metadata.channels.items():
            channel, plant = codec.split_signal_topic(topic)
            self.declare(channel, unit, plant=plant)
        return self

    def _begin(self) -> None:
        """Header, schemas, the events and results channels, the run record, 'running'."""
        assert self._file is not None
        w = Writer(
            self._file,
            chunk_size=self._chunk_size,
            compression=CompressionType.ZSTD,
            enable_data_crcs=True,  # the reader checks the records without a CRC of their own
        )
        w.start(profile="", library=f"{codec.LIBRARY} {self.metadata.software_version}".strip())
        data = schema.schema_data()
        self._schema_ids = {
            name: w.register_schema(name, SchemaEncoding.Protobuf, data)
            for name in (codec.SIGNAL_SCHEMA, codec.EVENT_SCHEMA, codec.RESULT_SCHEMA)
        }
        self._events_id = w.register_channel(
            codec.EVENTS_TOPIC, MessageEncoding.Protobuf, self._schema_ids[codec.EVENT_SCHEMA]
        )
        self._results_id = w.register_channel(
            codec.RESULTS_TOPIC, MessageEncoding.Protobuf, self._schema_ids[codec.RESULT_SCHEMA]
        )
        run = self.metadata.to_record()
        run["recording_format"] = codec.FORMAT_VERSION
        w.add_metadata(codec.RUN_RECORD, run)
        w.add_metadata(codec.STATUS_RECORD, RunStatus(RunState.running).to_record())
        self._writer = w
        self._sync()

    def declare(self, channel: str, unit: str, *, plant: bool = False) -> None:
        """Announce a channel before its first samples, so a run without them shows it empty.

        The channels in ``metadata.channels`` are declared by ``start``; the reader also
        reports those missing from the file altogether.
        """
        self.put(SignalBlock(channel, unit, np.empty(0, np.int64), np.empty(0), plant))

    def put(self, sample: Sample) -> None:
        """Queue one sample for writing (thread safe, does not block)."""
        self._check()
        if isinstance(sample, SignalBlock) and len(sample) and sample.t_ns[0] < 0:
            raise ValueError(f"SignalBlock {sample.channel!r}: bench time t_ns < 0")
        self._queue.put(sample)

    __call__ = put

    def attach(self, name: str, data: bytes | str | Path, media_type: str = "text/plain") -> None:
        """Store a file (the rig, sequence or calibration file) or bytes as an attachment."""
        self._check()
        create_ns = 0
        if isinstance(data, str | Path):
            p = Path(data)
            try:
                create_ns = p.stat().st_mtime_ns
                data = p.read_bytes()
            except OSError as exc:
                raise RecordingError(f"{p}: cannot attach: {exc.strerror}") from None
        self._queue.put(("attach", name, media_type, bytes(data), create_ns))

    def close(self, status: RunStatus | None = None) -> None:
        """Write the final status (default ``completed``), finish the file, stop the thread."""
        if self._closed:
            return
        self._closed = True
        if status is None:
            status = RunStatus(RunState.completed)
        if status.state in (RunState.running, RunState.unfinished):
            raise ValueError(f"Recorder.close: final status cannot be {status.state.value!r}")
        if self._thread is None:
            raise RecordingError(f"{self.path}: recorder was never started")
        self._queue.put((_STOP, status))
        self._thread.join()
        self.status = status
        if self._error is not None:
            raise RecordingError(f"{self.path}: recording failed: {self._error}") from self._error

    def __enter__(self) -> Recorder:
        return self.start()

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
        elif isinstance(exc, KeyboardInterrupt):
            self.close(RunStatus(RunState.aborted, "operator interrupt (Ctrl-C)", self._last_t_ns))
        else:
            reason = f"{type(exc).__name__}: {exc}"
            self.close(RunStatus(RunState.crashed, reason, self._last_t_ns))

    def _check(self) -> None:
        if self._error is not None:
            raise RecordingError(f"{self.path}: recording failed: {self._error}") from self._error
        if self._closed:
            raise RecordingError(f"{self.path}: recorder is closed")
        if self._thread is None:
            raise RecordingError(f"{self.path}: recorder not started (call start())")

    # -- the recorder's thread ------------------------------------------------------------------

    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_s
        stop: RunStatus | None = None
        try:
            while stop is None:
                try:
                    item = self._queue.get(timeout=max(0.0, next_flush - time.monotonic()))
                except queue.Empty:
                    item = None
                if item is not None:
                    stop = self._handle(item)
                if time.monotonic() >= next_flush:
                    self._flush()
                    next_flush = time.monotonic() + self._flush_s
            self._finish(stop)
        except BaseException as exc:  # the bench learns of it at its next put()
            self._error = exc
            self._abandon()

    def _handle(self, item: object) -> RunStatus | None:
        if isinstance(item, SignalBlock):
            self._add_block(item)
        elif isinstance(item, Event | ResultRow):
            w = self._w()
            cid = self._events_id if isinstance(item, Event) else self._results_id
            t = max(item.t_ns, 0)
            self._last_t_ns = max(self._last_t_ns, t)
            w.add_message(cid, log_time=t, data=codec.encode(item), publish_time=t)
        elif isinstance(item, tuple) and item[0] == "attach":
            _, name, media_type, data, create_ns = item
            self._w().add_attachment(create_ns, self._last_t_ns, name, media_type, data)
        elif isinstance(item, tuple) and item[0] is _STOP:
            status: RunStatus = item[1]
            return status
        else:
            raise TypeError(f"Recorder: cannot record {type(item).__name__}")
        return None

    def _add_block(self, b: SignalBlock) -> None:
        topic = b.topic
        known = self._channels.get(topic)
        if known is None:
            cid = self._w().register_channel(
                topic,
                MessageEncoding.Protobuf,
                self._schema_ids[codec.SIGNAL_SCHEMA],
                {"unit": b.unit, "channel": b.channel, "source": "plant" if b.plant else "bench"},
            )
            self._channels[topic] = (cid, b.unit)
        elif known[1] != b.unit:
            raise RecordingError(
                f"channel {topic}: unit changed from {known[1]!r} to {b.unit!r} during the run"
            )
        if not len(b):
            return
        p = self._pending.get(topic)
        if p is None:
            p = self._pending[topic] = _Pending(self._channels[topic][0], b, [], [], int(b.t_ns[0]))
        p.t.append(b.t_ns)
        p.v.append(b.values)
        p.count += len(b)
        if int(b.t_ns[-1]) - p.first_t_ns >= self._block_ns - _tick_ns(b):
            self._emit(topic)

    def _emit(self, topic: str) -> None:
        p = self._pending.pop(topic, None)
        if p is None:
            return
        t = np.concatenate(p.t) if len(p.t) > 1 else p.t[0]
        v = np.concatenate(p.v) if len(p.v) > 1 else p.v[0]
        log_time = int(t[-1])  # a block is complete when its last sample has arrived
        self._last_t_ns = max(self._last_t_ns, log_time)
        data = schema.encode_signal_block(p.block.channel, p.block.unit, t, v)
        self._w().add_message(p.channel_id, log_time=log_time, data=data, publish_time=log_time)

    def _flush(self) -> None:
        for topic in list(self._pending):
            self._emit(topic)
        self._w().flush()
        self._sync()

    def _finish(self, status: RunStatus) -> None:
        for topic in list(self._pending):
            self._emit(topic)
        w = self._w()
        if status.t_ns is None:
            status = RunStatus(status.state, status.reason, self._last_t_ns)
        w.flush()
        w.add_metadata(codec.STATUS_RECORD, status.to_record())
        w.finish()
        self._sync()
        assert self._file is not None
        self._file.close()

    def _abandon(self) -> None:
        # Leave what is on disk as an unfinished file: the reader and recover handle it.
        if self._file is not None and not self._file.closed:
            try:
                self._file.flush()
            finally:
                self._file.close()

    def _sync(self) -> None:
        assert self._file is not None
        self._file.flush()
        if self._fsync:
            os.fsync(self._file.fileno())

    def _w(self) -> Writer:
        assert self._writer is not None
        return self._writer


def _tick_ns(b: SignalBlock) -> int:
    """Sample spacing of a block (0 for one sample), so blocks hold whole 100 ms."""
    if len(b) < 2:
        return 0
    return int(b.t_ns[1] - b.t_ns[0])
