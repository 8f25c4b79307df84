"""The speed difference the bench records at firing: its mean over a window (bench/dspeed.py)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from bench.dspeed import WindowMean
from bench.redetect import redetect
from bench.run import run_sequence
from bench.sequence import SequenceFileError, parse
from recordings import EventKind, read


def test_window_mean_keeps_the_window_and_skips_nan() -> None:
    w = WindowMean(0.05)
    assert math.isnan(w.mean)
    for k in range(100):  # 1 ms ticks: a reading that alternates 20.0 / 21.5
        w.update(k * 1_000_000, 20.0 if k % 2 else 21.5)
    assert w.mean == pytest.approx(20.75)
    w.update(100_000_000, math.nan)  # skipped, and the window still moves on
    assert w.mean == pytest.approx(20.75, abs=0.05)
    for k in range(101, 160):
        w.update(k * 1_000_000, 30.0)
    assert w.mean == pytest.approx(30.0)  # the old readings have left the window
    w.clear()
    assert math.isnan(w.mean)
    with pytest.raises(ValueError, match="must be > 0"):
        WindowMean(0.0)


SEQ = """
[sequence]
name = "dspeed"
[steps]
stable_settle_s = 0.1
hold_s = 0.2
cool_down_s = 0.05
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [25.0, 35.0, 55.0]
"""


def test_the_valve_fires_at_the_difference_asked_and_the_row_records_it(tmp_path: Path) -> None:
    seq = tmp_path / "seq.toml"
    seq.write_text(SEQ, encoding="utf-8")
    out = tmp_path / "run.mcap"
    res = run_sequence(seq, "sim", out=out, notify=[].append)
    assert res.outcome.exit_code == 0, res.outcome.status
    rec = read(out)
    fires = [e.t_ns for e in rec.events if e.kind is EventKind.step and e.name == "fire"]
    sleeve, dog = rec.plant["sleeve_speed_rpm"], rec.plant["dog_speed_rpm"]
    rows = sorted(rec.results, key=lambda r: r.t_ns)
    assert len(rows) == len(fires) == 3
    for row, t_fire in zip(rows, fires, strict=True):
        asked, measured = row.values["dspeed_rpm"], row.values["dspeed_at_fire_rpm"]
        i = int(np.searchsorted(sleeve.t_ns, t_fire))
        true = sleeve.values[i] - dog.values[i]
        # The plant holds the difference asked; the row says what it had (one tick's
        # 10 ms encoder reading was up to 1.1 rpm off it).
        assert abs(true - asked) < 0.3, (asked, true)
        assert abs(measured - true) < 0.3, (measured, true)
        # And it keeps it while the valve opens (44 ms), the drive held where it was: left
        # on the last setpoint, which followed one tick's reading, it drifted by up to 1.2 rpm.
        j = int(np.searchsorted(sleeve.t_ns, t_fire + 40_000_000))
        later = sleeve.values[j] - dog.values[j]
        assert abs(later - asked) < 0.3, (asked, later)
    # replay --redetect takes it the same way from the recorded readings.
    again = redetect(rec)
    assert [r.detection.dspeed_at_fire_rpm for r in again] == pytest.approx(
        [r.values["dspeed_at_fire_rpm"] for r in rows], abs=1e-9
    )


def _mute_encoder(monkeypatch: pytest.MonkeyPatch, after_s: float, for_s: float) -> None:
    """The simulated encoder gives no counts from after_s into the first set_dspeed, for
    for_s (math.inf: never again)."""
    import sim.devices as devices
    from bench.sequencer import Sequencer

    span: dict[str, float] = {}
    read_counts = devices.SimEncoder._read_counts

    def mute(self):  # type: ignore[no-untyped-def]
        t, c = read_counts(self)
        now = self._hw.now_ns()
        if span and span["from"] <= now < span["to"]:
            return t[:0], c[:0]
        return t, c

    set_step = Sequencer._set_step

    def watch(self, step):  # type: ignore[no-untyped-def]
        set_step(self, step)
        if step.value == "set_dspeed" and not span:
            span["from"] = self.t_ns + after_s * 1e9
            span["to"] = span["from"] + for_s * 1e9

    monkeypatch.setattr(devices.SimEncoder, "_read_counts", mute)
    monkeypatch.setattr(Sequencer, "_set_step", watch)


def test_a_stale_encoder_is_not_fired_on(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    # The encoder's counts stop coming once set_dspeed is under way: its speed stays the
    # last one it gave, finite, so arm must look at the stream's health to refuse.
    _mute_encoder(monkeypatch, 0.05, math.inf)
    seq = tmp_path / "seq.toml"
    seq.write_text(SEQ, encoding="utf-8")
    out = tmp_path / "run.mcap"
    res = run_sequence(seq, "sim", out=out, notify=[].append)
    assert res.outcome.exit_code != 0
    assert "encoder counts are stale" in res.outcome.status.reason
    rec = read(out)
    assert not [e for e in rec.events if e.kind is EventKind.step and e.name == "fire"]
    safe = res.outcome.safe  # and the run ends in the safe state
    assert 0 <= safe.entered_ns <= safe.complete_ns, safe.problems


def test_a_gap_in_the_encoder_counts_holds_the_last_command(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # 15 ms without counts while the difference is set: the speed is NaN for a few ticks.
    # The drive keeps its last command (a NaN setpoint would end the run with an
    # exception), the hold starts again, and the engagement goes on.
    _mute_encoder(monkeypatch, 0.05, 0.015)
    seq = tmp_path / "seq.toml"
    seq.write_text(SEQ, encoding="utf-8")
    res = run_sequence(seq, "sim", out=tmp_path / "run.mcap", notify=[].append)
    assert res.outcome.exit_code == 0, res.outcome.status
    assert all(r.passed for r in res.outcome.rows)


def test_sleeve_slower_is_recorded_too(tmp_path: Path) -> None:
    # The worst case a review found for the recorded mean: a one-count step of the reading
    # in the last ~10 ms before firing, which the mean still holds the level before.
    seq = tmp_path / "seq.toml"
    seq.write_text(
        SEQ.replace(
            "dspeed_rpm = [25.0, 35.0, 55.0]", 'dspeed_rpm = [35.0]\ndirection = ["sleeve-slower"]'
        ),
        encoding="utf-8",
    )
    out = tmp_path / "run.mcap"
    res = run_sequence(seq, "sim", out=out, notify=[].append)
    assert res.outcome.exit_code == 0, res.outcome.status
    rec = read(out)
    (t_fire,) = [e.t_ns for e in rec.events if e.kind is EventKind.step and e.name == "fire"]
    sleeve, dog = rec.plant["sleeve_speed_rpm"], rec.plant["dog_speed_rpm"]
    i = int(np.searchsorted(sleeve.t_ns, t_fire))
    true = sleeve.values[i] - dog.values[i]
    (row,) = rec.results
    assert abs(true + 35.0) < 0.6 and abs(row.values["dspeed_at_fire_rpm"] - true) < 0.6


def test_the_window_is_of_settled_readings() -> None:
    text = SEQ.replace("[steps]\n", "[steps]\ndspeed_window_s = 0.2\n")
    with pytest.raises(
        SequenceFileError, match=r"dspeed_window_s: 0.2 s must not exceed dspeed_settle_s"
    ):
        parse(text, "w.toml")
