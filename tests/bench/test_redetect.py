"""A recording served back through the driver interfaces gives its own detections again."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bench.cli import app
from bench.redetect import redetect
from bench.sequence import Steps
from recordings import read
from recordings.replay_devices import ReplayRig
from recordings.samples import path

runner = CliRunner()


def test_replayed_devices_give_the_recorded_rows_back() -> None:
    rec = read(path("engagements-500rpm.mcap"))
    found = redetect(rec)
    assert [r.condition for r in found] == [0, 1, 2]
    for r in found:
        assert r.detection.engaged
        assert r.detection.torque_peak_nm == r.recorded_peak_nm
        assert r.detection.engaging_time_s == pytest.approx(r.recorded_time_s, abs=1e-12)


def test_other_settings_change_the_detection() -> None:
    rec = read(path("engagements-500rpm.mcap"))
    loose = redetect(rec, Steps(lock_tolerance_rpm=10.0, lock_confirm_s=0.005))
    same = redetect(rec)
    assert all(
        a.detection.engaging_time_s < b.detection.engaging_time_s
        for a, b in zip(loose, same, strict=True)
    )


def test_the_replayed_torque_is_the_recorded_one() -> None:
    rec = read(path("engagements-500rpm.mcap"))
    rig = ReplayRig(rec)
    rig.clock.wait_until(rig.t_end_ns)
    blk = rig.torque_sensor.read()
    assert (blk.torque_nm == rec.signals["torque_nm"].values).all()


def test_cli_replay_redetect(tmp_path: Path) -> None:
    sample = path("engagements-500rpm.mcap")
    res = runner.invoke(app, ["replay", str(sample), "--redetect"])
    assert res.exit_code == 0, res.output
    assert "re-run on the replayed devices" in res.stdout
    cell = r"\s*([^│]+?)\s*│"
    table = [m.groups() for m in re.finditer("│" + cell * 5, res.stdout)]
    # one row per recorded engagement, recorded figures beside the same figures again
    want = []
    for r in read(sample).results:
        peak = f"{r.values['torque_peak_nm']:.3f} Nm"
        t_eng = f"{r.values['engaging_time_s'] * 1e3:.0f} ms"
        want.append((str(int(r.values["condition"])), peak, peak, t_eng, t_eng))
    assert table == want


def test_cli_replay_redetect_json() -> None:
    sample = path("engagements-500rpm.mcap")
    res = runner.invoke(app, ["replay", str(sample), "--redetect", "--json"])
    assert res.exit_code == 0, res.output
    data = json.loads(res.stdout)
    rows = read(sample).results
    assert [e["condition"] for e in data["engagements"]] == [
        int(r.values["condition"]) for r in rows
    ]
    for e, r in zip(data["engagements"], rows, strict=True):
        assert e["recorded_torque_peak_nm"] == r.values["torque_peak_nm"]
        assert e["torque_peak_nm"] == pytest.approx(r.values["torque_peak_nm"])
        assert e["engaging_time_s"] == pytest.approx(r.values["engaging_time_s"])
