"""A small synthetic bench stream and a recording made of it, shared by the tests."""

from __future__ import annotations

import math
from collections.abc import Collection, Sequence
from pathlib import Path

import numpy as np
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from recordings import (
    Event,
    EventKind,
    Metadata,
    Recorder,
    ResultRow,
    RunStatus,
    Sample,
    SignalBlock,
)

TICK_NS = 1_000_000  # 1 kHz bench loop


def short_sequence(cool_down_s: float = 0.05) -> str:
    """Return a sequence file of one engagement at 500 rpm, 35 rpm apart (about 1 s)."""
    return (
        '[sequence]\nname = "short"\n[steps]\nstable_settle_s = 0.1\nhold_s = 0.1\n'
        f"cool_down_s = {cool_down_s}\n[[sweep]]\nmotor_rpm = [500.0]\ndspeed_rpm = [35.0]\n"
    )


def stream(seconds: float = 0.6, seed: int = 0) -> list[Sample]:
    """Return 1 ms ticks of a 10 kHz torque, a 1 kHz speed, a plant channel, events, results."""
    rng = np.random.default_rng(seed)
    out: list[Sample] = []
    n_ticks = round(seconds * 1000)
    for k in range(n_ticks):
        t0 = k * TICK_NS
        t10 = t0 + np.arange(10, dtype=np.int64) * 100_000
        torque = rng.normal(0.0, 50.0, 10)
        if k == 3:  # values the file must keep bit for bit
            torque[:4] = [math.nan, -0.0, math.inf, 5e-324]
        out.append(SignalBlock("torque_nm", "Nm", t10, torque))
        out.append(SignalBlock("motor_speed_rpm", "rpm", t10[:1], rng.normal(1800.0, 1.0, 1)))
        out.append(SignalBlock("sleeve_travel_mm", "mm", t10[:1], np.array([k * 1e-3]), plant=True))
        if k % 100 == 0:
            out.append(Event(t0, EventKind.stage, "stage", str(k // 100 % 7), k // 100 % 7))
        if k == 250:
            out.append(Event(t0, EventKind.warning, "torque_nm", "above 150 Nm", 162.5, "x"))
            out.append(Event(t0, EventKind.step, "fire_valve"))
    out.append(
        ResultRow(
            n_ticks * TICK_NS,
            1,
            {"speed_rpm": 1800.0, "torque_peak_nm": 162.5, "engaging_time_s": 0.0123},
            {"speed_rpm": "rpm", "torque_peak_nm": "Nm", "engaging_time_s": "s"},
            False,
            "torque peak above the 150 Nm alarm",
        )
    )
    return out


def metadata() -> Metadata:
    """Return provenance as the bench would fill it."""
    return Metadata.for_this_process(
        rig_file="rigs/sim.toml",
        sequence_file="seq/sweep.toml",
        calibration="cal-1234",
        model_parameters='{"k_rg": 2500}',
        backend="sim",
        seed=7,
        extra={"operator": "tester"},
    )


def write_run(
    path: Path, samples: list[Sample] | None = None, status: RunStatus | None = None
) -> list[Sample]:
    """Record a stream to path; return what was recorded."""
    samples = stream() if samples is None else samples
    with Recorder(path, metadata(), flush_interval_s=0.2) as rec:
        rec.attach("rig.toml", b"[motor]\nbackend = 'sim'\n", "application/toml")
        for s in samples:
            rec(s)
        if status is not None:
            rec.close(status)
    return samples


def expected_channels(samples: Sequence[Sample]) -> dict[str, SignalBlock]:
    """Concatenate the blocks of each channel, as the reader should return them."""
    parts: dict[str, list[SignalBlock]] = {}
    for s in samples:
        if isinstance(s, SignalBlock):
            parts.setdefault(s.topic, []).append(s)
    return {
        topic: SignalBlock(
            bs[0].channel,
            bs[0].unit,
            np.concatenate([b.t_ns for b in bs]),
            np.concatenate([b.values for b in bs]),
            bs[0].plant,
        )
        for topic, bs in parts.items()
    }


def rewrite(src: Path, dst: Path, *, drop: Collection[str] = (), chunk_size: int = 1 << 20) -> Path:
    """Copy a finished recording without the topics in ``drop``, in chunks of chunk_size.

    Schemas and channels are registered first, so they sit in the first chunk, as the
    recorder's declared channels do.
    """
    with open(src, "rb") as f, open(dst, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(out, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        w.start(library=reader.get_header().library)
        schemas = {
            i: w.register_schema(s.name, s.encoding, s.data) for i, s in summary.schemas.items()
        }
        channels = {
            i: w.register_channel(c.topic, c.message_encoding, schemas[c.schema_id], c.metadata)
            for i, c in sorted(summary.channels.items())
            if c.topic not in drop
        }
        for md in reader.iter_metadata():
            w.add_metadata(md.name, md.metadata)
        for a in reader.iter_attachments():
            w.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
        for _, ch, m in reader.iter_messages(log_time_order=False):
            if ch.id in channels:
                w.add_message(channels[ch.id], m.log_time, m.data, m.publish_time, m.sequence)
        w.finish()
    return dst
