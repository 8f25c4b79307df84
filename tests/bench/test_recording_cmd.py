"""harpoon-bench info, replay, view, recover, export: output and bad input."""

from __future__ import annotations

import csv
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer
from typer.testing import CliRunner

from bench.cli import app
from recordings import RunState, read
from recordings.samples import path as sample
from tests.recordings.helpers import rewrite, write_run

runner = CliRunner()
READERS = ["info", "replay", "view", "export"]  # the commands that show a recording


def _args(command: str, path: Path, tmp_path: Path) -> list[str]:
    if command == "view":
        return [command, str(path), "--save", str(tmp_path / "out.rrd")]
    if command == "export":
        return [command, str(path), str(tmp_path / "out")]
    return [command, str(path)]


@pytest.fixture(scope="module")
def run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cli") / "run.mcap"
    write_run(path)
    return path


@pytest.fixture()
def cut(run: Path, tmp_path: Path) -> Path:
    path = tmp_path / "cut.mcap"
    path.write_bytes(run.read_bytes()[: run.stat().st_size // 2])
    return path


def test_replay_json_has_status_channels_and_results(run: Path) -> None:
    res = runner.invoke(app, ["replay", str(run), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["finished"] is True and data["status"] == "completed"
    assert data["channels"]["/signals/torque_nm"] == {"unit": "Nm", "samples": 6000}
    assert data["results"][0]["values"]["torque_peak_nm"] == 162.5
    assert data["results"][0]["passed"] is False
    assert data["duration_s"] == pytest.approx(0.6)


def test_replay_and_info_print_tables(run: Path) -> None:
    res = runner.invoke(app, ["replay", str(run)], env={"COLUMNS": "80"})
    assert res.exit_code == 0, res.output
    assert "completed" in res.stdout and "torque_peak_nm" in res.stdout
    assert "[Nm]" in res.stdout and "[rpm]" in res.stdout  # units, not taken as markup
    # On an 80-column terminal the table grows wider rather than cut a number.
    for row in read(run).results:
        for v in row.values.values():
            if math.isfinite(v):
                assert f"{v:.6g}" in res.stdout, (v, res.stdout)
    res = runner.invoke(app, ["info", str(run)])
    assert res.exit_code == 0, res.output
    assert "/plant/sleeve_travel_mm" in res.stdout and "10000 Hz" in res.stdout


def test_an_unfinished_file_is_shown_as_such_and_recovered(cut: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["info", str(cut), "--json"])
    assert res.exit_code == 2, res.output  # a partial result
    data = json.loads(res.stdout)
    assert data["finished"] is False and data["status"] == "unfinished"
    assert data["partial"] is True
    assert "not finished" in res.stderr
    out = tmp_path / "fixed.mcap"
    res = runner.invoke(app, ["recover", str(cut), "-o", str(out)])
    # Written and finished, status crashed; but the cut took the events' and the results'
    # channel records with it: said, and exit 2, as replay of the copy says.
    assert res.exit_code == 2, res.output
    assert f"{out} written: status crashed" in res.stderr
    assert "the run's result rows are lost" in res.stderr and "partial result" in res.stderr
    assert read(out).status.state is RunState.crashed and read(out).finished
    res = runner.invoke(app, ["recover", str(cut), "-o", str(out)])
    assert res.exit_code == 2 and "exists" in res.stderr


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (None, "no such file"),
        (b"", "empty"),
        (b"t,torque\n0,1\n", "not an MCAP file"),
    ],
)
@pytest.mark.parametrize("command", ["info", "replay", "view", "recover", "export"])
def test_bad_input_exits_2_with_a_message(
    tmp_path: Path, command: str, content: bytes | None, message: str
) -> None:
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    args = [command, str(path)] + ([str(tmp_path / "out")] if command == "export" else [])
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    assert message in res.stderr
    assert "Traceback" not in res.output
    assert not (tmp_path / "bad.rrd").exists()  # no half-written output left behind


@pytest.fixture(scope="module")
def chunked(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A shipped sample rewritten in chunks of 256 kB (a fast simulated run makes few)."""
    out = tmp_path_factory.mktemp("chunked") / "whole.mcap"
    return rewrite(sample("tripped.mcap"), out, chunk_size=256 * 1024)


@pytest.mark.parametrize("command", READERS)
def test_a_truncated_file_is_a_labelled_partial_result_with_exit_2(
    chunked: Path, tmp_path: Path, command: str
) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(chunked.read_bytes()[: chunked.stat().st_size * 6 // 10])
    res = runner.invoke(app, _args(command, cut, tmp_path))
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    assert "not finished" in res.stderr
    assert f"partial result: {cut} is unfinished" in res.stderr
    assert "problem: unfinished" in res.output
    if command in ("info", "replay"):
        assert "file UNFINISHED; PARTIAL" in res.stdout
    # what it holds is shown all the same
    n = len(read(cut).signals["torque_nm"])
    assert 0 < n < len(read(chunked).signals["torque_nm"])
    if command == "replay":
        assert f"/signals/torque_nm {n}" in res.stdout
    elif command == "view":
        assert (tmp_path / "out.rrd").exists() and "PARTIAL" in res.stderr
    elif command == "export":
        with open(tmp_path / "out" / "torque_nm.csv") as f:
            assert sum(1 for _ in f) == n + 1
    # recover is the way out: a finished copy, exit 0, and it reads whole
    fixed = tmp_path / "fixed.mcap"
    res = runner.invoke(app, ["recover", str(cut), "-o", str(fixed)])
    assert res.exit_code == 0, res.output
    assert runner.invoke(app, ["replay", str(fixed)]).exit_code == 0


@pytest.mark.parametrize("command", [*READERS, "recover"])
def test_a_file_cut_inside_its_header_is_reported_as_truncated(
    run: Path, tmp_path: Path, command: str
) -> None:
    tiny = tmp_path / "tiny.mcap"
    tiny.write_bytes(run.read_bytes()[:30])
    res = runner.invoke(app, _args(command, tiny, tmp_path))
    assert res.exit_code == 2, res.output
    assert "truncated" in res.stderr and "not a harpoon-bench recording" not in res.stderr
    assert "Traceback" not in res.output


@pytest.mark.parametrize("command", [*READERS, "recover"])
def test_an_mcap_file_of_another_schema_exits_2(tmp_path: Path, command: str) -> None:
    other = tmp_path / "other.mcap"
    with open(other, "wb") as f:
        w = Writer(f)
        w.start(library="someone-else")
        sid = w.register_schema("Pose", "jsonschema", b"{}")
        cid = w.register_channel("/pose", "json", sid)
        w.add_message(cid, 1, json.dumps({"x": 1}).encode(), 1)
        w.finish()
    res = runner.invoke(app, _args(command, other, tmp_path))
    assert res.exit_code == 2, res.output
    assert "an MCAP file, but not a harpoon-bench recording" in res.stderr
    assert "Traceback" not in res.output
    assert not (tmp_path / "out.rrd").exists() and not (tmp_path / "out").exists()


@pytest.fixture(scope="module")
def no_torque(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A shipped sample with its torque channels taken out (Channel records and messages)."""
    out = tmp_path_factory.mktemp("missing") / "no-torque.mcap"
    drop = {"/signals/torque_nm", "/signals/torque_v"}
    return rewrite(sample("engagements-500rpm.mcap"), out, drop=drop)


@pytest.mark.parametrize("command", READERS)
def test_a_missing_channel_is_a_labelled_partial_result_with_exit_2(
    no_torque: Path, tmp_path: Path, command: str
) -> None:
    res = runner.invoke(app, _args(command, no_torque, tmp_path))
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    for topic in ("/signals/torque_nm", "/signals/torque_v"):
        line = f"problem: channel {topic}: in the run's channel list, but not in the file"
        assert res.output.count(line) == 1, res.output
    assert f"partial result: {no_torque} has 2 problems" in res.stderr
    if command in ("info", "replay"):
        assert "PARTIAL (2 problems" in res.stdout


def test_json_of_a_recording_with_a_missing_channel_says_partial(no_torque: Path) -> None:
    res = runner.invoke(app, ["replay", str(no_torque), "--json"])
    assert res.exit_code == 2, res.output
    data = json.loads(res.stdout)
    assert data["partial"] is True and data["finished"] is True
    assert "/signals/torque_nm" not in data["channels"]
    assert len(data["problems"]) == 2


@pytest.fixture(scope="module")
def damaged(chunked: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """The chunked sample with one byte of its first chunk flipped.

    The first chunk holds every Schema and Channel record (as the recorder's declared
    channels do): without the summary's copies the other chunks' messages could not be
    read. Returns the file and, per topic, the messages outside the first chunk.
    """
    with open(chunked, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and len(summary.chunk_indexes) >= 3
        first = summary.chunk_indexes[0]
        rest: dict[str, int] = {}
        for _, ch, m in reader.iter_messages(log_time_order=False):
            if m.log_time > first.message_end_time:
                rest[ch.topic] = rest.get(ch.topic, 0) + 1
    data = bytearray(chunked.read_bytes())
    data[first.chunk_start_offset + first.chunk_length // 2] ^= 0x10
    out = tmp_path_factory.mktemp("damaged") / "damaged.mcap"
    out.write_bytes(data)
    return out, rest


def test_a_damaged_chunk_loses_only_its_own_messages(damaged: tuple[Path, dict]) -> None:
    path, rest = damaged
    rec = read(path)
    assert rec.finished and rec.partial
    assert rec.status.state is RunState.tripped  # the status record is outside the chunk
    assert len(rec.problems) == len(set(rec.problems)) <= 4, rec.problems
    assert rec.problems[0].startswith("corrupt: the CHUNK record")
    assert not any("unknown channel" in p for p in rec.problems)
    assert any("messages lost" in p and "/signals/torque_nm" in p for p in rec.problems)
    # every message outside the damaged chunk is read
    assert {c.topic for c in rec.channels()} == {t for t in rest if t.startswith("/s")} | {
        t for t in rest if t.startswith("/plant/")
    }
    assert rec.message_count == sum(rest.values())
    assert all(len(c) > 0 for c in rec.channels())


def test_without_a_sound_summary_each_lost_channel_is_one_counted_line(
    damaged: tuple[Path, dict], tmp_path: Path
) -> None:
    path, rest = damaged
    data = bytearray(path.read_bytes())
    data[-(8 + 29 + 10)] ^= 0x01  # in the summary section, before the footer: its CRC fails
    both = tmp_path / "both.mcap"
    both.write_bytes(data)
    rec = read(both)
    assert rec.signals == {} and rec.plant == {}  # nothing says what the channels were
    lines = [p for p in rec.problems if "on unknown channel" in p]
    assert len(lines) == len(rest) == len(set(lines))  # one line per channel, not per message
    counts = [int(re.match(r"(\d+) messages? on unknown channel \d+ skipped", p)[1]) for p in lines]
    assert sum(counts) == sum(rest.values())


def test_replay_and_view_of_a_damaged_file_show_what_is_left_and_exit_2(
    damaged: tuple[Path, dict], tmp_path: Path
) -> None:
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    path, _ = damaged
    rec = read(path)
    n = len(rec.signals["torque_nm"])
    res = runner.invoke(app, ["replay", str(path)])
    assert res.exit_code == 2, res.output
    assert "file finished; PARTIAL" in res.stdout
    assert f"/signals/torque_nm {n}" in res.stdout
    assert res.stderr.count("problem: corrupt: the CHUNK record") == 1
    assert "unknown channel" not in res.output
    out = tmp_path / "damaged.rrd"
    res = runner.invoke(app, ["view", str(path), "--save", str(out)])
    assert res.exit_code == 2, res.output
    assert "PARTIAL" in res.stderr and "problem: corrupt" in res.stderr
    rows = sum(
        c.num_rows
        for c in RrdReader(out).stream()
        if c.entity_path == "/torques/torque_nm" and not c.is_static
    )
    assert rows == n > 0


def test_recover_of_a_finished_file_exits_2(run: Path) -> None:
    res = runner.invoke(app, ["recover", str(run)])
    assert res.exit_code == 2 and "nothing to recover" in res.stderr


def test_view_save_writes_an_rrd_without_a_viewer(run: Path, tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    from rerun.chunk import RrdReader

    from recordings.rerun_export import entity_path

    out = tmp_path / "run.rrd"
    res = runner.invoke(app, ["view", str(run), "--save", str(out)])
    assert res.exit_code == 0, res.output
    rec = read(run)
    rows: dict[str, int] = {}
    for chunk in RrdReader(out).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    # every sample of every channel, every event, the result, under the blueprint's groups
    assert {entity_path(c): rows.get(entity_path(c)) for c in rec.channels()} == {
        "/torques/torque_nm": 6000,
        "/speeds/motor_speed_rpm": 600,
        "/travel/plant/sleeve_travel_mm": 600,
    }
    assert rows["/log"] == len(rec.events) and rows["/states/stage"] == 6
    assert rows["/results/values/torque_peak_nm"] == 1
    assert f"({sum(rows.values()) + 1} rows in " in res.stderr  # + the static results table
    res = runner.invoke(app, ["view", str(run), "--save", str(tmp_path / "run.png")])
    assert res.exit_code == 2 and ".rrd" in res.stderr


def test_view_never_writes_over_its_input(tmp_path: Path) -> None:
    src = tmp_path / "run.rrd"
    src.write_bytes(b"not a recording, and not to be lost")
    res = runner.invoke(app, ["view", str(src)])
    assert res.exit_code == 2 and "overwrite the recording itself" in res.stderr
    assert src.read_bytes() == b"not a recording, and not to be lost"


def test_export_csv_keeps_every_value(run: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["export", str(run), str(tmp_path / "csv")])
    assert res.exit_code == 0, res.output
    with open(tmp_path / "csv" / "torque_nm.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["t_ns", "torque_nm [Nm]"]
    values = np.array([float(r[1]) for r in rows[1:]])
    assert values.tobytes() == read(run).signals["torque_nm"].values.tobytes()
    assert (tmp_path / "csv" / "plant.sleeve_travel_mm.csv").exists()
    assert (tmp_path / "csv" / "results.csv").exists()


def test_export_never_mixes_with_another_exports_files(run: Path, tmp_path: Path) -> None:
    out = tmp_path / "csv"
    out.mkdir()
    (out / "torque_nm.csv").write_text("another run's torque\n")
    (out / "notes.txt").write_text("mine\n")
    res = runner.invoke(app, ["export", str(run), str(out)], env={"COLUMNS": "300"})
    assert res.exit_code == 2 and "not empty" in res.output, res.output
    assert (out / "torque_nm.csv").read_text() == "another run's torque\n"
    res = runner.invoke(app, ["export", str(run), str(out), "--force"], env={"COLUMNS": "300"})
    assert res.exit_code == 0, res.output
    assert (out / "torque_nm.csv").read_text().startswith("t_ns,")
    assert "1 files not from this export: notes.txt" in res.output
    with open(out / "results.csv") as f:
        rows = list(csv.DictReader(f))
    want = {None: "", True: "yes", False: "no"}
    assert [r["passed"] for r in rows] == [want[r.passed] for r in read(run).results]


def test_view_save_never_replaces_a_file_unless_forced(run: Path, tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    out = tmp_path / "other.rrd"
    out.write_bytes(b"someone's rrd")
    res = runner.invoke(app, ["view", str(run), "--save", str(out)], env={"COLUMNS": "300"})
    assert res.exit_code == 2 and "exists already" in res.output, res.output
    assert out.read_bytes() == b"someone's rrd"
    res = runner.invoke(app, ["view", str(run), "--save", str(out), "--force"])
    assert res.exit_code == 0, res.output
    assert out.read_bytes() != b"someone's rrd"


def test_export_parquet_has_the_readers_columns(run: Path, tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    res = runner.invoke(app, ["export", str(run), str(tmp_path / "pq"), "--format", "parquet"])
    assert res.exit_code == 0, res.output
    rec = read(run)
    for c in rec.channels():
        name = ("plant." if c.plant else "") + c.channel
        table = pq.read_table(tmp_path / "pq" / f"{name}.parquet")
        assert table.column_names == ["t_ns", f"{c.channel} [{c.unit}]"]
        assert np.array_equal(table.column("t_ns").to_numpy(), c.t_ns)
        got = table.column(1).to_numpy()
        assert got.dtype == np.float64 and got.tobytes() == c.values.tobytes()
    events = pq.read_table(tmp_path / "pq" / "events.parquet").to_pylist()
    assert [(e["t_ns"], e["kind"], e["name"], e["value"]) for e in events] == [
        (e.t_ns, e.kind.value, e.name, e.value) for e in rec.events
    ]
    results = pq.read_table(tmp_path / "pq" / "results.parquet").to_pylist()
    r = rec.results[0]
    assert results == [
        {
            "engagement": r.engagement,
            "t_ns": r.t_ns,
            "engaging_time_s [s]": r.values["engaging_time_s"],
            "speed_rpm [rpm]": r.values["speed_rpm"],
            "torque_peak_nm [Nm]": r.values["torque_peak_nm"],
            "passed": False,
            "reason": r.reason,
        }
    ]


@pytest.mark.parametrize("display", [None, ":0"])
def test_view_opens_a_viewer_only_where_there_is_a_display(
    run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, display: str | None
) -> None:
    pytest.importorskip("rerun")
    from recordings import rerun_export

    src = tmp_path / "run.mcap"
    src.write_bytes(run.read_bytes())
    spawned: list[Path] = []
    monkeypatch.setattr(rerun_export, "spawn_viewer", spawned.append)
    monkeypatch.setattr(rerun_export.sys, "platform", "linux")
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(name, raising=False)
    if display is not None:
        monkeypatch.setenv("DISPLAY", display)
    res = runner.invoke(app, ["view", str(src)])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "run.rrd").stat().st_size > 0  # written either way
    if display is None:  # headless: no viewer that would exit at once, and a way on
        assert spawned == []
        said = " ".join(res.stderr.split())
        assert "not opening the Rerun viewer: no display here" in said and "--save" in said
    else:
        assert spawned == [tmp_path / "run.rrd"]


def test_run_view_without_a_display_is_refused_before_anything_moves(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    pytest.importorskip("rerun")
    from recordings import rerun_export

    monkeypatch.setattr(rerun_export.sys, "platform", "linux")
    for name in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["run", "--view"])
    assert res.exit_code == 2, res.output
    said = " ".join(res.stderr.split())
    assert "--view: no display here" in said and "view RUN.mcap --save RUN.rrd" in said
    assert list(tmp_path.iterdir()) == []  # no recording, no runs folder


def test_live_view_close_is_bounded_and_never_raises() -> None:
    # A viewer that died (or never came up) leaves the stream nobody to send to: rerun's
    # flush would wait for ever without a timeout, after a run whose rig is safe.
    from recordings import rerun_live

    calls: list[tuple[str, float | None]] = []

    class DeadViewer:
        def flush(self, *, timeout_sec: float = 1e38) -> None:
            calls.append(("flush", timeout_sec))
            raise RuntimeError("gRPC has been unable to connect for 8s")

        def disconnect(self) -> None:
            calls.append(("disconnect", None))

    view = rerun_live.LiveView.__new__(rerun_live.LiveView)
    view._rec = DeadViewer()
    problem = view.close()
    assert isinstance(problem, RuntimeError) and "unable to connect" in str(problem)
    assert calls == [("flush", rerun_live.FLUSH_TIMEOUT_S), ("disconnect", None)]
    assert 0 < rerun_live.FLUSH_TIMEOUT_S <= 5


def test_export_parquet_without_pyarrow_says_so_and_makes_no_folder(
    run: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import bench.recording_cmd as cmd

    real_find_spec = cmd.importlib.util.find_spec
    monkeypatch.setattr(
        cmd.importlib.util,
        "find_spec",
        lambda name, *a: None if name == "pyarrow" else real_find_spec(name, *a),
    )
    out = tmp_path / "pq"
    res = runner.invoke(app, ["export", str(run), str(out), "--format", "parquet"])
    assert res.exit_code == 2 and "needs pyarrow" in res.stderr
    assert not out.exists()
