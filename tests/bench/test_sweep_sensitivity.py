"""Sobol indices over a study's factors (SALib): a known case, a real sweep, bad input."""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from bench.cli import app
from bench.study import StudyFileError, parse
from bench.sweep import format_value, run_sweep
from bench.sweep_sensitivity import (
    SensitivityUnavailable,
    analyze,
    require_salib,
    saltelli_points,
)

pytest.importorskip("SALib", reason="the sensitivity extra is not installed")


def study(points: int, factors: str, metrics: str = '["torque_peak_nm"]'):
    return parse(
        f"""
[study]
name = "sobol"
[scenario]
gears = [2, 1]
motor_rpm = 1500
restore = false
{factors}
[sampling]
method = "lhs"
points = {points}
seed = 3
[outputs]
metrics = {metrics}
""",
        "sobol.toml",
    )


TWO = (
    '[[factor]]\nname = "control.dspeed_rpm"\nrange = [5, 30]\n'
    '[[factor]]\nname = "rig.k_sensor"\nrange = [1000, 5000]\n'
)


def test_indices_of_an_additive_function_are_its_variance_shares() -> None:
    # y = 2 a + b with a, b uniform on the same range: Var shares 4/5 and 1/5, no interaction.
    s = study(512, TWO)
    pts = saltelli_points(s)
    assert len(pts) == 512 * 4
    lo_a, lo_b = 5.0, 1000.0
    rows = {
        p.index: {
            "torque_peak_nm": format_value(
                2 * (p.values[0] - lo_a) / 25.0 + (p.values[1] - lo_b) / 4000.0
            )
        }
        for p in pts
    }
    table = {r["factor"]: r for r in analyze(s, rows)}
    a, b = table["control.dspeed_rpm"], table["rig.k_sensor"]
    for r, share in ((a, 0.8), (b, 0.2)):
        for key in ("S1", "ST"):
            assert math.isfinite(r[key]) and r[f"{key}_conf"] > 0
            assert abs(r[key] - share) < max(0.05, 2 * r[f"{key}_conf"])


def test_sensitivity_sweep_finds_the_factor_that_does_nothing(tmp_path: Path) -> None:
    # rig.k_sensor is a rig parameter: it cannot change a vehicle shift, so its indices
    # are exactly zero, and the threshold carries all of the variance.
    s = study(8, TWO, '["torque_peak_nm", "engaging_time_s"]')
    res = run_sweep(s, tmp_path / "out", workers=1, sensitivity=True, plots=False)
    assert res.ran == 32 and res.errors == 0 and res.sensitivity is not None
    with res.sensitivity.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 4
    for r in rows:
        s1, st = float(r["S1"]), float(r["ST"])
        assert math.isfinite(s1) and math.isfinite(float(r["S1_conf"]))
        if r["factor"] == "rig.k_sensor":
            assert s1 == 0.0 and st == 0.0
        else:
            assert st > 0.5


def test_sensitivity_needs_ranges_and_a_power_of_two() -> None:
    with pytest.raises(StudyFileError, match="needs a 'range' on every factor"):
        saltelli_points(study(8, '[[factor]]\nname = "scenario.profile"\nvalues = ["step"]\n'))
    with pytest.raises(StudyFileError, match="power of 2"):
        saltelli_points(study(10, TWO))


def test_missing_values_are_reported_not_analysed() -> None:
    s = study(4, TWO)
    rows = {p.index: {"torque_peak_nm": "1.0" if p.index else ""} for p in saltelli_points(s)}
    assert {r["missing_points"] for r in analyze(s, rows)} == {1}


def test_without_salib_the_message_says_what_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "SALib", None)
    with pytest.raises(SensitivityUnavailable, match=r"harpoon-bench\[sensitivity\]"):
        require_salib()


def test_cli_sweep_sensitivity_prints_and_writes_the_indices(tmp_path: Path) -> None:
    path = tmp_path / "sobol.toml"
    path.write_text(study(2, TWO).text, encoding="utf-8")
    out = tmp_path / "out"
    args = ["sweep", str(path), "--out", str(out), "--workers", "1", "--sensitivity"]
    res = CliRunner().invoke(app, [*args, "--no-plots"], env={"COLUMNS": "200"})
    assert res.exit_code == 0, res.output
    assert "8 points run" in res.output and "Sobol indices" in res.output
    assert "rig.k_sensor" in res.output and "0.000 ± 0.000" in res.output
    with (out / "sensitivity.csv").open(newline="") as f:
        assert {r["factor"] for r in csv.DictReader(f)} == {"control.dspeed_rpm", "rig.k_sensor"}
