"""harpoon-bench calibrate: fit, show, check; JSON, plot, files and bad input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import Result
from typer.testing import CliRunner

from bench import rig as rigmod
from bench.cli import app
from calibration import example_points_path, load_calibration
from sim.devices import SimDeadWeightFixture
from tests.bench.test_rig import GOOD

runner = CliRunner()
WIDE = {"COLUMNS": "120"}  # rich wraps long cells at the runner's 80 columns


def test_fit_example_json_has_the_table_7_1_numbers(tmp_path: Path) -> None:
    out = tmp_path / "cal.json"
    res = runner.invoke(app, ["calibrate", "fit", "--example", "--json", "--out", str(out)])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    c0, c1 = data["coefficients"]
    assert c1 == pytest.approx(25.245, abs=0.01) and c0 == pytest.approx(-50.33, abs=0.01)
    assert data["zero_v"] == pytest.approx(1.994, abs=0.001)
    assert data["r_squared"] > 0.9997
    assert len(data["residuals_nm"]) == 7 and len(data["points"]) == 7
    assert data["model_choice"]["suggested_order"] == 2
    assert data["hysteresis"] is None and data["zero_return"] is None
    assert data["file"] == str(out)
    cal = load_calibration(out)
    assert cal.id == data["id"]
    assert cal.source.startswith("thesis Table 7.1")


def test_fit_prints_the_report_and_writes_the_default_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(
        app, ["calibrate", "fit", str(example_points_path()), "--operator", "me", "--order", "2"]
    )
    assert res.exit_code == 0, res.output
    for text in ("order-2 fit", "standard error of estimate", "non-linearity", "U (k = 2)"):
        assert text in res.stdout
    cal = load_calibration(tmp_path / "table-7-1.cal.json")
    assert cal.order == 2 and cal.operator == "me"
    # --operator-name: who calibrated, as `calibrate live` names it.
    res = runner.invoke(
        app, ["calibrate", "fit", "--example", "--operator-name", "you", "--out", "b.cal.json"]
    )
    assert res.exit_code == 0, res.output
    assert load_calibration(tmp_path / "b.cal.json").operator == "you"


def test_fit_plot(tmp_path: Path) -> None:
    png = tmp_path / "fit.png"
    res = runner.invoke(app, ["calibrate", "fit", "--example", "--no-write", "--plot", str(png)])
    assert res.exit_code == 0, res.output
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 20_000


def test_fit_and_show_print_the_valid_range_and_the_measured_span(tmp_path: Path) -> None:
    out = tmp_path / "cal.json"
    fit = runner.invoke(app, ["calibrate", "fit", "--example", "--out", str(out)], env=WIDE)
    shown = runner.invoke(app, ["calibrate", "show", str(out)], env=WIDE)
    for res in (fit, shown):
        assert res.exit_code == 0, res.output
        # Table 7.1: widened below the measured 2.005 V to the line's 0 Nm (docs/calibration.md).
        assert "valid voltage range" in res.stdout
        assert "1.9937 - 3.879 V (reads 0.00 - 47.59 Nm); outside: flagged" in res.stdout
        assert "2.005 - 3.879 V (applied 0 - 47.23 Nm)" in res.stdout


def test_fit_with_reference_uncertainties_widens_the_reading_uncertainty() -> None:
    base = ["calibrate", "fit", "--example", "--no-write", "--json"]
    plain = json.loads(runner.invoke(app, base).stdout)
    wider = json.loads(
        runner.invoke(app, [*base, "--u-bar-length-m", "0.002", "--u-mass-kg", "0.005"]).stdout
    )
    key = "expanded_uncertainty_k2_nm"
    assert wider[key]["at_full_scale"] > plain[key]["at_full_scale"]
    assert wider["coefficients"] == plain["coefficients"]


def test_show_and_check(tmp_path: Path) -> None:
    out = tmp_path / "cal.json"
    args = ["calibrate", "fit", "--example", "--out", str(out), "--date", "2020-01-01"]
    assert runner.invoke(app, args).exit_code == 0
    shown = runner.invoke(app, ["calibrate", "show", str(out)], env=WIDE)
    assert shown.exit_code == 0, shown.output
    assert load_calibration(out).id in shown.stdout and "25.245" in shown.stdout
    assert "days old" in shown.stderr  # made in 2020: older than the default 365 days
    # The points, as the docstring says: series, mass, torque, voltage (std: none in 7.1).
    rows = [line.split("│")[1:-1] for line in shown.stdout.splitlines() if "│ loading │" in line]
    assert [[c.strip() for c in r[:6]] for r in rows[::6]] == [
        ["0", "loading", "0", "0.0000", "0", "2.0050"],
        ["6", "loading", "6.1", "47.2262", "0", "3.8790"],
    ]
    assert len(rows) == 7 and all(r[6].strip() == "-" for r in rows)
    as_json = json.loads(runner.invoke(app, ["calibrate", "show", str(out), "--json"]).stdout)
    assert as_json["age_warning"] and as_json["coefficients"][1] == pytest.approx(25.245, abs=0.01)
    assert len(as_json["points"]) == 7 and as_json["points"][6]["mass_kg"] == 6.1
    old = runner.invoke(app, ["calibrate", "check", str(out)])
    assert old.exit_code == 1 and "recalibrate" in old.stderr
    ok = runner.invoke(app, ["calibrate", "check", str(out), "--max-age-days", "1e6"])
    assert ok.exit_code == 0 and "ok" in ok.stdout


def test_show_of_a_file_written_before_the_95_percent_intervals(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import calibration.file as cf

    new_keys = ("k95_coefficients", "k95_zero_v", "expanded_uncertainty_95_nm")
    plain = cf.fit_summary

    def older(fit):  # type: ignore[no-untyped-def]
        return {k: v for k, v in plain(fit).items() if k not in new_keys}

    monkeypatch.setattr(cf, "fit_summary", older)
    out = tmp_path / "old.json"
    assert runner.invoke(app, ["calibrate", "fit", "--example", "--out", str(out)]).exit_code == 0
    monkeypatch.undo()
    assert not set(new_keys) & set(json.loads(out.read_text())["summary"])
    shown = runner.invoke(app, ["calibrate", "show", str(out)])
    assert shown.exit_code == 0, shown.output
    assert "25.245" in shown.stdout and "U (k = 2)" in shown.stdout and "U95" not in shown.stdout


@pytest.mark.parametrize(
    ("csv", "message"),
    [
        ("mass_kg,voltage_v\n0,2.0\n1,2.3\n", "needs at least 3"),
        ("mass_kg,voltage_v\n0,2.0\n1,\n2,2.6\n", "row 3, column voltage_v: empty"),
        ("mass_kg,voltage_v\n0,2.0\n1,nan\n2,2.6\n", "row 3, column voltage_v"),
        ("mass_kg,voltage_v\n0,2.0\n1,2.3\n2,2.3\n", "row 4: voltage 2.3 V also at"),
        ("mass_kg,voltage_v\n0,2.0\n-1,2.3\n2,2.6\n", "row 3, column mass_kg: -1 is negative"),
        ("mass_kg,voltage_v,bar_angle_deg\n0,2,0\n1,2.3,95\n2,2.6,0\n", "bar_angle_deg: 95"),
        ("mass_kg,voltage_v\n0,2.0\n1,2.3\n2,2.2\n3,2.9\n", "row 4: non-monotonic"),
    ],
)
def test_bad_points_exit_2_and_write_nothing(tmp_path: Path, csv: str, message: str) -> None:
    points = tmp_path / "p.csv"
    points.write_text(csv)
    out = tmp_path / "cal.json"
    res = runner.invoke(app, ["calibrate", "fit", str(points), "--out", str(out)])
    assert res.exit_code == 2
    assert message in " ".join(res.stderr.split())
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["calibrate", "fit"], "give a points CSV, or --example"),
        (["calibrate", "fit", "x.csv", "--example"], "give a points CSV or --example, not both"),
        (["calibrate", "fit", "missing.csv"], "cannot read"),
        (["calibrate", "fit", "--example", "--plot", "a.pdf"], "must be .png"),
        (["calibrate", "fit", "--example", "--out", "c.toml"], "the extension must be .json"),
        (["calibrate", "fit", "--example", "--out", "/no/such/dir/c.json"], "does not exist"),
        (["calibrate", "fit", "--example", "--date", "yesterday"], "not an ISO 8601 date"),
        (["calibrate", "show", "missing.json"], "cannot read"),
        (["calibrate", "fit", "--example", "--no-write", "--out", "c.json"], "with --no-write"),
        (["calibrate", "check", "missing.json", "--max-age-days", "-5"], "must be a number"),
        (["calibrate", "show", "missing.json", "--max-age-days", "nan"], "must be a number"),
    ],
)
def test_bad_options_exit_2(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, args)
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.stderr.split())
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize(
    ("option", "message"),
    [
        (["--bar-angle-deg", "95"], "--bar-angle-deg = 95 is outside (-90, 90) degrees"),
        (["--bar-length-m", "0"], "--bar-length-m = 0 must be > 0"),
        (["--g", "-9.8"], "--g = -9.8 must be > 0"),
        (["--u-mass-kg", "-0.001"], "--u-mass-kg = -0.001 must be >= 0"),
        (["--u-bar-length-m", "inf"], "--u-bar-length-m = inf is not a finite number"),
        (["--u-bar-angle-deg", "-1"], "--u-bar-angle-deg = -1 must be >= 0"),
        (["--u-g", "nan"], "--u-g = nan is not a finite number"),
    ],
)
def test_a_bad_point_option_is_named_as_the_option_not_a_row(
    tmp_path: Path, option: list[str], message: str
) -> None:
    good = tmp_path / "good.csv"
    good.write_text(example_points_path().read_text())
    out = tmp_path / "cal.json"
    for points in (good, tmp_path / "missing.csv"):  # checked before the file is read
        res = runner.invoke(app, ["calibrate", "fit", str(points), *option, "--out", str(out)])
        assert res.exit_code == 2, res.output
        said = " ".join(res.stderr.split())
        assert message in said and "row" not in said and "cannot read" not in said
        assert not out.exists()


@pytest.mark.parametrize("failing", ["plot", "calibration"])
def test_a_failed_write_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, failing: str
) -> None:
    # Running as root, a read-only folder would not stop the write: the failure is injected
    # where the file is written (the plot's savefig, the calibration file's save).
    import matplotlib.figure

    import calibration.file as cf

    def refuse(self: object, path: Path, *args: object, **kwargs: object) -> None:
        raise PermissionError(13, "Permission denied", str(path))

    target = matplotlib.figure.Figure if failing == "plot" else cf.CalibrationFile
    monkeypatch.setattr(target, "savefig" if failing == "plot" else "save", refuse)
    out, png = tmp_path / "cal.json", tmp_path / "fit.png"
    res = runner.invoke(
        app, ["calibrate", "fit", "--example", "--out", str(out), "--plot", str(png)]
    )
    assert res.exit_code == 2, res.output
    said = " ".join(res.stderr.split())
    assert f"cannot write {png if failing == 'plot' else out}: Permission denied" in said
    assert not list(tmp_path.iterdir())  # neither file, nor a partial one


@pytest.mark.parametrize("folder", ["fit.png", "cal.json"])
def test_an_output_path_that_is_a_folder_exits_2_before_writing(
    tmp_path: Path, folder: str
) -> None:
    (tmp_path / folder).mkdir()
    out, png = tmp_path / "cal.json", tmp_path / "fit.png"
    res = runner.invoke(
        app, ["calibrate", "fit", "--example", "--out", str(out), "--plot", str(png)]
    )
    assert res.exit_code == 2 and f"{tmp_path / folder}: is a folder" in " ".join(
        res.stderr.split()
    )
    assert [p.name for p in tmp_path.iterdir()] == [folder]


def test_edited_calibration_file_exits_2(tmp_path: Path) -> None:
    out = tmp_path / "cal.json"
    runner.invoke(app, ["calibrate", "fit", "--example", "--out", str(out)])
    out.write_text(out.read_text().replace('"operator": "', '"operator": "x', 1))
    res = runner.invoke(app, ["calibrate", "show", str(out)])
    assert res.exit_code == 2
    assert "does not match the content" in " ".join(res.stderr.split())


def test_settle_then_fit(tmp_path: Path) -> None:
    """Raw samples and marks -> points CSV -> calibration with the hidden gain and zero."""
    from tests.calibration.test_settle import GAIN, ZERO, stream

    t, v, steps = stream([0, 1, 2, 3, 4, 5, 6, 7])
    sel = (t >= 28.0) & (t < 32.0)  # the last step never settles
    v[sel] += 0.02 * np.sin(2 * np.pi * 2 * t[sel])
    samples, marks, points = tmp_path / "s.csv", tmp_path / "m.csv", tmp_path / "p.csv"
    np.savetxt(
        samples,
        np.column_stack([t, v]),
        delimiter=",",
        header="t_s,voltage_v",
        comments="",
        fmt="%.9g",
    )
    marks.write_text("t_s,mass_kg\n" + "".join(f"{s.t_s:g},{s.mass_kg:g}\n" for s in steps))
    res = _settle(samples, marks, points, "--window-s", "0.5")
    assert res.exit_code == 0, res.output
    assert "not settled" in res.stdout
    assert "[mV]" in res.stdout and "[s]" in res.stdout  # units printed, not taken as markup
    assert "7 points written" in " ".join(res.stderr.split())
    fit = json.loads(
        runner.invoke(app, ["calibrate", "fit", str(points), "--json", "--no-write"]).stdout
    )
    c1, u1 = fit["coefficients"][1], fit["u_coefficients"][1]
    assert abs(c1 - GAIN) <= 2 * u1 and abs(fit["zero_v"] - ZERO) <= 2 * fit["u_zero_v"]
    assert len(fit["points"]) == 7


def test_settle_bad_input(tmp_path: Path) -> None:
    samples, marks = tmp_path / "s.csv", tmp_path / "m.csv"
    samples.write_text("t_s,voltage_v\n0,2.0\n0.001,x\n")
    marks.write_text("t_s,mass_kg\n0,0\n")
    res = runner.invoke(app, ["calibrate", "settle", str(samples), str(marks)])
    assert res.exit_code == 2 and "row 3, column voltage_v: 'x' is not a number" in res.stderr
    samples.write_text("t_s,voltage_v\n0,2.0\n0.001,2.0\n")
    out = tmp_path / "p.csv"
    res = runner.invoke(app, ["calibrate", "settle", str(samples), str(marks), "--out", str(out)])
    assert res.exit_code == 2 and "no step settled" in " ".join(res.stderr.split())
    assert not out.exists()


# --- calibrate live -----------------------------------------------------------------------

HIDDEN_GAIN, HIDDEN_ZERO = 24.7, 2.013  # the simulated sensor's truth, hidden from the driver
HIDDEN_RIG = f"""
[rig]
name = "hidden"
[plant]
topology = "rig"
synchronizer = "unilateral"
motor_rpm = 0.0
[calibration]
{{cal}}
sim_true_gain_nm_per_v = {HIDDEN_GAIN}
sim_true_zero_v = {HIDDEN_ZERO}
""" + GOOD.replace("{", "{{").replace("}", "}}")


def _hidden_rig(tmp_path: Path, cal: str = "", name: str = "hidden.toml") -> Path:
    p = tmp_path / name
    p.write_text(HIDDEN_RIG.format(cal=cal), encoding="utf-8")
    return p


def test_live_calibration_on_the_sim_rig_recovers_the_hidden_gain_and_offset(
    tmp_path: Path,
) -> None:
    rig = _hidden_rig(tmp_path)
    out = tmp_path / "live.cal.json"
    res = runner.invoke(
        app,
        ["calibrate", "live", "--rig", str(rig), "--unload", "--json", "--out", str(out),
         "--sensor-id", "sim-gauge", "--operator-name", "pytest"],
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    assert len(data["points"]) == 13 and not data["rejected_steps"]
    gain, u_gain = data["coefficients"][1], data["u_coefficients"][1]
    zero, u_zero = data["zero_v"], data["u_zero_v"]
    # The check: recovered within the reported (k = 2) uncertainty.
    assert abs(gain - HIDDEN_GAIN) <= 2 * u_gain, (gain, u_gain)
    assert abs(zero - HIDDEN_ZERO) <= 2 * u_zero, (zero, u_zero)
    assert data["hysteresis"]["max_abs_nm"] < 0.01
    assert abs(data["zero_return"]["difference_nm"]) < 0.01
    assert data["model_choice"]["suggested_order"] == 1
    cal = load_calibration(out)
    assert cal.id == data["id"] and cal.sensor_id == "sim-gauge" and cal.operator == "pytest"
    assert cal.source.startswith(f"calibrate live on {rig}")
    # The new file on the same rig: the driver now reads the fixture's torques right.
    with rigmod.load(_hidden_rig(tmp_path, 'file = "live.cal.json"', "calibrated.toml")) as r:
        fixture = SimDeadWeightFixture(r.sim_devices["torque_sensor"])
        torque = fixture.load(3.0)
        t = r.clock.now_ns()
        t += 4000 * r.clock.tick_ns  # the bar rings down (0.25 s)
        r.clock.wait_until(t)
        r.torque_sensor.read()
        # A reading averaged as the points were (one 1 s window): the fit's s is the scatter
        # of such averages, not of single 10 kHz samples (2 mV rms, 0.05 Nm).
        t += 1000 * r.clock.tick_ns
        r.clock.wait_until(t)
        blk = r.torque_sensor.read()
        assert len(blk) == 10_000
        assert blk.calibration_id == cal.id
        read_nm = float(np.mean(blk.torque_nm))
        assert abs(read_nm - torque) <= float(
            cal.expanded_uncertainty_nm(blk.voltage.values.mean())
        )


def test_live_angle_and_g_uncertainties_widen_the_reading_uncertainty() -> None:
    base = ["calibrate", "live", "--masses", "0,3,6.1", "--no-write", "--json"]
    runs = {
        name: json.loads(runner.invoke(app, [*base, *extra]).stdout)
        for name, extra in (
            ("plain", []),
            ("angle", ["--u-bar-angle-deg", "1"]),
            ("g", ["--u-g", "0.01"]),
        )
    }
    key = "expanded_uncertainty_k2_nm"
    plain = runs["plain"][key]["at_full_scale"]
    for name, field, value in (("angle", "u_bar_angle_deg", 1.0), ("g", "u_g_mps2", 0.01)):
        data = runs[name]
        assert data["coefficients"] == runs["plain"]["coefficients"]  # the same points
        assert all(p[field] == value for p in data["points"])
        assert data[key]["at_full_scale"] > 2 * plain, (name, data[key], plain)


def test_live_with_the_console_operator_prompts_for_each_mass(tmp_path: Path) -> None:
    out = tmp_path / "c.cal.json"
    res = runner.invoke(
        app,
        ["calibrate", "live", "--operator", "console", "--masses", "0,2,4", "--out", str(out)],
        input="\n\n\n",
    )
    assert res.exit_code == 0, res.output
    for i, m in enumerate((0, 2, 4), 1):
        assert f"step {i}/3 (loading): hang {m} kg, press Enter" in res.output
    assert load_calibration(out).coefficients[1] == pytest.approx(25.2, abs=0.01)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--masses", "0,x"], "--masses: item 2 'x' is not a mass"),
        (["--masses", "0,-1"], "--masses: item 2 = -1"),
        (["--masses", "0"], "nothing written"),
        (["--operator", "robot"], "--operator robot"),
        (["--bar-angle-deg", "95"], "--bar-angle-deg = 95 is outside (-90, 90) degrees"),
        (["--bar-m", "0"], "--bar-m = 0 must be > 0"),
        (["--bar-length-m", "0"], "--bar-m = 0 must be > 0"),  # fit's name for it
        (["--u-g", "-0.1"], "--u-g = -0.1 must be >= 0"),
        (["--u-bar-angle-deg", "nan"], "--u-bar-angle-deg = nan is not a finite number"),
        (["--out", "x.txt"], "the extension must be .json"),
        (["--rig", "nope.toml"], "nope.toml: cannot read the rig file"),
    ],
)
def test_live_bad_input_exits_2_and_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, args: list[str], message: str
) -> None:
    monkeypatch.chdir(tmp_path)
    res = runner.invoke(app, ["calibrate", "live", "--masses", "0,1", *args])
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.split())
    assert not list(tmp_path.glob("*.json"))


def test_live_recovery_covers_the_hidden_values_at_the_stated_rate(tmp_path: Path) -> None:
    # The reported 95 % intervals are a statistical claim, so they are checked as one: over
    # ten seeds and other hidden values, gain and zero must each fall inside in at least
    # eight of ten (binomial, p = 0.95: P(fewer than 8) = 1.2 %). The intervals use the
    # Student-t factor of the fit's few degrees of freedom (7 points, 5 dof: k = 2.57);
    # k = 2 would cover about 90 % per coefficient, and the report says both.
    hits = np.zeros(2, dtype=int)
    for seed in range(10):
        gain, zero = 24.0 + 0.2 * seed, 1.9 + 0.02 * seed
        text = HIDDEN_RIG.format(cal="").replace(f"= {HIDDEN_GAIN}\n", f"= {gain}\n")
        text = text.replace(f"= {HIDDEN_ZERO}\n", f"= {zero}\n").replace(
            'name = "hidden"', f'name = "hidden"\nseed = {seed}'
        )
        rig = tmp_path / f"h{seed}.toml"
        rig.write_text(text, encoding="utf-8")
        res = runner.invoke(app, ["calibrate", "live", "--rig", str(rig), "--json", "--no-write"])
        assert res.exit_code == 0, res.output
        data = json.loads(res.stdout)
        assert data["dof"] == 5 and data["k95_coefficients"][1] == pytest.approx(2.57, abs=0.01)
        u_gain = data["k95_coefficients"][1] * data["u_coefficients"][1]
        hits[0] += abs(data["coefficients"][1] - gain) <= u_gain
        hits[1] += abs(data["zero_v"] - zero) <= data["k95_zero_v"] * data["u_zero_v"]
    assert np.all(hits >= 8), hits


def test_no_output_is_replaced_without_force(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    cal = tmp_path / "table-7-1.cal.json"
    cal.write_text("an earlier calibration")
    res = runner.invoke(app, ["calibrate", "fit", "--example"])
    assert res.exit_code == 2 and "exists already" in res.stderr, res.output
    assert cal.read_text() == "an earlier calibration"
    (tmp_path / "fit.png").write_bytes(b"a plot")
    res = runner.invoke(app, ["calibrate", "fit", "--example", "--no-write", "--plot", "fit.png"])
    assert res.exit_code == 2 and "exists already" in res.stderr, res.output
    res = runner.invoke(app, ["calibrate", "fit", "--example", "--force"])
    assert res.exit_code == 0, res.output
    assert load_calibration(cal).order == 1


def test_settle_never_writes_over_its_input_or_an_existing_file(tmp_path: Path) -> None:
    samples, marks = tmp_path / "s.csv", tmp_path / "m.csv"
    samples.write_text("t_s,voltage_v\n0,2.0\n")
    marks.write_text("t_s,mass_kg\n0,0\n")
    for out, said in ((samples, "is an input"), (marks, "is an input")):
        res = runner.invoke(
            app, ["calibrate", "settle", str(samples), str(marks), "--out", str(out), "--force"]
        )
        assert res.exit_code == 2 and said in " ".join(res.stderr.split()), res.output
    taken = tmp_path / "points.csv"
    taken.write_text("earlier points")
    res = _settle(samples, marks, taken)
    assert res.exit_code == 2 and "exists already" in res.stderr, res.output
    assert taken.read_text() == "earlier points" and samples.read_text().startswith("t_s,")
    res = _settle(samples, marks, tmp_path / "p.csv", "--window-s", "0")
    assert res.exit_code == 2 and "--window-s = 0: must be > 0" in res.stderr, res.output


def test_a_calibration_dated_in_the_future_is_a_bad_file(tmp_path: Path) -> None:
    cal = tmp_path / "f.json"
    res = runner.invoke(
        app, ["calibrate", "fit", "--example", "--date", "2099-01-01", "--out", str(cal)]
    )
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["calibrate", "check", str(cal)])
    assert res.exit_code == 2 and "dated in the future" in res.stderr, res.output  # not 1
    res = runner.invoke(app, ["calibrate", "show", str(cal), "--json"])
    assert res.exit_code == 0 and json.loads(res.stdout)["file"] == str(cal)


def _settle(samples: Path, marks: Path, out: Path, *extra: str) -> Result:
    """`calibrate settle SAMPLES MARKS --out OUT [extra]` on a wide terminal."""
    args = ["calibrate", "settle", str(samples), str(marks), "--out", str(out), *extra]
    return runner.invoke(app, args, env={"COLUMNS": "200"})
