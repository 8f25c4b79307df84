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
        assert set(ph) == {"torque_peak_nm", "max_jerk_mps3", "duration_s", "complete"}
        assert ph["complete"] is True


def test_a_long_torque_phase_is_simulated_to_its_end() -> None:
    # The run's length follows t_q1: phases I and V of 1.2 s each are not cut off.
    res = runner.invoke(app, ["simulate", "--json", "--torque-phase-s", "1.2"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["engaged"] is True and data["shift_time_s"] is not None
    for name in ("I", "V"):
        assert data["phases"][name]["complete"] is True
        assert abs(data["phases"][name]["duration_s"] - 1.2) < 1e-3


def test_an_unstable_step_is_an_error_not_a_traceback() -> None:
    res = runner.invoke(app, ["simulate", "--spring-nm-per-rad", "3e6"])
    assert res.exit_code == 1
    assert "simulation failed" in res.output and "dt_s" in res.output
    assert isinstance(res.exception, SystemExit)  # a clean exit, not the SimulationError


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
    res = runner.invoke(app, ["simulate", "--direction", "sleeve-slower"])  # a vehicle shift
    assert res.exit_code == 2 and "--direction" in res.output and "--topology rig" in res.output
    res = runner.invoke(app, ["simulate", "--from-gear", "0"])
    assert res.exit_code == 2 and "unknown gear 0" in res.output
    res = runner.invoke(app, ["simulate", "--path", "1-2", "--from-gear", "3"])
    assert res.exit_code == 2 and "--path replaces" in res.output
    res = runner.invoke(app, ["simulate", "--demand-torque-nm", "150"])
    assert res.exit_code == 2 and "torque_limit_nm = 100" in res.output
    for opts in (["--no-restore"], ["--profile", "bump"], ["--torque-phase-s", "0.3"]):
        res = runner.invoke(app, ["simulate", "--topology", "rig", *opts])
        assert res.exit_code == 2 and opts[0] in res.output and "rig" in res.output, opts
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
        ["--motor-rpm", "2500"],
    ):
        res = runner.invoke(app, ["simulate", "--json", *opts])
        assert res.exit_code == 0, (opts, res.output)
        assert json.loads(res.stdout) != base, opts


def test_output_folder_is_checked_before_the_run(tmp_path: Path) -> None:
    res = runner.invoke(app, ["simulate", "--out", str(tmp_path / "nope" / "c.csv")])
    assert res.exit_code == 2 and "does not exist" in res.output
    res = runner.invoke(app, ["simulate", "--params", str(tmp_path)])
    assert res.exit_code == 2 and "cannot read" in res.output


def test_outputs_are_never_replaced_without_force(tmp_path: Path) -> None:
    out, png = tmp_path / "c.csv", tmp_path / "p.png"
    out.write_text("an earlier run")
    res = runner.invoke(app, ["simulate", "--out", str(out), "--plot", str(png)])
    assert res.exit_code == 2 and "exists already" in res.output, res.output
    assert out.read_text() == "an earlier run" and not png.exists()  # neither written
    (tmp_path / "d.csv").mkdir()
    res = runner.invoke(app, ["simulate", "--out", str(tmp_path / "d.csv")])
    assert res.exit_code == 2 and "is a folder" in res.output, res.output
    res = runner.invoke(app, ["simulate", "--out", str(out), "--force"])
    assert res.exit_code == 0, res.output
    assert out.read_text().startswith("t [s],")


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


def test_unilateral_multi_shift_of_figs_6_4_to_6_8_saves_and_plots(tmp_path: Path) -> None:
    npz, png = tmp_path / "u.npz", tmp_path / "u.png"
    res = runner.invoke(
        app,
        ["simulate", "--path", "1-2-3-2-1", "--synchronizer", "unilateral", "--json",
         "--out", str(npz), "--plot", str(png)],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["engaged"] is True and len(data["shifts"]) == 4
    with np.load(npz) as saved:
        stage = saved["stage"]
        assert {"w_ring1", "w_dog3", "x_sleeve", "t_halfshaft", "jerk"} <= set(saved.files)
        assert np.all(np.isfinite(saved["shift_lock_s"])) and saved["shift_lock_s"].size == 4
    # Each shift ends in phase 7 (locked) and leaves it once for the next: 4 lock-ups.
    assert int(np.sum((stage[1:] == 7) & (stage[:-1] != 7))) == 4
    assert png.stat().st_size > 10_000


def test_simulate_rig_unilateral_reports_the_sensor_torque(tmp_path: Path) -> None:
    png = tmp_path / "rig.png"
    npz = tmp_path / "rig.npz"
    res = runner.invoke(
        app,
        [
            "simulate", "--topology", "rig", "--synchronizer", "unilateral", "--dspeed-rpm", "35",
            "--json", "--plot", str(png), "--out", str(npz),
        ],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert data["engaged"] is True
    assert data["torque_channel"] == "t_sensor"
    assert data["max_jerk_mps3"] is None
    # No vehicle SHIFT phases on the rig: no shifting time, and the sleeve comes from neutral.
    assert data["shift_time_s"] is None and data["phases"] == {}
    assert data["from_gear"] == 0 and data["to_gear"] == 1
    assert 30.0 < data["dspeed_rpm"] < 40.0
    assert png.stat().st_size > 10_000
    with np.load(npz) as saved:
        assert {"t_sensor", "w_brake", "x_sleeve"} <= set(saved.files)


def test_simulate_rig_unilateral_sleeve_slower_says_why_it_failed() -> None:
    res = runner.invoke(
        app,
        ["simulate", "--topology", "rig", "--synchronizer", "unilateral",
         "--direction", "sleeve-slower"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    assert "slower than the dog gear" in res.stdout


def test_simulate_rig_rejects_a_gear_path() -> None:
    res = runner.invoke(app, ["simulate", "--topology", "rig", "--path", "1-2"])
    assert res.exit_code == 2
    assert "one gear" in res.output


def test_simulate_unilateral_spring_option_reaches_the_unilateral_springs() -> None:
    args = ["simulate", "--json", "--no-restore", "--synchronizer", "unilateral",
            "--from-gear", "2", "--to-gear", "1", "--dspeed-rpm", "30"]  # fmt: skip
    soft = json.loads(runner.invoke(app, [*args, "--spring-nm-per-rad", "1000"]).stdout)
    stiff = json.loads(runner.invoke(app, [*args, "--spring-nm-per-rad", "30000"]).stdout)
    assert soft["engaged"] is True
    assert stiff["engaged"] is False
    assert "too small" in stiff["failure"]
