"""The shipped sample recordings read, and they are what tests/data/make_samples.py says."""

from __future__ import annotations

from recordings import RunState, read
from recordings.samples import path


def test_the_samples_read_with_their_status() -> None:
    ok = read(path("engagements-500rpm.mcap"))
    assert ok.finished and ok.status.state is RunState.completed
    assert [r.values["dspeed_rpm"] for r in ok.results] == [20.0, 35.0, 50.0]
    hidden = read(path("hidden-parameters.mcap"))
    assert "1240" in hidden.metadata.model_parameters
    tripped = read(path("tripped.mcap"))
    assert tripped.status.state is RunState.tripped
    assert "shaft_torque_nm" in tripped.status.reason
    assert {"rig.toml", "sequence.toml"} <= set(ok.attachments)
