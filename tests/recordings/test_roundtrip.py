"""Recorder and reader: a run comes back exactly, with its status, provenance and files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from recordings import (
    Event,
    EventKind,
    Metadata,
    Recorder,
    RecordingError,
    ResultRow,
    RunState,
    RunStatus,
    Sample,
    SignalBlock,
    read,
)
from tests.recordings.helpers import (
    expected_channels,
    rewrite,
    short_sequence,
    stream,
    write_run,
)


def test_every_channel_event_and_result_comes_back_bit_for_bit(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    samples = write_run(path)
    rec = read(path)
    assert rec.finished
    assert rec.status.state is RunState.completed
    assert rec.problems == []
    got = {c.topic: c for c in rec.channels()}
    want = expected_channels(samples)
    assert (
        set(got)
        == set(want)
        == {
            "/signals/torque_nm",
            "/signals/motor_speed_rpm",
            "/plant/sleeve_travel_mm",
        }
    )
    for topic, block in want.items():
        assert got[topic] == block, topic  # SignalBlock equality compares the bytes
        assert got[topic].t_ns.dtype == np.int64 and got[topic].values.dtype == np.float64
    assert rec.signals["torque_nm"].unit == "Nm"
    assert rec.plant["sleeve_travel_mm"].plant
    assert rec.events == [s for s in samples if isinstance(s, Event)]
    assert rec.results == [s for s in samples if isinstance(s, ResultRow)]
    assert rec.results[0].passed is False
    assert rec.results[0].units["torque_peak_nm"] == "Nm"


def test_a_simulated_run_comes_back_bit_for_bit(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Tee the bench's own stream as the recorder is handed it, then read the file back.
    from bench.run import run_sequence

    sent: list[Sample] = []
    put = Recorder.put

    def tee(self: Recorder, s: Sample) -> None:
        if isinstance(s, SignalBlock):  # a copy: what the bench produced, whatever happens
            sent.append(SignalBlock(s.channel, s.unit, s.t_ns.copy(), s.values.copy(), s.plant))
        else:
            sent.append(s)
        put(self, s)

    monkeypatch.setattr(Recorder, "put", tee)
    monkeypatch.setattr(Recorder, "__call__", tee)
    seq = tmp_path / "seq.toml"
    seq.write_text(short_sequence(), encoding="utf-8")
    res = run_sequence(seq, "sim", out=tmp_path / "run.mcap")
    assert res.recording is not None
    rec = read(res.recording)
    assert rec.finished and rec.status.state is RunState.completed and rec.problems == []
    want = expected_channels(sent)
    assert set(want) == set(rec.metadata.channels)  # the run declared what it sent
    assert len(want) == 15 and all(len(c) > 1000 for c in want.values())
    got = {c.topic: c for c in rec.channels()}
    assert set(got) == set(want)
    for topic, block in want.items():
        assert got[topic] == block, topic  # bit for bit (SignalBlock equality compares bytes)
    assert rec.events == [s for s in sent if isinstance(s, Event)]
    assert rec.results == [s for s in sent if isinstance(s, ResultRow)] == res.outcome.rows
    assert len(rec.results) == 1


def test_metadata_attachments_and_status_history(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_run(path, status=RunStatus(RunState.tripped, "torque_nm above trip level 300 Nm"))
    rec = read(path)
    m = rec.metadata
    assert (m.rig_file, m.sequence_file, m.calibration, m.backend, m.seed) == (
        "rigs/sim.toml",
        "seq/sweep.toml",
        "cal-1234",
        "sim",
        7,
    )
    assert m.model_parameters == '{"k_rg": 2500}'
    assert m.extra == {"operator": "tester"}
    assert m.software_version and m.host and m.start_time_ns > 0
    assert rec.attachments["rig.toml"].data == b"[motor]\nbackend = 'sim'\n"
    assert rec.attachments["rig.toml"].media_type == "application/toml"
    assert [s.state for s in rec.statuses] == [RunState.running, RunState.tripped]
    assert rec.status.reason == "torque_nm above trip level 300 Nm"
    assert rec.status.t_ns == 600 * 1_000_000  # the last sample's time, set by the recorder


def test_blocks_are_about_100_ms_and_the_mcap_library_reads_the_file(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_run(path)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {c.id: c.topic for c in summary.channels.values()}
        counts = {topics[k]: n for k, n in summary.statistics.channel_message_counts.items()}
        units = {c.topic: c.metadata.get("unit") for c in summary.channels.values()}
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
    # 0.6 s of data in blocks of 100 ms: 6 messages a channel, cut at the flush timer at most
    # once more per flush (every 0.2 s here); never one message per tick.
    assert 6 <= counts["/signals/torque_nm"] <= 12
    assert units["/signals/torque_nm"] == "Nm"
    assert units["/plant/sleeve_travel_mm"] == "mm"


def test_an_exception_in_the_with_block_records_crashed(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with pytest.raises(ZeroDivisionError), Recorder(path, Metadata()) as rec:
        rec(SignalBlock("x", "V", np.array([5]), np.array([1.0])))
        _ = 1 / 0
    got = read(path)
    assert got.finished
    assert got.status.state is RunState.crashed
    assert "ZeroDivisionError" in got.status.reason


def test_a_declared_channel_without_samples_is_listed_empty(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    with Recorder(path, Metadata()) as rec:
        rec.declare("valve_state", "1")
        rec(Event(0, EventKind.info, "start"))
    got = read(path)
    assert len(got.signals["valve_state"]) == 0
    assert got.signals["valve_state"].unit == "1"
    assert any("valve_state" in p for p in got.problems)


def test_the_run_records_channels_are_declared_and_each_one_checked(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    channels = {"/signals/torque_nm": "Nm", "/signals/valve_state": "1", "/plant/stage": "-"}
    with Recorder(path, Metadata(channels=channels)) as rec:
        rec(SignalBlock("torque_nm", "Nm", np.array([5]), np.array([1.0])))
    got = read(path)
    assert got.metadata.channels == channels
    assert {c.topic: (c.unit, len(c)) for c in got.channels()} == {
        "/signals/torque_nm": ("Nm", 1),
        "/signals/valve_state": ("1", 0),  # declared at the start, so present and empty
        "/plant/stage": ("-", 0),
    }
    assert got.problems == [
        "channel /signals/valve_state: no samples",
        "channel /plant/stage: no samples",
    ]
    assert got.partial
    with pytest.raises(ValueError, match=r"metadata\.channels"):
        Recorder(tmp_path / "x.mcap", Metadata(channels={"torque_nm": "Nm"}))


def test_a_channel_of_the_run_record_missing_from_the_file_is_a_problem(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    channels = {"/signals/torque_nm": "Nm", "/signals/torque_v": "V"}
    with Recorder(path, Metadata(channels=channels)) as rec:
        rec(SignalBlock("torque_nm", "Nm", np.array([5]), np.array([1.0])))
        rec(SignalBlock("torque_v", "V", np.array([5]), np.array([2.0])))
    assert read(path).problems == []
    got = read(rewrite(path, tmp_path / "cut.mcap", drop={"/signals/torque_v"}))
    assert got.problems == [
        "channel /signals/torque_v: in the run's channel list, but not in the file"
    ]
    assert got.partial and "torque_v" not in got.signals


@pytest.mark.parametrize(
    ("drop", "problem"),
    [
        ("/results", "topic /results: not in the file; the run's result rows are lost"),
        ("/events", "topic /events: not in the file; the run's events are lost"),
    ],
)
def test_a_recording_without_its_events_or_results_topic_is_partial(
    tmp_path: Path, drop: str, problem: str
) -> None:
    path = tmp_path / "run.mcap"
    write_run(path)
    assert read(path).problems == []
    got = read(rewrite(path, tmp_path / "cut.mcap", drop={drop}))
    assert got.problems == [problem] and got.partial


def test_a_recording_without_its_run_record_is_partial(tmp_path: Path) -> None:
    # What `recover` makes of a file cut inside its run metadata: ours by its header and
    # schemas, finished, but with no provenance.
    path = tmp_path / "run.mcap"
    write_run(path)
    bare = tmp_path / "bare.mcap"
    with open(path, "rb") as f, open(bare, "wb") as out:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None
        w = Writer(out)
        w.start(library=reader.get_header().library)
        ids = {i: w.register_schema(s.name, s.encoding, s.data) for i, s in summary.schemas.items()}
        for c in summary.channels.values():
            w.register_channel(c.topic, c.message_encoding, ids[c.schema_id], c.metadata)
        w.finish()
    got = read(bare)
    assert got.finished and got.partial
    assert any(p.startswith("no run record (harpoon.run metadata)") for p in got.problems)


def test_a_unit_change_mid_run_fails_loudly(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "run.mcap", Metadata()).start()
    rec(SignalBlock("speed", "rpm", np.array([1]), np.array([1.0])))
    rec(SignalBlock("speed", "rad/s", np.array([2]), np.array([1.0])))
    with pytest.raises(RecordingError, match="unit changed"):
        rec.close()


def test_recorder_rejects_bad_settings_and_use_after_close(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="flush_interval_s"):
        Recorder(tmp_path / "a.mcap", Metadata(), flush_interval_s=5.0)
    rec = Recorder(tmp_path / "a.mcap", Metadata()).start()
    with pytest.raises(ValueError, match="running"):
        rec.close(RunStatus(RunState.running))
    rec2 = Recorder(tmp_path / "b.mcap", Metadata())
    with pytest.raises(RecordingError, match="not started"):
        rec2(Event(0, EventKind.info, "x"))
    with Recorder(tmp_path / "c.mcap", Metadata()) as rec3:
        pass
    with pytest.raises(RecordingError, match="closed"):
        rec3(Event(0, EventKind.info, "x"))
    with (
        pytest.raises(ValueError, match="t_ns < 0"),
        Recorder(tmp_path / "d.mcap", Metadata()) as r,
    ):
        r(SignalBlock("x", "V", np.array([-1]), np.array([1.0])))


def test_a_recorder_never_writes_over_a_file(tmp_path: Path) -> None:
    taken = tmp_path / "taken.mcap"
    taken.write_bytes(b"another run")
    with pytest.raises(RecordingError, match="exists already"):
        Recorder(taken, Metadata()).start()
    assert taken.read_bytes() == b"another run"


def test_signal_block_validates_its_arrays() -> None:
    with pytest.raises(ValueError, match="one length"):
        SignalBlock("x", "V", np.arange(3), np.arange(2.0))
    with pytest.raises(TypeError, match="integer nanoseconds"):
        SignalBlock("x", "V", np.array([0.5]), np.array([1.0]))
    with pytest.raises(ValueError, match="not starting with"):
        SignalBlock("/x", "V", np.arange(1), np.arange(1.0))
    assert SignalBlock("x", "V", np.array([1, 2]), np.array([1, 2])).values.dtype == np.float64


def test_stream_helper_is_what_the_tests_think() -> None:
    s = stream(0.01)
    assert sum(isinstance(x, SignalBlock) for x in s) == 30
