"""Study files: validation (errors name the file and the key), expansion, factor mapping."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.study import GRID_LIMIT, SHIPPED, StudyFileError, load, parse

BASE = """
[study]
name = "tiny"

[scenario]
gears = [2, 1]
motor_rpm = 1500
restore = false
"""


def study_text(factors: str, sampling: str = "", outputs: str = "") -> str:
    """A study file: the tiny base plus the given tables."""
    return BASE + factors + sampling + outputs


def parsed(text: str, tmp_path: Path, allow_large: bool = False):
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    return load(path, allow_large=allow_large)


def error(text: str, tmp_path: Path, allow_large: bool = False) -> str:
    with pytest.raises(StudyFileError) as exc:
        parsed(text, tmp_path, allow_large)
    msg = str(exc.value)
    assert str(tmp_path / "study.toml") in msg  # every error names the file
    return msg


def test_unknown_factor_lists_the_known_ones(tmp_path: Path) -> None:
    msg = error(study_text('[[factor]]\nname = "synchronizer.k_rgg"\nvalues = [1]\n'), tmp_path)
    assert "factor[0] (synchronizer.k_rgg)" in msg
    assert "did you mean synchronizer.k_rg" in msg
    for known in ("control.dspeed_rpm", "powertrain.j_m", "scenario.profile", "unilateral.k_rg"):
        assert known in msg


@pytest.mark.parametrize(
    ("factor", "needle"),
    [
        ('name = "control.dspeed_rpm"\nrange = [30, 30]\nsteps = 3', "is empty"),
        ('name = "control.dspeed_rpm"\nrange = [40, 30]\nsteps = 3', "is empty"),
        ('name = "control.dspeed_rpm"\nvalues = []', "values"),
        ('name = "control.dspeed_rpm"\nrange = [10, 30]', "needs 'steps'"),
        ('name = "control.dspeed_rpm"', "exactly one of 'values' or 'range'"),
        ('name = "powertrain.j_m"\nvalues = [0.04, -1.0]', "factor powertrain.j_m: value -1.0"),
        ('name = "control.dspeed_rpm"\nrange = [0, 30]\nsteps = 2\nlog = true', "low > 0"),
        ('name = "scenario.profile"\nvalues = ["step", "ramp"]', "scenario.profile"),
        ('name = "control.dspeed_rpm"\nrange = [10, 30]\nsteps = 1', "would run the low end only"),
        ('name = "control.dspeed_rpm"\nvalues = ["20"]', "control.dspeed_rpm"),  # a string
        ('name = "scenario.motor_rpm"\nvalues = [true, 2294]', "scenario.motor_rpm = True"),
        ('name = "scenario.restore"\nvalues = [0, 1]', "scenario.restore = 0: must be true"),
    ],
)
def test_bad_factors_are_refused(tmp_path: Path, factor: str, needle: str) -> None:
    assert needle in error(study_text(f"[[factor]]\n{factor}\n"), tmp_path)


@pytest.mark.parametrize(
    ("scenario", "needle"),
    [
        ('motor_rpm = "fast"', "scenario.motor_rpm = 'fast': must be a number"),
        ("restore = 1", "scenario.restore = 1: must be true or false"),
        ('gears = [1, "2"]', "must be a list of gears"),
    ],
)
def test_a_scenario_value_of_the_wrong_type_names_its_key(
    tmp_path: Path, scenario: str, needle: str
) -> None:
    key = scenario.split(" = ")[0]
    text = study_text('[[factor]]\nname = "control.dspeed_rpm"\nvalues = [10.0]\n')
    lines = [ln for ln in text.splitlines() if not ln.startswith(f"{key} = ")]
    text = "\n".join(lines).replace("[scenario]", f"[scenario]\n{scenario}", 1) + "\n"
    assert needle in error(text, tmp_path)


def test_a_field_cannot_be_set_twice(tmp_path: Path) -> None:
    text = study_text(
        '[[factor]]\nname = "synchronizer.k_rg"\nvalues = [1000]\n'
        '[[factor]]\nname = "synchronizer.k_rg[0]"\nvalues = [2000]\n'
    )
    assert "set twice" in error(text, tmp_path)


def test_unknown_metric_and_channel(tmp_path: Path) -> None:
    factor = '[[factor]]\nname = "control.dspeed_rpm"\nvalues = [10]\n'
    msg = error(study_text(factor, outputs='[outputs]\nmetrics = ["peak"]\n'), tmp_path)
    assert "outputs.metrics" in msg and "torque_peak_nm" in msg
    msg = error(study_text(factor, outputs='[outputs]\nchannels = ["speed"]\n'), tmp_path)
    assert "outputs.channels" in msg and "t_halfshaft" in msg


def test_a_channel_the_topology_has_not_got_is_refused(tmp_path: Path) -> None:
    factor = '[[factor]]\nname = "control.dspeed_rpm"\nvalues = [10]\n'
    vehicle = study_text(factor, outputs='[outputs]\nchannels = ["t_sensor"]\n')
    msg = error(vehicle, tmp_path)
    assert "'t_sensor' is not a channel of the vehicle topology" in msg
    rig = (
        '[study]\nname = "r"\n[scenario]\ntopology = "rig"\n'
        + factor
        + '[outputs]\nchannels = ["jerk"]\n'
    )
    msg = error(rig, tmp_path)
    assert "'jerk' is not a channel of the rig topology" in msg and "t_sensor" in msg
    ok = rig.replace('["jerk"]', '["t_sensor", "w_brake"]')
    assert parsed(ok, tmp_path).spec.outputs.channels == ["t_sensor", "w_brake"]
    both = study_text(
        '[[factor]]\nname = "scenario.topology"\nvalues = ["vehicle", "rig"]\n',
        outputs='[outputs]\nchannels = ["x_sleeve", "t_halfshaft"]\n',
    )
    msg = error(both, tmp_path)
    assert "'t_halfshaft' is not a channel of both topologies" in msg


def test_bad_base_scenario_names_the_key(tmp_path: Path) -> None:
    text = BASE.replace("motor_rpm = 1500", "motor_rpm = -5") + (
        '[[factor]]\nname = "control.dspeed_rpm"\nvalues = [10]\n'
    )
    assert "scenario.motor_rpm" in error(text, tmp_path)
    text = (
        BASE + '[params.control]\ndspeed = 3\n[[factor]]\nname = "powertrain.j_m"\nvalues = [1]\n'
    )
    assert "control.dspeed" in error(text, tmp_path)


def test_a_grid_over_a_million_points_needs_yes(tmp_path: Path) -> None:
    factors = "".join(
        f'[[factor]]\nname = "{n}"\nrange = [1, 2]\nsteps = 101\n'
        for n in ("powertrain.j_m", "powertrain.k_1", "powertrain.k_2")
    )
    assert "--yes" in error(study_text(factors), tmp_path)
    study = parsed(study_text(factors), tmp_path, allow_large=True)
    assert study.size() == 101**3 > GRID_LIMIT


def test_grid_is_the_product_in_file_order(tmp_path: Path) -> None:
    study = parsed(
        study_text(
            '[[factor]]\nname = "scenario.gears"\nvalues = [[2, 1], [1, 2]]\n'
            '[[factor]]\nname = "synchronizer.k_rg"\nrange = [1000, 3000]\nsteps = 3\n'
            '[[factor]]\nname = "control.dspeed_rpm"\nrange = [1, 100]\nsteps = 3\nlog = true\n'
        ),
        tmp_path,
    )
    pts = study.points()
    assert len(pts) == study.size() == 18
    assert [p.index for p in pts] == list(range(18))
    assert pts[0].values == ((2, 1), 1000.0, 1.0)
    assert pts[1].values == ((2, 1), 1000.0, pytest.approx(10.0))
    assert pts[3].values[1] == 2000.0
    assert pts[9].values[0] == (1, 2)


def lhs_text(method: str, seed: int, points: int = 8) -> str:
    return study_text(
        '[[factor]]\nname = "synchronizer.k_rg"\nrange = [1000, 3000]\n'
        '[[factor]]\nname = "scenario.profile"\nvalues = ["step", "bump"]\n',
        f'[sampling]\nmethod = "{method}"\npoints = {points}\nseed = {seed}\n',
    )


def test_lhs_is_stratified_and_seeded(tmp_path: Path) -> None:
    a = parse(lhs_text("lhs", 7), "a").points()
    b = parse(lhs_text("lhs", 7), "b").points()
    c = parse(lhs_text("lhs", 8), "c").points()
    assert [p.values for p in a] == [p.values for p in b]
    assert [p.values for p in a] != [p.values for p in c]
    k = np.array([p.values[0] for p in a])
    # Latin hypercube: one point in each of the 8 equal slices of the range.
    assert sorted(((k - 1000.0) / 250.0).astype(int)) == list(range(8))
    profiles = [p.values[1] for p in a]
    assert profiles.count("step") == profiles.count("bump") == 4


def test_random_sampling_is_seeded(tmp_path: Path) -> None:
    a = parse(lhs_text("random", 3), "a").points()
    b = parse(lhs_text("random", 3), "b").points()
    assert [p.values for p in a] == [p.values for p in b]
    assert all(1000.0 <= p.values[0] <= 3000.0 for p in a)
    with pytest.raises(StudyFileError, match=r"sampling: .*needs the number of points"):
        parse(study_text('[[factor]]\nname = "powertrain.j_m"\nrange = [0.04, 0.1]\n',
                         '[sampling]\nmethod = "lhs"\n'), "x")  # fmt: skip


def test_scalar_factor_sets_every_gear_an_index_one(tmp_path: Path) -> None:
    study = parsed(
        study_text(
            '[[factor]]\nname = "synchronizer.k_rg"\nvalues = [1234]\n'
            '[[factor]]\nname = "unilateral.k_rg[2]"\nvalues = [777]\n'
            '[[factor]]\nname = "scenario.motor_rpm"\nvalues = [2000]\n'
        ),
        tmp_path,
    )
    sc = study.scenario(study.points()[0].values)
    assert sc.params.synchronizer.k_rg == (1234.0, 1234.0, 1234.0)
    assert sc.params.unilateral.k_rg == (10000.0, 4000.0, 777.0)
    assert sc.motor_rpm == 2000.0 and sc.gears == (2, 1) and sc.restore is False


@pytest.mark.parametrize("name", SHIPPED)
def test_shipped_studies_load(name: str) -> None:
    study = load(name)
    assert study.size() == len(study.points()) >= 2
