"""Sequence files: validation with the file and key named, expansion of the sweep."""

from __future__ import annotations

from pathlib import Path

import pytest

from bench.sequence import SequenceFileError, load, parse

MINIMAL = """
[sequence]
name = "t"
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [10.0, 20.0]
"""


def test_the_shipped_default_is_the_thesis_rig_study() -> None:
    seq = load()
    conds = seq.conditions()
    assert seq.name == "thesis-rig"
    at_500 = [c.dspeed_rpm for c in conds if c.motor_rpm == 500.0]
    assert at_500 == [10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0, 55.0]
    assert [(c.motor_rpm, c.dspeed_rpm) for c in conds if c.motor_rpm != 500.0] == [
        (200.0, 35.0),
        (300.0, 35.0),
    ]
    assert all(c.direction == "sleeve-faster" for c in conds)  # the unilateral rule
    assert [c.index for c in conds] == list(range(12))
    # The shipped rig's light brake (docs/decisions.md), stated as the test's condition.
    assert {c.brake_field_current_a for c in conds} == {0.05}


def test_the_brake_setting_from_the_conditions_or_swept() -> None:
    assert {c.brake_field_current_a for c in parse(MINIMAL, "t.toml").conditions()} == {None}
    stated = MINIMAL.replace("[[sweep]]", "[conditions]\nbrake_field_current_a = 0.05\n[[sweep]]")
    assert [c.brake_field_current_a for c in parse(stated, "t.toml").conditions()] == [0.05] * 2
    # A sweep's own list is the outermost: each setting's conditions run together.
    swept = stated + "[[sweep]]\nmotor_rpm = [300.0]\ndspeed_rpm = [10.0, 20.0]\n"
    swept += "brake_field_current_a = [0.0, 0.2]\n"
    conds = parse(swept, "t.toml").conditions()
    assert [(c.brake_field_current_a, c.motor_rpm, c.dspeed_rpm) for c in conds] == [
        (0.05, 500.0, 10.0),
        (0.05, 500.0, 20.0),
        (0.0, 300.0, 10.0),
        (0.0, 300.0, 20.0),
        (0.2, 300.0, 10.0),
        (0.2, 300.0, 20.0),
    ]
    assert [c.index for c in conds] == list(range(6))


def test_repeats_directions_and_a_seeded_shuffle() -> None:
    text = MINIMAL.replace(
        "dspeed_rpm = [10.0, 20.0]",
        'dspeed_rpm = [10.0, 20.0]\ndirection = ["sleeve-faster", "sleeve-slower"]\nrepeats = 3',
    )
    plain = parse(text, "t.toml").conditions()
    assert len(plain) == 12
    assert {c.signed_dspeed_rpm for c in plain} == {10.0, 20.0, -10.0, -20.0}
    shuffled = parse(text + "[order]\nrandomize = true\nseed = 7\n", "t.toml").conditions()
    again = parse(text + "[order]\nrandomize = true\nseed = 7\n", "t.toml").conditions()
    key = [(c.motor_rpm, c.signed_dspeed_rpm, c.repeat) for c in shuffled]
    assert key == [(c.motor_rpm, c.signed_dspeed_rpm, c.repeat) for c in again]
    assert sorted(key) == sorted((c.motor_rpm, c.signed_dspeed_rpm, c.repeat) for c in plain)
    assert key != [(c.motor_rpm, c.signed_dspeed_rpm, c.repeat) for c in plain]


SWEPT = "dspeed_rpm = [10.0]\nbrake_field_current_a"


@pytest.mark.parametrize(
    ("change", "expect"),
    [
        (("dspeed_rpm = [10.0, 20.0]", "dspeed_rpm = [-5.0]"), "sweep.0: dspeed_rpm"),
        (("dspeed_rpm = [10.0, 20.0]", "dspeed_rpm = []"), "sweep.0.dspeed_rpm"),
        (('name = "t"', 'name = "t"\nspeed = 3'), "sequence.speed"),
        (
            ("[[sweep]]", "[limits.shaft_torque_nm]\nwarning = 50.0\ntrip = 10.0\n[[sweep]]"),
            "limits.shaft_torque_nm",
        ),
        (("[[sweep]]", "[steps]\nhold_s = -1.0\n[[sweep]]"), "steps.hold_s"),
        (("[[sweep]]", "[criteria]\ntorque_peak_nm = [30.0, 10.0]\n[[sweep]]"), "criteria"),
        (
            ("[[sweep]]", "[conditions]\nbrake_field_current_a = -0.1\n[[sweep]]"),
            "conditions: brake_field_current_a: -0.1 must be a field current of 0 A or more",
        ),
        (
            ("[[sweep]]", "[conditions]\nbrake_field_current_a = inf\n[[sweep]]"),
            "conditions: brake_field_current_a: inf",
        ),
        (
            ("[[sweep]]", "[conditions]\nbrake_field_current_a = nan\n[[sweep]]"),
            "conditions: brake_field_current_a: nan",
        ),
        (("[[sweep]]", "[conditions]\nbrake = 0.05\n[[sweep]]"), "conditions.brake"),
        (
            ("dspeed_rpm = [10.0, 20.0]", f"{SWEPT} = [0.05, -1.0]"),
            "sweep.0: brake_field_current_a: -1.0",
        ),
        (("dspeed_rpm = [10.0, 20.0]", f"{SWEPT} = []"), "sweep.0.brake_field_current_a"),
        # No value is taken by coercion: a bool or a string where a number is asked for
        # (a 1 s hold, two repeats) and a string where a bool is (the criterion off).
        (("[[sweep]]", "[steps]\nhold_s = true\n[[sweep]]"), "steps.hold_s: Input should be"),
        (("dspeed_rpm = [10.0, 20.0]", 'dspeed_rpm = ["20"]'), "sweep.0.dspeed_rpm.0"),
        (("dspeed_rpm = [10.0, 20.0]", 'dspeed_rpm = [20.0]\nrepeats = "2"'), "repeats"),
        (("[[sweep]]", '[criteria]\nmust_engage = "off"\n[[sweep]]'), "criteria.must_engage"),
        (("[[sweep]]", '[order]\nrandomize = "yes"\n[[sweep]]'), "order.randomize"),
    ],
)
def test_bad_files_name_the_file_and_the_key(change: tuple[str, str], expect: str) -> None:
    text = MINIMAL.replace(*change)
    with pytest.raises(SequenceFileError) as err:
        parse(text, "bad.toml")
    assert "bad.toml" in str(err.value)
    assert expect in str(err.value)


def test_integers_are_numbers_and_arrays_are_bands() -> None:
    text = MINIMAL.replace(
        "[[sweep]]", "[steps]\nhold_s = 1\n[criteria]\ntorque_peak_nm = [5, 50]\n[[sweep]]"
    )
    seq = parse(text, "ok.toml")
    assert seq.spec.steps.hold_s == 1.0 and isinstance(seq.spec.steps.hold_s, float)
    assert seq.spec.criteria.torque_peak_nm == (5.0, 50.0)


def test_missing_and_broken_files(tmp_path: Path) -> None:
    with pytest.raises(SequenceFileError, match="cannot read"):
        load(tmp_path / "nope.toml")
    broken = tmp_path / "broken.toml"
    broken.write_text("[sequence\nname=", encoding="utf-8")
    with pytest.raises(SequenceFileError, match="not valid TOML"):
        load(broken)
    with pytest.raises(SequenceFileError, match="sweep"):
        parse('[sequence]\nname = "x"\n', "nosweep.toml")
