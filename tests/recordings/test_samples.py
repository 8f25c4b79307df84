"""The shipped sample recordings read, and they are what tests/data/make_samples.py says."""

from __future__ import annotations

from recordings import RunState, read
from recordings.samples import path
from tests.recordings.helpers import short_sequence


def test_the_samples_read_with_their_status() -> None:
    ok = read(path("engagements-500rpm.mcap"))
    assert ok.finished and ok.status.state is RunState.completed
    assert [r.values["dspeed_rpm"] for r in ok.results] == [20.0, 35.0, 50.0]
    assert [r.values["brake_field_current_a"] for r in ok.results] == [0.05] * 3  # as stated
    hidden = read(path("hidden-parameters.mcap"))
    assert "1240" in hidden.metadata.model_parameters
    tripped = read(path("tripped.mcap"))
    assert tripped.status.state is RunState.tripped
    assert "shaft_torque_nm" in tripped.status.reason
    assert {"rig.toml", "sequence.toml"} <= set(ok.attachments)


def test_the_samples_are_whole_and_name_their_rig_and_sequence() -> None:
    for name, rig in [
        ("engagements-500rpm", "<shipped rig sim>"),
        ("hidden-parameters", "sim-hidden-parameters.toml"),
        ("tripped", "<shipped rig sim>"),
    ]:
        rec = read(path(f"{name}.mcap"))
        assert not rec.partial, rec.problems
        m = rec.metadata
        assert (m.rig_file, m.sequence_file) == (rig, f"{name}.toml")  # no scratch path
        assert set(m.channels) == {c.topic for c in rec.channels()} and len(m.channels) == 15


def test_a_live_view_of_a_run_holds_its_signals_events_and_results(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # The live listener, with an .rrd file as the sink instead of a spawned viewer.
    from rerun.chunk import RrdReader

    from bench.run import run_sequence

    seq = tmp_path / "s.toml"
    seq.write_text(short_sequence(), encoding="utf-8")
    rrd = tmp_path / "live.rrd"
    res = run_sequence(seq, "sim", record=False, view=rrd)
    assert res.outcome.status.state is RunState.completed
    rows: dict[str, int] = {}
    for chunk in RrdReader(rrd).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] = rows.get(chunk.entity_path, 0) + chunk.num_rows
    entities = set(rows)
    assert {"/torques/torque_nm", "/speeds/motor_speed_rpm", "/log"} <= entities
    assert any(e.startswith("/results/values/") for e in entities)
    assert rows["/speeds/motor_speed_rpm"] == round(res.outcome.bench_s * 1000) + 1
