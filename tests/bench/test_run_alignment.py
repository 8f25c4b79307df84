"""A simulated rig with plant.alignment = "random" records the angle it drew per firing."""

from __future__ import annotations

import json
from pathlib import Path

import bench.rig
from bench.compare import compare_model, load
from bench.run import run_sequence
from recordings import EventKind, read
from sim import Params
from tests.bench.test_run_endings import SHORT  # two conditions, 30 and 40 rpm


def _run(tmp_path: Path, alignment: str) -> Path:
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
    assert json.loads(rec.metadata.extra["plant"])["alignment"] == "random"
    # The model replays at the fixed angle: the comparison says the recording's were drawn.
    notes = compare_model(load(tmp_path / "random.mcap"), Params()).notes
    assert any("at random" in n and "ring_phase_rad" in n for n in notes), notes


def test_a_fixed_alignment_records_none(tmp_path: Path) -> None:
    rec = read(_run(tmp_path, "fixed"))
    assert not [e for e in rec.events if e.name == "alignment"]
    assert json.loads(rec.metadata.extra["plant"])["alignment"] == "fixed"
    assert not any(
        "at random" in n for n in compare_model(load(tmp_path / "fixed.mcap"), Params()).notes
    )
