"""harpoon-bench simulate: options, JSON, saved channels, plots, bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

from bench.cli import app

runner = CliRunner()


def test_simulate_json_has_the_documented_keys() -> None:
    res = runner.invoke(
        app, ["simulate", "--json", "--from-gear", "2", "--to-gear", "1", "--no-restore"]
    )
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    for key in ("engaged", "max_jerk_mps3", "torque_peak_nm", "engaging_time_s", "shift_time_s"):
        assert key in data
    assert data["engaged"] is True
    assert set(data["phases"]) == {"I", "II", "III", "IV", "V"}
    for ph in data["phases"].values():
        assert set(ph) == {"torque_peak_nm", "max_jerk_mps3", "duration_s"}


def test_simulate_options_change_the_model(tmp_path: Path) -> None:
    base = json.loads(runner.invoke(app, ["simulate", "--json", "--no-restore"]).stdout)
    other = json.loads(
        runner.invoke(
            app, ["simulate", "--json", "--no-restore", "--spring-nm-per-rad", "100"]
        ).stdout
    )
    assert other["torque_peak_nm"] != base["torque_peak_nm"]


def test_simulate_saves_csv_npz_and_png(tmp_path: Path) -> None:
    csv, npz, png = tmp_path / "c.csv", tmp_path / "c.npz", tmp_path / "p.png"
    res = runner.invoke(app, ["simulate", "--out", str(csv), "--plot", str(png)])
    assert res.exit_code == 0, res.output
    assert png.stat().st_size > 10_000
    header = csv.read_text().splitlines()[0]
    assert header.startswith("t [s],w_motor [rad/s]")
    data = np.loadtxt(csv, delimiter=",", skiprows=1)
    assert data.shape[1] == header.count(",") + 1
    res = runner.invoke(app, ["simulate", "--out", str(npz)])
    assert res.exit_code == 0
    assert "x_sleeve" in np.load(npz).files


def test_simulate_rejects_bad_input(tmp_path: Path) -> None:
    res = runner.invoke(app, ["simulate", "--chamfer-deg", "95"])
    assert res.exit_code == 2
    assert "dog_chamfer_deg" in res.output and "(0, 90)" in res.output
    res = runner.invoke(app, ["simulate", "--to-gear", "4"])
    assert res.exit_code == 2 and "unknown gear 4" in res.output
    res = runner.invoke(app, ["simulate", "--out", str(tmp_path / "x.txt")])
    assert res.exit_code == 2 and ".csv or .npz" in res.output
    bad = tmp_path / "p.toml"
    bad.write_text("[powertrain]\nj_m = -1\n")
    res = runner.invoke(app, ["simulate", "--params", str(bad)])
    assert res.exit_code == 2 and "powertrain.j_m" in res.output


def test_every_model_option_reaches_the_model() -> None:
    base = json.loads(runner.invoke(app, ["simulate", "--json"]).stdout)
    for opts in (
        ["--dspeed-rpm", "20"],
        ["--chamfer-deg", "45"],
        ["--motor-inertia", "0.08"],
        ["--demand-torque-nm", "60"],
        ["--torque-phase-s", "0.3"],
        ["--profile", "bump"],
    ):
        res = runner.invoke(app, ["simulate", "--json", *opts])
        assert res.exit_code == 0, (opts, res.output)
        assert json.loads(res.stdout) != base, opts


def test_output_folder_is_checked_before_the_run(tmp_path: Path) -> None:
    res = runner.invoke(app, ["simulate", "--out", str(tmp_path / "nope" / "c.csv")])
    assert res.exit_code == 2 and "does not exist" in res.output
    res = runner.invoke(app, ["simulate", "--params", str(tmp_path)])
    assert res.exit_code == 2 and "cannot read" in res.output


def test_multi_shift_path_saves_and_plots(tmp_path: Path) -> None:
    csv, png = tmp_path / "m.csv", tmp_path / "m.png"
    res = runner.invoke(
        app, ["simulate", "--path", "1-2-3-2-1", "--json", "--out", str(csv), "--plot", str(png)]
    )
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert [(s["from_gear"], s["to_gear"]) for s in data["shifts"]] == [
        (1, 2),
        (2, 3),
        (3, 2),
        (2, 1),
    ]
    assert data["engaged"] is True
    stage = np.loadtxt(csv, delimiter=",", skiprows=1)[:, 14]
    assert (np.diff(stage) < 0).sum() >= 4  # each shift disengages once: 6 -> 0
    assert png.stat().st_size > 10_000
    res = runner.invoke(app, ["simulate", "--path", "1-x"])
    assert res.exit_code == 2 and "--path" in res.output
