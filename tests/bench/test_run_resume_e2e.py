"""harpoon-bench run end to end: the default sequence on both shipped rigs, resume, CLI."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import bench.rig
from bench.cli import app
from bench.run import RunInputError, run_sequence
from bench.sequence import load
from recordings import RunState, read

runner = CliRunner()

FIVE = """
[sequence]
name = "five"
[steps]
stable_settle_s = 0.1
hold_s = 0.1
cool_down_s = 0.05
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [25.0, 30.0, 35.0, 40.0, 45.0]
"""


@pytest.mark.parametrize("rig", ["sim", "emulated"])
def test_default_sequence_end_to_end(rig: str, tmp_path: Path) -> None:
    res = run_sequence(None, rig, out=tmp_path / "run.mcap")
    o = res.outcome
    assert o.status.state is RunState.completed, o.status
    expected = [(c.motor_rpm, c.signed_dspeed_rpm) for c in load().conditions()]
    got = [(r.values["motor_rpm"], r.values["dspeed_rpm"]) for r in o.rows]
    assert got == expected
    not_engaged = [(r.engagement, r.reason) for r in o.rows if r.values["engaged"] != 1.0]
    assert not_engaged == []
    rec = read(tmp_path / "run.mcap")
    assert rec.finished and rec.status.state is RunState.completed
    assert [(r.values["motor_rpm"], r.values["dspeed_rpm"]) for r in rec.results] == expected
    assert {"rig.toml", "sequence.toml"} <= set(rec.attachments)
    assert rec.metadata.backend == ("sim" if rig == "sim" else "emulated")
    # The plant's truth rides along for simulated rigs; the sensors' view is the signals.
    assert {"sleeve_travel_m", "stage"} <= set(rec.plant)
    assert {"torque_nm", "encoder_speed_rpm", "valve_state"} <= set(rec.signals)


TWO = FIVE.replace("[25.0, 30.0, 35.0, 40.0, 45.0]", "[15.0, 30.0]").replace("five", "two")


def test_the_emulated_rig_runs_the_same_whatever_the_threads_timing(tmp_path: Path) -> None:
    # The drivers talk to the emulators over a pseudo-terminal and a virtual CAN bus, with
    # the emulators' threads answering between ticks. On the bench clock none of that
    # timing may show: two runs of one sequence record the same samples to the bit.
    seq = tmp_path / "two.toml"
    seq.write_text(TWO, encoding="utf-8")
    recs = []
    for name in ("a", "b"):
        res = run_sequence(seq, "emulated", out=tmp_path / f"{name}.mcap")
        assert res.outcome.status.state is RunState.completed, res.outcome.status
        recs.append(read(tmp_path / f"{name}.mcap"))
    a, b = recs
    assert [r.values for r in a.results] == [r.values for r in b.results]
    # Every event alike, but the loop-timing one, which says how long the wall clock took.
    assert [e for e in a.events if e.name != "loop timing"] == [
        e for e in b.events if e.name != "loop timing"
    ]
    assert sum(e.name == "loop timing" for e in a.events) == 1
    for group in ("signals", "plant"):
        ga, gb = getattr(a, group), getattr(b, group)
        assert set(ga) == set(gb)
        for k in ga:
            assert np.array_equal(ga[k].t_ns, gb[k].t_ns), k
            assert np.array_equal(ga[k].values, gb[k].values, equal_nan=True), k


def test_a_killed_sweep_resumes_with_no_condition_missing_or_repeated(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    seq = tmp_path / "five.toml"
    seq.write_text(FIVE, encoding="utf-8")
    first = tmp_path / "first.mcap"
    launch = "import sys; from bench.cli import app; sys.argv[0] = 'harpoon-bench'; app()"
    # Paced to the wall clock, so the kill lands mid-sweep whatever the machine's speed; the
    # loop watchdog of an unpaced sim (5 s), so that a loaded CI host's pause cannot end the
    # run before the kill.
    rig = tmp_path / "rig.toml"
    text = bench.rig.resolve("sim")[0].replace("seed = 0", "seed = 0\nloop_watchdog_s = 5.0")
    rig.write_text(text, "utf-8")
    cmd = [sys.executable, "-c", launch, "run", str(seq), "--rig", str(rig), "--out", str(first)]
    cmd.append("--realtime")
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    csv = first.with_suffix(".csv")
    deadline = time.monotonic() + 60.0
    try:
        while time.monotonic() < deadline:  # once two rows are in the CSV...
            if csv.exists() and len(csv.read_text(encoding="utf-8").splitlines()) >= 3:
                break
            time.sleep(0.01)
        else:
            pytest.fail("the run wrote no rows")
        time.sleep(1.0)  # ...and the recorder has flushed them (it flushes every 0.5 s)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    old = read(first)
    assert not old.finished and old.status.state is RunState.unfinished
    done_first = [int(r.values["condition"]) for r in old.results]
    assert 2 <= len(done_first) < 5
    second = tmp_path / "second.mcap"
    monkeypatch.chdir(tmp_path)  # the old run given relative: recorded absolute
    res = run_sequence(seq, "sim", out=second, resume=Path("first.mcap"))
    assert res.outcome.status.state is RunState.completed
    done_second = [int(r.values["condition"]) for r in read(second).results]
    assert sorted(done_first + done_second) == [0, 1, 2, 3, 4]
    assert not set(done_first) & set(done_second)
    assert read(second).metadata.extra["resumed_from"].startswith(f"{first.resolve()} (")
    with pytest.raises(RunInputError, match="completed"):
        run_sequence(seq, "sim", out=tmp_path / "third.mcap", resume=second)
    seq.write_text(FIVE.replace("45.0]", "50.0]"), encoding="utf-8")
    with pytest.raises(RunInputError, match="sequence has changed"):
        run_sequence(seq, "sim", out=tmp_path / "fourth.mcap", resume=first)


def test_cli_run_prints_the_table_and_where_it_wrote(tmp_path: Path) -> None:
    seq = tmp_path / "five.toml"
    seq.write_text(FIVE, encoding="utf-8")
    out = tmp_path / "r.mcap"
    res = runner.invoke(app, ["run", str(seq), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert "completed: 5 of 5 engagements, 5 passed" in res.stdout
    assert f"recording: {out}" in res.stdout
    assert "safe state: entered" in res.stdout
    assert out.exists() and out.with_suffix(".csv").exists()
    # Not a terminal (as in a log file): each row is a line on stderr as it comes, in order.
    lines = [x for x in res.stderr.splitlines() if x.startswith("engagement #")]
    assert [x.split(" (")[0] for x in lines] == [f"engagement #{i}" for i in range(5)]
    assert "(1 of 5, about " in lines[0] and "(5 of 5)" in lines[4]
    assert all(x.endswith(": pass") and "torque peak" in x for x in lines)


def test_cli_run_dry_run_checks_limits_and_estimates_the_duration(tmp_path: Path) -> None:
    seq = tmp_path / "five.toml"
    seq.write_text(FIVE, encoding="utf-8")
    res = runner.invoke(app, ["run", str(seq), "--dry-run"])
    assert res.exit_code == 0, res.output
    assert "shaft_torque_nm" in res.stdout and "margin to trip" in res.stdout
    assert "expect about" in res.stdout
    assert "recording:" not in res.stdout


def test_cli_dry_run_checks_its_rig_file_and_refuses_what_it_cannot_do(tmp_path: Path) -> None:
    seq = tmp_path / "five.toml"
    seq.write_text(FIVE, encoding="utf-8")
    bad_rig = tmp_path / "rig.toml"
    bad_rig.write_text("[motor]\nbackend = 'simm'\n", encoding="utf-8")
    for extra, said in (
        (["--rig", str(tmp_path / "missing.toml")], "cannot read the rig file"),
        (["--rig", str(bad_rig)], "motor.backend"),
        (["--out", str(tmp_path / "x.mcap")], "a dry run writes no recording"),
        (["--view"], "a dry run shows nothing live"),
    ):
        res = runner.invoke(app, ["run", str(seq), "--dry-run", *extra], env={"COLUMNS": "300"})
        assert res.exit_code == 2, (extra, res.output)
        assert said in res.output and "Traceback" not in res.output, res.output
    assert not list(tmp_path.glob("*.mcap"))


def test_cli_dry_run_that_trips_gives_no_duration(tmp_path: Path) -> None:
    seq = tmp_path / "trip.toml"
    seq.write_text("[limits.motor_speed_rpm]\ntrip = 100.0\n" + FIVE, encoding="utf-8")
    res = runner.invoke(app, ["run", str(seq), "--dry-run"], env={"COLUMNS": "200"})
    assert res.exit_code == 3, res.output  # a limit trip
    assert "expect about" not in res.stdout
    assert "dry run: ended tripped" in res.stdout and "not known" in res.stdout
    # Quantities no engagement got to measure show "-", not a largest value of 0.
    row = next(line for line in res.stdout.splitlines() if "engaging_time_s" in line)
    assert [c.strip() for c in row.split("│")[1:3]] == ["engaging_time_s", "-"]


def test_cli_run_bad_input_exits_2(tmp_path: Path) -> None:
    res = runner.invoke(app, ["run", str(tmp_path / "missing.toml")])
    assert res.exit_code == 2
    assert "cannot read the sequence file" in res.output
    bad = tmp_path / "bad.toml"
    bad.write_text(FIVE.replace("[25.0,", "[-25.0,"), encoding="utf-8")
    res = runner.invoke(app, ["run", str(bad)])
    assert res.exit_code == 2
    assert "bad.toml" in res.output and "sweep.0: dspeed_rpm" in res.output
    a_file = tmp_path / "log.txt"
    a_file.write_text("not a folder", encoding="utf-8")
    seq = tmp_path / "five.toml"
    seq.write_text(FIVE, encoding="utf-8")
    res = runner.invoke(app, ["run", str(seq), "--out", str(a_file / "run.mcap")])
    assert res.exit_code == 2, res.output
    assert "cannot make its folder" in " ".join(res.output.split())
    assert a_file.read_text(encoding="utf-8") == "not a folder"


def test_cli_run_help_documents_the_exit_codes() -> None:
    res = runner.invoke(app, ["run", "--help"])
    assert res.exit_code == 0
    assert "Exit codes" in res.stdout
