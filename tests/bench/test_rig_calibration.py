"""Rig files' [calibration]: a calibration file for the driver, the simulated sensor's hidden
transfer, the age limit; recordings of a run carry the file and the age warning (issue 7)."""

from __future__ import annotations

import datetime as dt
import json
from pathlib import Path

import numpy as np
import pytest

from bench import rig as rigmod
from bench.run import RunInputError, run_sequence
from calibration import (
    CalibrationFile,
    LinearCalibration,
    example_points_path,
    fit_points,
    from_fit,
    read_points_csv,
)
from recordings import EventKind, read
from tests.bench.test_rig import GOOD

SIM = (
    """
[rig]
name = "calrig"
[plant]
topology = "rig"
synchronizer = "unilateral"
motor_rpm = 0.0
[calibration]
{cal}
"""
    + GOOD
    + "noise_v = 0.0\n"
)  # the [torque_sensor] section is GOOD's last

ONE_CONDITION = """
[sequence]
name = "one"
[steps]
stable_settle_s = 0.1
hold_s = 0.1
cool_down_s = 0.05
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [30.0]
"""


def table_cal(created: dt.datetime | None = None) -> CalibrationFile:
    points = read_points_csv(example_points_path())
    return from_fit(
        fit_points(points), points, sensor_id="ati-2000", operator="test", created=created
    )


def write_rig(tmp_path: Path, cal: str, name: str = "rig.toml") -> Path:
    p = tmp_path / name
    p.write_text(SIM.format(cal=cal), encoding="utf-8")
    return p


def settle(r: rigmod.Rig, seconds: float = 0.05) -> None:
    t = r.clock.now_ns()
    for _ in range(round(seconds * 1e9 / r.clock.tick_ns)):
        t += r.clock.tick_ns
        r.clock.wait_until(t)


def test_a_calibration_file_relative_to_the_rig_file_is_what_the_driver_applies(
    tmp_path: Path,
) -> None:
    (tmp_path / "cal").mkdir()
    cal = table_cal()
    cal.save(tmp_path / "cal" / "ati.cal.json")
    sub = tmp_path / "rigs"
    sub.mkdir()
    path = write_rig(sub, 'file = "../cal/ati.cal.json"')
    with rigmod.load(path) as r:
        applied = r.torque_sensor.calibration
        assert isinstance(applied, CalibrationFile) and applied.id == cal.id
        settle(r)
        r.torque_sensor.read()
        settle(r)
        blk = r.torque_sensor.read()
        # The hidden truth defaults to the stand-in line: 2.005 V at rest, read by the file.
        assert np.allclose(blk.voltage.values, 2.005)
        assert blk.calibration_id == cal.id
        assert np.allclose(blk.torque_nm, cal.torque_nm(np.array([2.005])))
        assert r.calibration_warning() is None


def test_without_a_file_the_linear_stand_in_stays(tmp_path: Path) -> None:
    with rigmod.load(write_rig(tmp_path, "gain_nm_per_v = 25.0\nzero_v = 2.0")) as r:
        assert r.torque_sensor.calibration == LinearCalibration(25.0, 2.0)
        assert r.calibration_warning() is None


def test_the_hidden_true_transfer_is_apart_from_the_applied_calibration(tmp_path: Path) -> None:
    text = "sim_true_gain_nm_per_v = 24.7\nsim_true_zero_v = 2.013"
    with rigmod.load(write_rig(tmp_path, text)) as r:
        assert r.torque_sensor.calibration == LinearCalibration()  # the driver's stand-in
        sensor = r.sim_devices["torque_sensor"]
        assert sensor.true_transfer == LinearCalibration(24.7, 2.013)
        settle(r)
        r.torque_sensor.read()
        settle(r)
        blk = r.torque_sensor.read()
        assert np.allclose(blk.voltage.values, 2.013)  # at rest: the hidden zero
        assert np.allclose(blk.torque_nm, 25.2 * (2.013 - 2.005))  # what the stand-in says


@pytest.mark.parametrize(
    ("cal", "message"),
    [
        ('file = "nope.json"', "calibration.file: .*nope.json: cannot read"),
        ('file = "bad.json"', "calibration.file: .*bad.json: not a JSON calibration file"),
        ('file = "edited.json"', "calibration.file: .*edited.json: field id .* edited"),
        ('file = "good.json"\ngain_nm_per_v = 25.0', "calibration: file and gain_nm_per_v"),
        ("sim_true_gain_nm_per_v = 0.0", "calibration.sim_true_gain_nm_per_v: .*non-zero"),
        ("sim_true_zero_v = nan", "calibration.sim_true_zero_v"),
        ("max_age_days = 0", "calibration.max_age_days"),
        ("files = 'x'", "calibration.files"),
    ],
)
def test_bad_calibration_keys_name_the_rig_file_and_the_key(
    tmp_path: Path, cal: str, message: str
) -> None:
    good = table_cal()
    good.save(tmp_path / "good.json")
    (tmp_path / "bad.json").write_text("{ not json")
    edited = json.loads(good.to_json())
    edited["operator"] = "someone else"
    (tmp_path / "edited.json").write_text(json.dumps(edited))
    path = write_rig(tmp_path, cal)
    with pytest.raises(rigmod.RigFileError, match=str(path) + ": " + message):
        rigmod.load(path)


def test_a_run_records_the_calibration_file_and_its_id(tmp_path: Path) -> None:
    cal = table_cal()
    cal.save(tmp_path / "ati.cal.json")
    rig = write_rig(tmp_path, 'file = "ati.cal.json"')
    seq = tmp_path / "one.toml"
    seq.write_text(ONE_CONDITION, encoding="utf-8")
    notes: list[str] = []
    res = run_sequence(seq, rig, out=tmp_path / "run.mcap", notify=notes.append)
    assert len(res.outcome.rows) == 1
    rec = read(res.recording)  # type: ignore[arg-type]
    att = rec.attachments["calibration.json"]
    assert att.data == (tmp_path / "ati.cal.json").read_bytes()
    assert rec.metadata.calibration == cal.id
    assert not [e for e in rec.events if e.name == "calibration age"]
    assert not notes


def test_an_old_calibration_warns_at_the_start_and_in_the_recording(tmp_path: Path) -> None:
    old = table_cal(created=dt.datetime.now(dt.UTC) - dt.timedelta(days=40))
    old.save(tmp_path / "old.cal.json")
    rig = write_rig(tmp_path, 'file = "old.cal.json"\nmax_age_days = 30')
    seq = tmp_path / "one.toml"
    seq.write_text(ONE_CONDITION, encoding="utf-8")
    notes: list[str] = []
    res = run_sequence(seq, rig, out=tmp_path / "run.mcap", notify=notes.append)
    assert len(notes) == 1 and "40 days old" in notes[0] and "limit is 30 days" in notes[0]
    rec = read(res.recording)  # type: ignore[arg-type]
    warned = [e for e in rec.events if e.name == "calibration age"]
    assert len(warned) == 1 and warned[0].kind is EventKind.warning
    assert "40 days old" in warned[0].detail and old.id in warned[0].detail
    assert warned[0].t_ns == rec.events[0].t_ns  # at the start, before the first step


def test_a_bad_calibration_file_is_bad_run_input(tmp_path: Path) -> None:
    rig = write_rig(tmp_path, 'file = "missing.json"')
    seq = tmp_path / "one.toml"
    seq.write_text(ONE_CONDITION, encoding="utf-8")
    with pytest.raises(RunInputError, match=r"calibration\.file"):
        run_sequence(seq, rig, out=tmp_path / "run.mcap")


def test_a_reading_below_a_calibration_file_s_range_is_flagged_not_extrapolated(
    tmp_path: Path,
) -> None:
    cal = table_cal()
    cal.save(tmp_path / "ati.cal.json")
    lo = cal.summary["valid_range_v"][0]  # 1.9937 V: Table 7.1's line reads 0 Nm there
    with rigmod.load(write_rig(tmp_path, 'file = "ati.cal.json"')) as r:
        sensor = r.sim_devices["torque_sensor"]
        sensor.offset_v = -0.05  # a zero drift: at rest 2.005 - 0.05 V, below the range
        settle(r)
        r.torque_sensor.read()
        settle(r)
        blk = r.torque_sensor.read()
        assert len(blk) and np.all(blk.voltage.values < lo)
        assert blk.calibration_id == cal.id
        assert not blk.in_range.any()
        assert np.isnan(blk.torque_nm).all()  # not the line's -1.3 Nm
        assert r.torque_sensor.health().out_of_range and not r.torque_sensor.health().ok
