"""Schema encoding, the documented .proto, replay order and pacing, Rerun export."""

from __future__ import annotations

import os
import re
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from recordings import (
    Event,
    RecordingError,
    ResultRow,
    SignalBlock,
    read,
    replay,
    schema,
    signal_topic,
)
from tests.recordings.helpers import expected_channels, write_run

DOC = Path(__file__).resolve().parents[2] / "docs" / "recording-format.md"


@given(
    arrays(np.int64, st.integers(0, 50)),
    st.text(max_size=8),
    st.text(max_size=4),
)
def test_hand_encoding_is_what_protobuf_writes_and_reads(
    t: np.ndarray, channel: str, unit: str
) -> None:
    v = np.frombuffer(np.random.default_rng(0).bytes(8 * len(t)), np.float64)
    data = schema.encode_signal_block(channel, unit, t, v)
    cls = schema.CLASSES["SignalBlock"]
    msg = cls(channel=channel, unit=unit, t_ns=t.tolist(), values=v.tolist())
    assert data == msg.SerializeToString()
    got = schema.decode_signal_block(data)
    assert got[:2] == (channel, unit)
    assert np.array_equal(got[2], t) and got[3].tobytes() == v.tobytes()


def test_unusual_but_valid_protobuf_decodes_through_the_fallback() -> None:
    cls = schema.CLASSES["SignalBlock"]
    a = cls(channel="x", t_ns=[1], values=[2.0]).SerializeToString()
    b = cls(t_ns=[3], values=[4.0]).SerializeToString()
    # two pieces of the repeated fields: protobuf concatenates them
    _, _, t, v = schema.decode_signal_block(a + b)
    assert t.tolist() == [1, 3] and v.tolist() == [2.0, 4.0]


def test_the_documented_proto_matches_the_schema() -> None:
    text = DOC.read_text()
    block = text.split("```proto\n", 1)[1].split("```", 1)[0]
    assert block == schema.proto_text()


def test_the_documented_channels_are_the_ones_a_run_records() -> None:
    from bench.sequencer import recorded_channels

    rows = re.findall(r"^\| `(/\w+/\w+)` \| `([^`]*)` \|", DOC.read_text(), re.M)
    assert rows == [(signal_topic(n, p), u) for n, u, p in recorded_channels(True)]


def test_replay_yields_the_recorded_stream_in_time_order(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    samples = write_run(path)
    out = list(replay(path))
    times = [s.t_ns[-1] if isinstance(s, SignalBlock) else s.t_ns for s in out]
    assert times == sorted(times)
    assert [s for s in out if isinstance(s, Event)] == [s for s in samples if isinstance(s, Event)]
    assert [s for s in out if isinstance(s, ResultRow)] == [
        s for s in samples if isinstance(s, ResultRow)
    ]
    blocks = [s for s in out if isinstance(s, SignalBlock)]
    assert all(0 < s.t_ns[-1] - s.t_ns[0] < 100_000_000 for s in blocks if s.channel == "torque_nm")
    # the blocks, put together, are the run
    assert expected_channels(blocks) == expected_channels(samples)


def test_replay_paces_at_the_recorded_rate(tmp_path: Path) -> None:
    path = tmp_path / "run.mcap"
    write_run(path)
    now = [0.0]

    def sleep(dt: float) -> None:
        now[0] += dt

    list(replay(path, realtime=True, speed=2.0, sleep=sleep, clock=lambda: now[0]))
    rec = read(path)
    assert now[0] == pytest.approx(rec.duration_s / 2.0, abs=0.1)


@pytest.mark.parametrize("how", ["loaded", "from the file, in chunks"])
def test_rrd_export_opens_with_rerun_and_holds_every_entity(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, how: str
) -> None:
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from recordings import rerun_export

    path = tmp_path / "run.mcap"
    write_run(path)
    rec = read(path)
    if how == "loaded":
        rows = rerun_export.export_rrd(rec, tmp_path / "run.rrd")
    else:
        # Streamed while the file is read: chunks smaller than a channel, and a remainder.
        monkeypatch.setattr(rerun_export, "CHUNK_ROWS", 1000 + 7)
        again, rows = rerun_export.convert(path, tmp_path / "run.rrd")
        assert again.summary() == rec.summary()
    reader = RrdReader(tmp_path / "run.rrd")
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1
    found: dict[str, int] = {}
    torque_t, torque_v = [], []
    for chunk in reader.stream():
        if not chunk.is_static:
            found[chunk.entity_path] = found.get(chunk.entity_path, 0) + chunk.num_rows
        if chunk.entity_path == "/torques/torque_nm" and not chunk.is_static:
            batch = chunk.to_record_batch()
            names = batch.schema.names
            t_col = next(n for n in names if n.endswith("bench_time"))
            v_col = next(n for n in names if "scalars" in n.lower())
            torque_t.append(batch.column(t_col).cast("int64").to_numpy())
            torque_v.append(batch.column(v_col).flatten().to_numpy())
    # Every torque sample, in order, bit for bit.
    order = np.argsort(np.concatenate(torque_t), kind="stable")
    assert np.array_equal(np.concatenate(torque_t)[order], rec.signals["torque_nm"].t_ns)
    got, want = np.concatenate(torque_v)[order], rec.signals["torque_nm"].values
    assert np.array_equal(got, want, equal_nan=True)  # NaN, inf, -0.0, 5e-324 too
    assert found["/torques/torque_nm"] == len(rec.signals["torque_nm"]) == 6000
    assert found["/speeds/motor_speed_rpm"] == 600
    assert found["/travel/plant/sleeve_travel_mm"] == 600
    assert found["/states/stage"] == 6
    assert found["/log"] == len(rec.events)
    assert found["/results/values/torque_peak_nm"] == 1
    assert {k: v for k, v in rows.items() if k != "/results/table"} == found


def test_rrd_recording_id_waits_for_the_run_record(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # A recovered file carries its metadata after the samples: the blocks the reader hands
    # on early come with no run record yet. The stream is named from the run record all the
    # same, as when the loaded recording is exported.
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from recordings import reader, rerun_export
    from recordings.types import Metadata

    path = tmp_path / "run.mcap"
    write_run(path)
    rerun_export.export_rrd(read(path), tmp_path / "loaded.rrd")
    real = reader._provenance

    def late(w, *, report=True):  # type: ignore[no-untyped-def]
        return real(w) if report else (Metadata(), [])

    monkeypatch.setattr(reader, "_provenance", late)
    monkeypatch.setattr(rerun_export, "CHUNK_ROWS", 1000)
    rerun_export.convert(path, tmp_path / "streamed.rrd")
    ids = [
        RrdReader(tmp_path / f"{name}.rrd").recordings()[0].recording_id
        for name in ("loaded", "streamed")
    ]
    assert ids[0] == ids[1] and not ids[0].startswith(str(tmp_path))


def test_without_rerun_the_error_names_the_extra(monkeypatch: pytest.MonkeyPatch) -> None:
    from recordings import rerun_export

    monkeypatch.setitem(sys.modules, "rerun", None)
    with pytest.raises(RecordingError, match=r'pip install "harpoon-bench\[viewer\]"'):
        rerun_export.require_rerun()


def _views(container: Any) -> Iterator[tuple[Any, Any]]:
    """Yield (parent container, view) for every view of a blueprint container."""
    for item in container.contents:
        if hasattr(item, "origin"):
            yield container, item
        else:
            yield from _views(item)


def test_the_blueprint_stacks_speeds_torques_travel_states_and_results_on_one_timeline(
    tmp_path: Path,
) -> None:
    rr = pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from recordings import rerun_export
    from recordings.samples import path as sample

    bp = rerun_export.blueprint(rr)
    views = {v.origin: (v.class_identifier, id(parent)) for parent, v in _views(bp.root_container)}
    stacked = ["/speeds", "/torques", "/travel", "/states", "/results/values"]
    assert [views[o][0] for o in stacked] == ["TimeSeries"] * len(stacked)
    assert len({views[o][1] for o in stacked}) == 1  # one column, one above the other
    assert views["/voltages"][0] == "TimeSeries"
    assert views["/log"][0] == "TextLog" and views["/results/table"][0] == "TextDocument"

    # A real run's .rrd: each view's origin holds what its name says, all on bench_time.
    rec = read(sample("engagements-500rpm.mcap"))
    rerun_export.export_rrd(rec, tmp_path / "run.rrd")
    entities: set[str] = set()
    timelines: set[str] = set()
    for chunk in RrdReader(tmp_path / "run.rrd").stream():
        if not chunk.is_static and not chunk.entity_path.startswith("/__"):
            entities.add(chunk.entity_path)
            timelines.update(chunk.timeline_names)
    assert timelines == {rerun_export.TIMELINE}

    def under(origin: str) -> set[str]:
        return {e for e in entities if e.startswith(origin + "/")}

    assert {"/speeds/motor_speed_rpm", "/speeds/encoder_speed_rpm"} <= under("/speeds")
    assert {"/torques/torque_nm", "/torques/motor_torque_nm"} <= under("/torques")
    assert under("/travel") == {"/travel/plant/sleeve_travel_m"}
    assert under("/states") == {"/states/step", "/states/stage"}  # sequencer, synchronizer
    assert "/results/values/torque_peak_nm" in under("/results/values")
    assert under("/voltages") == {"/voltages/torque_v"}  # volts, not with the torques
    # every entity with data is in some view
    assert all(any(e == o or e.startswith(o + "/") for o in views) for e in entities)


def test_git_revision_is_the_checkouts_own_or_the_one_built_in(tmp_path: Path) -> None:
    import shutil
    import subprocess

    from recordings.types import _git_revision

    if shutil.which("git") is None:
        pytest.skip("no git on this machine")

    def git(*args: str, cwd: Path) -> str:
        return subprocess.run(
            ["git", *args], cwd=cwd, check=True, capture_output=True, text=True,
            env={"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t",
                 "GIT_COMMITTER_EMAIL": "t@t", "HOME": str(tmp_path), "PATH": os.environ["PATH"]},
        ).stdout.strip()  # fmt: skip

    repo = tmp_path / "repo"
    repo.mkdir()
    git("init", "-q", cwd=repo)
    (repo / "f").write_text("x")
    git("add", "f", cwd=repo)
    git("commit", "-q", "-m", "one", cwd=repo)
    head = git("rev-parse", "--short=12", "HEAD", cwd=repo)
    built = tmp_path / "_revision.txt"
    # The package's folder is the top of a work tree: that tree's revision.
    assert _git_revision(repo, built) == head
    (repo / "f").write_text("changed")
    assert _git_revision(repo, built) == head + "-dirty"
    # An installed copy inside some other repository (a venv in a checkout): never that
    # repository's revision, but the one written in at build time, or "" without it.
    site = repo / ".venv" / "site-packages"
    site.mkdir(parents=True)
    assert _git_revision(site, built) == ""
    built.write_text("0123456789ab\n", encoding="utf-8")
    assert _git_revision(site, built) == "0123456789ab"
