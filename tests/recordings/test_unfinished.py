"""Unfinished, truncated and foreign files: read what is there, say what is not, recover."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from recordings import RecordingError, RunState, read, recover
from recordings.recover import default_output
from tests.recordings.helpers import expected_channels, write_run

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def finished(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    samples = write_run(path)
    return path, expected_channels(samples)


@pytest.mark.parametrize("keep", [0.97, 0.8, 0.5, 0.2, 0.05])
def test_a_truncated_file_reads_as_a_prefix_and_unfinished(
    finished: tuple[Path, dict], tmp_path: Path, keep: float
) -> None:
    src, want = finished
    data = src.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * keep)])
    rec = read(cut)
    assert not rec.finished
    assert rec.status.state is RunState.unfinished
    # 97 % cuts into the summary, after the final status: still not "completed"
    last = "completed" if keep > 0.9 else "running"
    assert f"last recorded status: {last}" in rec.status.reason
    assert rec.problems and rec.problems[0].startswith("unfinished")
    for c in rec.channels():
        full = want[c.topic]
        n = len(c)
        assert np.array_equal(c.t_ns, full.t_ns[:n])
        assert c.values.tobytes() == full.values[:n].tobytes()
    fixed = recover(cut)
    assert fixed == default_output(cut)
    again = read(fixed)
    assert again.finished
    # What the cut took is said: channels without samples, and (a cut inside the first
    # chunk, which holds the channel records) the events and results topics.
    assert all("no samples" in p or "not in the file" in p for p in again.problems)
    assert again.status.state is RunState.crashed
    assert f"last recorded status: {last}" in again.status.reason
    assert {c.topic: len(c) for c in again.channels()} == {c.topic: len(c) for c in rec.channels()}


def test_a_file_cut_after_its_final_status_is_still_unfinished(
    finished: tuple[Path, dict], tmp_path: Path
) -> None:
    # Killed between writing "completed" and the footer: never reported as completed.
    data = finished[0].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:-20])
    rec = read(cut)
    assert rec.recorded_status is not None
    assert rec.recorded_status.state is RunState.completed
    assert rec.status.state is RunState.unfinished
    assert "last recorded status: completed" in rec.status.reason
    assert read(recover(cut)).status.state is RunState.crashed


def test_recover_refuses_a_finished_file_and_an_existing_output(
    finished: tuple[Path, dict], tmp_path: Path
) -> None:
    with pytest.raises(RecordingError, match="finished"):
        recover(finished[0], tmp_path / "x.mcap")
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(finished[0].read_bytes()[:5000])
    (tmp_path / "out.mcap").write_bytes(b"")
    with pytest.raises(RecordingError, match="exists"):
        recover(cut, tmp_path / "out.mcap")
    with pytest.raises(RecordingError, match="new file"):
        recover(cut, cut)


def test_a_changed_byte_outside_the_chunks_fails_the_data_sections_crc(
    finished: tuple[Path, dict], tmp_path: Path
) -> None:
    # The reader checks no attachment's or metadata record's CRC: the data section's covers it.
    data = finished[0].read_bytes()
    at = data.index(b"backend = 'sim'")
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data[:at] + b"backend = 'sin'" + data[at + 15 :])
    rec = read(bad)
    assert rec.attachments["rig.toml"].data == b"[motor]\nbackend = 'sin'\n"
    assert rec.problems == [
        "corrupt: the data section fails its CRC (a byte changed after writing)"
    ]
    assert rec.partial
    assert read(finished[0]).problems == []


def test_a_chunk_that_fails_decompression_is_a_problem_not_a_crash(
    finished: tuple[Path, dict], tmp_path: Path
) -> None:
    # A bad byte in the zstd frame fails the decompression before the chunk's CRC is seen.
    with open(finished[0], "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    first = summary.chunk_indexes[0]
    data = bytearray(finished[0].read_bytes())
    records_at = first.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + (4 + 4) + 8  # "zstd"
    assert data[records_at : records_at + 4] == b"\x28\xb5\x2f\xfd"  # the zstd magic
    data[records_at] ^= 0xFF
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(data)
    rec = read(bad)
    assert rec.partial and rec.finished
    assert rec.problems[0].startswith("corrupt: the CHUNK record at byte "), rec.problems


def test_a_file_cut_inside_its_header_is_truncated_not_foreign(
    finished: tuple[Path, dict], tmp_path: Path
) -> None:
    cut = tmp_path / "cut.mcap"
    for n in (9, 30):
        cut.write_bytes(finished[0].read_bytes()[:n])
        with pytest.raises(RecordingError, match=f"truncated: the file ends after {n} bytes"):
            read(cut)
        with pytest.raises(RecordingError, match="truncated"):
            recover(cut, tmp_path / "out.mcap")


def test_bad_files_raise_a_clear_error(tmp_path: Path) -> None:
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    text = tmp_path / "notes.mcap"
    text.write_text("time,torque\n0,1\n")
    with pytest.raises(RecordingError, match="empty"):
        read(empty)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read(text)
    with pytest.raises(RecordingError, match="no such file"):
        read(tmp_path / "missing.mcap")
    with pytest.raises(RecordingError, match="folder"):
        read(tmp_path)


def _foreign_mcap(path: Path, library: str) -> Path:
    """Write an MCAP file with one JSON topic of another schema."""
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(library=library)
        sid = w.register_schema("Pose", "jsonschema", b"{}")
        cid = w.register_channel("/pose", "json", sid)
        w.add_message(cid, 1, json.dumps({"x": 1}).encode(), 1)
        w.finish()
    return path


def test_an_mcap_file_of_another_schema_is_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="not a harpoon-bench recording"):
        read(_foreign_mcap(tmp_path / "other.mcap", "someone-else"))


def test_a_foreign_topic_in_a_recording_is_skipped_and_said(tmp_path: Path) -> None:
    got = read(_foreign_mcap(tmp_path / "mixed.mcap", "harpoon-bench test"))
    assert got.signals == {} and got.events == []
    assert any("/pose" in p and "skipped" in p for p in got.problems)


def test_sigkill_loses_at_most_about_a_second_and_recover_marks_crashed(tmp_path: Path) -> None:
    # A simulated run, paced to the wall clock, recorded by the bench as any run is.
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "tests.recordings.crash_run", str(path)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    last_t = 0
    try:
        first = proc.stdout.readline()  # the run is under way
        assert first.startswith("t "), first
        # Kill it once 2.5 s of bench time has passed, however slowly a loaded machine
        # runs the paced loop (the deadline only bounds a run that stops printing).
        deadline = time.monotonic() + 60.0
        while last_t < 2.5e9 and time.monotonic() < deadline:
            line = proc.stdout.readline()
            assert line, "the recording run ended before it was killed"
            last_t = int(line.split()[1])
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
        proc.stdout.close()
    assert proc.returncode == -signal.SIGKILL
    rec = read(path)
    assert not rec.finished
    assert rec.status.state is RunState.unfinished
    assert "last recorded status: running" in rec.status.reason
    assert last_t > 2e9  # the run lasted what the test thinks
    # Every channel the run declared is there, each up to at most 1 s before the kill ...
    assert {c.topic for c in rec.channels()} == set(rec.metadata.channels)
    assert len(rec.metadata.channels) == 15
    for c in rec.channels():
        lost_s = (last_t - int(c.t_ns[-1])) / 1e9
        assert lost_s <= 1.0, f"{c.topic}: lost {lost_s:.3f} s"
        # ... and whole: every tick (every sample at 10 kHz) from the start, no gaps.
        step = 100_000 if c.channel in ("torque_nm", "torque_v") else 1_000_000
        assert np.all(np.diff(c.t_ns) == step), c.topic
    assert rec.problems == [p for p in rec.problems if p.startswith("unfinished")]
    assert [e.name for e in rec.events][:2] == ["start", "spin_up"]
    fixed = read(recover(path))
    assert fixed.finished and fixed.status.state is RunState.crashed
    assert fixed.problems == []
    assert {c.topic: len(c) for c in fixed.channels()} == {c.topic: len(c) for c in rec.channels()}
