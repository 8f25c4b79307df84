"""The brake's field current: a condition the sequence states, the plant takes, the rows record
and compare models with (docs/sequences.md, docs/compare.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from bench import rig as rigs
from bench.cli import app
from bench.compare import CompareError, compare_model, fit, load
from bench.run import RunInputError, brake_notes, run_sequence
from bench.sequence import parse
from recordings import EventKind, Recording, read
from sim import Params

runner = CliRunner()

# 0.15 A brakes the coasting output side about four times harder than the shipped 0.05 A.
# The speed difference is then set against a falling encoder speed, whose 10 ms window
# steps by ~1.5 rpm: a tolerance of 1 rpm would not hold for the settle time.
SEQ = """
[sequence]
name = "brake"
[steps]
stable_settle_s = 0.1
dspeed_tolerance_rpm = 2.0
hold_s = 0.3
cool_down_s = 0.05
{conditions}
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [{dspeed}]
{sweep}
"""
SWEEP = SEQ.format(conditions="", dspeed="20.0, 50.0", sweep="brake_field_current_a = [0.15, 0.0]")
HEAVY = 0.15
ONE = "brake_field_current_a = 0.05"
HARDWARE_RIG = """
[io_unit]
port = "/dev/null-harpoon"
[motor]
backend = "hardware"
[valve]
backend = "hardware"
[encoder]
backend = "hardware"
[torque_sensor]
backend = "hardware"
"""


def _run(
    folder: Path, text: str, plant_brake: float | None = None, notes: list[str] | None = None
) -> Path:
    """Record a sequence on the sim rig (its parameter file stating a brake, if given)."""
    folder.mkdir(parents=True, exist_ok=True)
    seq = folder / "seq.toml"
    seq.write_text(text, encoding="utf-8")
    rig: str | Path = "sim"
    if plant_brake is not None:
        (folder / "plant.toml").write_text(
            f"[rig]\nbrake_field_current_a = {plant_brake}\n", encoding="utf-8"
        )
        rig_text, _ = rigs.resolve("sim")
        rig = folder / "rig.toml"
        rig.write_text(rig_text.replace("[plant]\n", '[plant]\nparams = "plant.toml"\n'))
    out = folder / "run.mcap"
    res = run_sequence(seq, rig, out=out, notify=(notes if notes is not None else []).append)
    assert res.outcome.exit_code == 0, res.outcome.status
    return out


def _coast_rpm_per_s(rec: Recording) -> list[float]:
    """Each engagement's output-side deceleration while the speed difference is set."""
    steps = [e for e in rec.events if e.kind is EventKind.step and e.value != "recover"]
    starts = [e.t_ns for e in steps if e.name == "set_dspeed"]
    fires = [e.t_ns for e in steps if e.name == "fire"]
    enc = rec.signals["encoder_speed_rpm"]
    out = []
    for a, b in zip(starts, fires, strict=True):
        m = (enc.t_ns >= a) & (enc.t_ns <= b)
        slope = np.polyfit(enc.t_ns[m] / 1e9, enc.values[m], 1)[0]
        out.append(-float(slope))
    return out


@pytest.fixture(scope="module")
def swept(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two brake settings in one run: 0.15 A at 20 and 50 rpm, then 0 A at both."""
    return _run(tmp_path_factory.mktemp("swept"), SWEEP)


def test_the_rows_record_each_engagements_brake_setting_and_replay_shows_it(
    swept: Path,
) -> None:
    rec = read(swept)
    assert [r.values["brake_field_current_a"] for r in rec.results] == [HEAVY, HEAVY, 0.0, 0.0]
    assert {r.units["brake_field_current_a"] for r in rec.results} == {"A"}
    csv = swept.with_suffix(".csv").read_text(encoding="utf-8").splitlines()
    header = csv[0].split(",")
    col = header.index("brake_field_current_a")
    assert [line.split(",")[col] for line in csv[1:]] == ["0.15", "0.15", "0", "0"]
    res = runner.invoke(app, ["replay", str(swept)], env={"COLUMNS": "250"})
    assert res.exit_code == 0, res.output
    # Headers are the name over its unit in brackets, printed, not taken as rich markup.
    assert "brake_field_current_a" in res.output
    assert "[A]" in res.output and "[rpm]" in res.output and "[Nm]" in res.output
    assert "0.15" in res.output


def test_the_simulated_plants_brake_takes_the_sequences_setting(swept: Path) -> None:
    heavy_20, heavy_50, off_20, off_50 = _coast_rpm_per_s(read(swept))
    # The shipped 0.05 A coasts the output side down by ~5 rpm/s (docs/validation.md),
    # 0.15 A by ~21 rpm/s; with the brake off only the drag is left (~2 rpm/s).
    assert heavy_20 > 15.0 and heavy_50 > 15.0, (heavy_20, heavy_50)
    assert off_20 < 0.3 * heavy_20 and off_50 < 0.3 * heavy_50, (off_20, off_50)


def test_the_sequences_setting_wins_over_the_rig_files_with_a_warning(tmp_path: Path) -> None:
    # 0 A stated for the first sweep's engagement, none for the second's, on a rig whose
    # parameter file says 0.15 A.
    unstated = "[[sweep]]\nmotor_rpm = [500.0]\ndspeed_rpm = [35.0]\n"
    text = SEQ.format(conditions="", dspeed="35.0", sweep="brake_field_current_a = [0.0]")
    notes: list[str] = []
    rec = read(_run(tmp_path, text + unstated, plant_brake=HEAVY, notes=notes))
    assert len(notes) == 1 and notes[0].startswith("warning:"), notes
    assert "(0 A)" in notes[0] and f"rig.brake_field_current_a = {HEAVY:g} A" in notes[0]
    assert any(e.name == "brake setting" and e.kind is EventKind.warning for e in rec.events)
    stated, rigs_own = rec.results
    assert stated.values["brake_field_current_a"] == 0.0
    # Not stated: the rig file's plant parameter applies again, and the row holds none (the
    # simulated plant's parameter is its truth, not a stated condition; the CSV's is empty).
    assert "brake_field_current_a" not in rigs_own.values
    csv = (tmp_path / "run.csv").read_text(encoding="utf-8").splitlines()
    assert csv[2].split(",")[csv[0].split(",").index("brake_field_current_a")] == ""
    off, heavy = _coast_rpm_per_s(rec)
    assert heavy > 15.0 and off < 0.3 * heavy, (off, heavy)
    quiet: list[str] = []  # the rig's own value stated again: nothing to warn about
    same = SEQ.format(conditions="", dspeed="35.0", sweep=f"brake_field_current_a = [{HEAVY}]")
    _run(tmp_path / "same", same, plant_brake=HEAVY, notes=quiet)
    assert quiet == []


def test_a_hardware_rig_asks_the_operator_for_the_one_setting(tmp_path: Path) -> None:
    hardware, sim = rigs.parse(HARDWARE_RIG, "hw.toml"), rigs.parse(*rigs.resolve("sim"))
    stated = SEQ.format(conditions=f"[conditions]\n{ONE}", dspeed="20.0", sweep="")
    (line,) = brake_notes(parse(stated, "s.toml").conditions(), hardware, tmp_path)
    assert "set the eddy-current brake's field current to 0.05 A on the rig" in line
    unstated = SEQ.format(conditions="", dspeed="20.0", sweep="")
    (none,) = brake_notes(parse(unstated, "s.toml").conditions(), hardware, tmp_path)
    assert "states no field current" in none
    # The simulated rigs set it themselves: nothing to say without a parameter file.
    assert brake_notes(parse(SWEEP, "s.toml").conditions(), sim, tmp_path) == []
    # Two settings in one run: the bench cannot change the brake, and the run would not
    # wait while the operator did; refused before a port is opened.
    seq, rig = tmp_path / "swept.toml", tmp_path / "hw.toml"
    seq.write_text(SWEEP, encoding="utf-8")
    rig.write_text(HARDWARE_RIG, encoding="utf-8")
    with pytest.raises(RunInputError, match=r"brake_field_current_a: the conditions need 0, 0.15"):
        run_sequence(seq, rig, record=False)


def test_compare_models_each_engagement_with_its_recorded_brake(swept: Path) -> None:
    rec = load(swept)
    c = compare_model(rec, Params())  # the model's own brake is the shipped 0.05 A
    assert c.notes == []
    # The test's peak is the largest of the noisy 10 kHz samples: the simulated sensor's
    # 2 mV (0.05 Nm) noise lifts it by a few sigma, which is more than 1 % of the heavy
    # brake's 6-8 Nm peaks at 20 rpm (model 0.07-0.10 Nm below).
    for m in c.engagements:
        assert abs(m.test_peak_nm - m.model_peak_nm) < 0.01 * m.test_peak_nm + 0.2, m
        assert m.nrmse < 0.01 and abs(m.time_err_ms) <= 1.0, m
    # A recording from before the rows held it: the model's brake, said so, and it shows.
    for r in rec.results:
        del r.values["brake_field_current_a"]
    old = compare_model(rec, Params())
    assert len(old.notes) == 1 and "rig.brake_field_current_a = 0.05 A applies" in old.notes[0]
    assert old.overall()["mean_nrmse"] > 5 * c.overall()["mean_nrmse"]
    assert old.overall()["max_abs_peak_err_pct"] > 10.0


def test_compare_cli_uses_the_recorded_brake_unless_told_otherwise(swept: Path) -> None:
    res = runner.invoke(app, ["compare", str(swept), "--json"])
    assert res.exit_code == 0, res.output
    recorded = json.loads(res.stdout)
    assert recorded["notes"] == [] and recorded["overall"]["passed"] == 4
    told = runner.invoke(app, ["compare", str(swept), "--json", "--brake-field-current-a", "0.05"])
    wrong = json.loads(told.stdout)
    assert wrong["overall"]["mean_nrmse"] > 5 * recorded["overall"]["mean_nrmse"]
    with pytest.raises(CompareError, match="a condition of the test, recorded or stated"):
        fit(load(swept), ["rig.brake_field_current_a"], Params())
