"""A simulated rig with plant.alignment = "random" records the angle it drew per firing."""

from __future__ import annotations

import json
from pathlib import Path

import bench.rig
from bench.compare import compare_model, compare_recordings, load
from bench.run import run_sequence
from recordings import EventKind, read
from sim import Params
from tests.bench.test_run_endings import SHORT  # two conditions, 30 and 40 rpm


def _run(tmp_path: Path, alignment: str) -> Path:
    tmp_path.mkdir(parents=True, exist_ok=True)
    rig_text = bench.rig.resolve("sim")[0].replace(
        "[plant]\n", f'[plant]\nalignment = "{alignment}"\n', 1
    )
    (tmp_path / "rig.toml").write_text(rig_text, encoding="utf-8")
    (tmp_path / "seq.toml").write_text(SHORT, encoding="utf-8")
    out = tmp_path / f"{alignment}.mcap"
    res = run_sequence(tmp_path / "seq.toml", str(tmp_path / "rig.toml"), out=out)
    assert res.outcome.exit_code == 0
    assert all(r.passed for r in res.outcome.rows)
    return out


def test_each_firing_records_the_angle_drawn_for_it(tmp_path: Path) -> None:
    rec = read(_run(tmp_path, "random"))
    drawn = [e for e in rec.events if e.kind == EventKind.info and e.name == "alignment"]
    fired = [e for e in rec.events if e.kind == EventKind.step and e.name == "fire"]
    assert len(drawn) == len(fired) == 2
    # Each angle is drawn when the valve's force reaches the sleeve, after the fire step.
    assert all(f.t_ns <= d.t_ns for f, d in zip(fired, drawn, strict=True))
    assert len({e.number for e in drawn}) == 2
    # Each comes just before the stage it starts, at the same tick.
    for d in drawn:
        after = rec.events[rec.events.index(d) + 1]
        assert (after.kind, after.value, after.t_ns) == (EventKind.stage, "1", d.t_ns)
    assert "leading flank" in drawn[0].detail  # the unilateral convention, said
    # Both engagements really locked: the simulated plant agrees with the detector.
    assert not [e for e in rec.events if e.name == "lock detection"]
    assert json.loads(rec.metadata.extra["plant"])["alignment"] == "random"
    # The model replays at the fixed angle: the comparison says the recording's were drawn.
    notes = compare_model(load(tmp_path / "random.mcap"), Params()).notes
    assert any("at random" in n and "unilateral.ring_phase_rad" in n for n in notes), notes
    fixed = _run(tmp_path / "other", "fixed")
    pair = compare_recordings(load(tmp_path / "random.mcap"), load(fixed)).notes
    assert any("the test recording's simulated plant drew" in n for n in pair), pair


def test_a_fixed_alignment_records_none(tmp_path: Path) -> None:
    rec = read(_run(tmp_path, "fixed"))
    assert not [e for e in rec.events if e.name in ("alignment", "lock detection")]
    assert json.loads(rec.metadata.extra["plant"])["alignment"] == "fixed"
    assert not any(
        "at random" in n for n in compare_model(load(tmp_path / "fixed.mcap"), Params()).notes
    )


def test_a_lock_up_the_simulated_plant_does_not_have_is_warned_of(tmp_path: Path) -> None:
    # Seed 8 starts the thesis-rig's 10 rpm engagement where the difference dies away on
    # the dog gear's face (docs/decisions.md): the speeds match with no lock-up.
    rig_text = bench.rig.resolve("sim")[0].replace("seed = 0", "seed = 8", 1)
    rig_text = rig_text.replace("[plant]\n", '[plant]\nalignment = "random"\n', 1)
    (tmp_path / "rig.toml").write_text(rig_text, encoding="utf-8")
    notes: list[str] = []
    res = run_sequence(
        "thesis-rig", str(tmp_path / "rig.toml"), out=tmp_path / "run.mcap", notify=notes.append
    )
    first = res.outcome.rows[0]
    assert not first.passed and "torque peak" in first.reason  # what a real rig would show
    warned = [n for n in notes if "the simulated plant is not engaged" in n]
    assert len(warned) == 1 and warned[0].startswith("warning: condition 0:")
    rec = read(tmp_path / "run.mcap")
    (event,) = [e for e in rec.events if e.name == "lock detection"]
    assert event.kind == EventKind.warning and "condition 0" in event.detail
