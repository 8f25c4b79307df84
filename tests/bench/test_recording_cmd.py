"""harpoon-bench info, replay, view, recover, export: output and bad input."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bench.cli import app
from recordings import RunState, read
from tests.recordings.helpers import write_run

runner = CliRunner()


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
    res = runner.invoke(app, ["replay", str(run)])
    assert res.exit_code == 0, res.output
    assert "completed" in res.stdout and "torque_peak_nm [Nm]" in res.stdout
    res = runner.invoke(app, ["info", str(run)])
    assert res.exit_code == 0, res.output
    assert "/plant/sleeve_travel_mm" in res.stdout and "10000 Hz" in res.stdout


def test_an_unfinished_file_is_shown_as_such_and_recovered(cut: Path, tmp_path: Path) -> None:
    res = runner.invoke(app, ["info", str(cut), "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["finished"] is False and data["status"] == "unfinished"
    assert "not finished" in res.stderr
    out = tmp_path / "fixed.mcap"
    res = runner.invoke(app, ["recover", str(cut), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert read(out).status.state is RunState.crashed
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


def test_recover_of_a_finished_file_exits_2(run: Path) -> None:
    res = runner.invoke(app, ["recover", str(run)])
    assert res.exit_code == 2 and "nothing to recover" in res.stderr


def test_view_save_writes_an_rrd_without_a_viewer(run: Path, tmp_path: Path) -> None:
    pytest.importorskip("rerun")
    out = tmp_path / "run.rrd"
    res = runner.invoke(app, ["view", str(run), "--save", str(out)])
    assert res.exit_code == 0, res.output
    assert out.stat().st_size > 1000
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
