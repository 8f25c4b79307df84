"""harpoon-bench sweep on local cores: rows, failures, resume, the CLI, the process pool."""

from __future__ import annotations

import csv
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bench.cli import app
from bench.study import Study, load, parse
from bench.sweep import SweepError, columns, run_sweep

runner = CliRunner()

# Six short engagements: 2 -> 1 at two thresholds and three springs (about 10 ms each).
TINY = """
[study]
name = "tiny"

[scenario]
gears = [2, 1]
motor_rpm = 1500
restore = false

[[factor]]
name = "control.dspeed_rpm"
values = [10, 20]

[[factor]]
name = "synchronizer.k_rg"
range = [1500, 3500]
steps = 3

[outputs]
metrics = ["torque_peak_nm", "engaging_time_s", "engaged", "phases.IV.duration_s"]
channels = ["t_halfshaft"]
"""

# x_2 = 6 mm is fine alone and a 0.8 mm chamfer is fine alone; together the chamfers no
# longer fit between x_1 and x_2: that point's Scenario raises, the others run.
FAILING = """
[study]
name = "failing"

[scenario]
gears = [2, 1]
restore = false

[[factor]]
name = "synchronizer.x_2"
values = [0.010, 0.006]

[[factor]]
name = "synchronizer.chamfer_axial_m"
values = [1.06e-5, 8e-4]
"""


def load_text(text: str, tmp_path: Path) -> Study:
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    return load(path)


def read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_sweep_writes_one_row_per_point_sorted(tmp_path: Path) -> None:
    study = parse(TINY, "tiny.toml")
    res = run_sweep(study, tmp_path / "out", workers=1)
    assert (res.total, res.ran, res.errors) == (6, 6, 0)
    rows = read(res.results)
    assert list(rows[0]) == columns(study)
    assert [r["point"] for r in rows] == [str(i) for i in range(6)]
    assert [r["control.dspeed_rpm"] for r in rows] == ["10.0"] * 3 + ["20.0"] * 3
    assert {r["status"] for r in rows} == {"ok"} and {r["engaged"] for r in rows} == {"true"}
    assert all(
        float(r["torque_peak_nm"]) > 0 and float(r["phases.IV.duration_s"]) > 0 for r in rows
    )
    assert {r["seed"] for r in rows} == {"0"}
    # The larger threshold engages sooner (docs/validation.md; thesis ch. 6.5.2).
    assert float(rows[3]["engaging_time_s"]) < float(rows[0]["engaging_time_s"])
    with np.load(tmp_path / "out" / "channels" / "point-000004.npz") as npz:
        assert set(npz.files) == {"t", "t_halfshaft"} and npz["t"].size > 100
    assert {p.name for p in res.plots} == {
        "torque_peak_nm.png", "engaging_time_s.png", "engaged.png", "phases_IV_duration_s.png"
    }  # fmt: skip
    manifest = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert manifest["fingerprint"] == study.fingerprint() and manifest["points"] == 6


def test_a_failing_point_gets_its_row_and_the_sweep_goes_on(tmp_path: Path) -> None:
    study = load_text(FAILING, tmp_path)  # each value passes the load-time check alone
    res = run_sweep(study, tmp_path / "out", workers=1, plots=False)
    rows = read(res.results)
    assert len(rows) == 4 and res.errors == 1
    bad = rows[3]
    assert bad["status"] == "error"
    assert bad["reason"].startswith("ParameterError:") and "chamfer_axial_m" in bad["reason"]
    assert bad["torque_peak_nm"] == ""
    assert rows[0]["status"] == "ok"
    # A 0.8 mm chamfer blocks the prong (docs/model.md): it runs, and says why it did not lock.
    assert rows[1]["status"] == "not engaged" and "did not lock up" in rows[1]["reason"]


def test_resume_runs_only_the_missing_points(tmp_path: Path) -> None:
    study = parse(TINY, "tiny.toml")
    out = tmp_path / "out"
    full = run_sweep(study, out, workers=1, plots=False)
    reference = full.results.read_text()
    # As a crash leaves it: rows in completion order, the last one torn mid-line.
    lines = reference.splitlines(keepends=True)
    full.results.write_text(lines[0] + lines[4] + lines[2] + lines[5][:9])
    with pytest.raises(SweepError, match="--resume"):
        run_sweep(study, out, workers=1, plots=False)
    again = run_sweep(study, out, workers=1, plots=False, resume=True)
    assert (again.skipped, again.ran) == (2, 4)
    assert again.results.read_text() == reference
    nothing = run_sweep(study, out, workers=1, plots=False, resume=True)
    assert (nothing.skipped, nothing.ran) == (6, 0)
    other = parse(TINY.replace("values = [10, 20]", "values = [10, 30]"), "other.toml")
    with pytest.raises(SweepError, match="different sweep"):
        run_sweep(other, out, workers=1, plots=False, resume=True)


def test_two_processes_give_the_same_table_as_one(tmp_path: Path) -> None:
    study = parse(TINY, "tiny.toml")
    one = run_sweep(study, tmp_path / "one", workers=1, plots=False)
    two = run_sweep(study, tmp_path / "two", workers=2, plots=False)
    assert two.engine == "2 local processes"
    assert two.results.read_text() == one.results.read_text()


def test_cli_sweep_runs_and_reports(tmp_path: Path) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    out = tmp_path / "out"
    res = runner.invoke(app, ["sweep", str(path), "--out", str(out), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "6 points run" in res.output and len(read(out / "results.csv")) == 6
    res = runner.invoke(app, ["sweep", str(path), "--out", str(out), "--workers", "1"])
    assert res.exit_code == 2 and "--resume" in res.output
    res = runner.invoke(app, ["sweep", str(path), "--dry-run"])
    assert res.exit_code == 0 and "6 points" in res.output


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["no-such-study"], "shipped studies: spring-bilateral"),
        (["spring-bilateral", "--dask", "--scheduler", "tcp://x:1"], "pick one"),
        (["spring-bilateral", "--sensitivity"], "needs a 'range' on every factor"),
    ],
)
def test_cli_sweep_bad_input(args: list[str], needle: str) -> None:
    res = runner.invoke(app, ["sweep", *args])
    assert res.exit_code == 2 and needle in res.output, res.output


def test_without_dask_the_message_says_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)
    # Import bench.sweep_dask afresh without distributed, and drop that copy afterwards
    # (monkeypatch puts back a copy imported before this test, if there was one).
    monkeypatch.delitem(sys.modules, "bench.sweep_dask", raising=False)
    try:
        with pytest.raises(SweepError, match=r"harpoon-bench\[dask\]"):
            run_sweep(parse(TINY, "tiny.toml"), tmp_path / "out", dask=True, plots=False)
    finally:
        sys.modules.pop("bench.sweep_dask", None)
