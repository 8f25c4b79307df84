"""Every way a run ends reaches the safe state, and the recording says why (issue 6).

Each test ends a short run on the `sim` rig one way and checks, from the outcome and from
the recording: the safe state entered (valve released at the pressure switch, motor
commanded to zero) within 100 ms of bench time of the stop, the motor disabled after it,
the final status and its reason, and the exit code.
"""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

import bench.rig
from bench.run import RUN_OVER_MESSAGE, RunInputError, RunResult, run_sequence
from bench.sequencer import (
    EXIT_ABORTED,
    EXIT_ERROR,
    EXIT_FAULT,
    EXIT_OK,
    EXIT_TRIPPED,
    WATCHDOG_S,
    WATCHDOG_UNPACED_S,
    Sequencer,
    default_watchdog_s,
)
from recordings import EventKind, RunState, read

SAFE_WITHIN_NS = 100_000_000  # the target: 100 ms of bench time

SHORT = """
[sequence]
name = "short"
[steps]
stable_settle_s = 0.1
hold_s = 0.1
cool_down_s = 0.05
[[sweep]]
motor_rpm = [500.0]
dspeed_rpm = [30.0, 40.0]
"""


def _run(tmp_path: Path, hook=None, text: str = SHORT, **kw) -> RunResult:  # type: ignore[no-untyped-def]
    seq = tmp_path / "seq.toml"
    seq.write_text(text, encoding="utf-8")
    return run_sequence(seq, "sim", out=tmp_path / "run.mcap", on_tick=hook, **kw)


def _at(t_s: float, action):  # type: ignore[no-untyped-def]
    """A tick hook that runs action(seq) once, at the first tick at or after t_s."""
    fired = []

    def hook(seq: Sequencer) -> None:
        if not fired and seq.clock.now_ns() >= t_s * 1e9:
            fired.append(True)
            action(seq)

    return hook


def _check_safe(
    res: RunResult, state: RunState, reason: str, code: int, *, ramped: bool = True
) -> None:
    o = res.outcome
    assert o.exit_code == code, o.status
    assert o.status.state is state
    assert reason in o.status.reason
    safe = o.safe
    assert not safe.problems, safe.problems
    assert 0 <= safe.entered_ns - safe.started_ns <= SAFE_WITHIN_NS
    assert safe.complete_ns >= safe.entered_ns
    rec = read(res.recording)  # type: ignore[arg-type]
    assert rec.finished
    assert rec.status.state is state
    assert reason in rec.status.reason
    valve = rec.signals["valve_cmd"]
    assert valve.values[-1] == -1.0  # released
    assert rec.signals["motor_speed_cmd_rpm"].values[-1] == 0.0
    if ramped:  # a faulted drive cannot ramp: it is disabled and the motor coasts
        assert abs(rec.signals["motor_speed_rpm"].values[-1]) < 5.0
    done = [e for e in rec.events if e.name == "safe state complete"]
    assert done and done[-1].value == "motor disabled"


def _operator_events(res: RunResult) -> list[tuple[str, str, int]]:
    """(action, state asked for, bench time) of each operator event in the recording."""
    rec = read(res.recording)  # type: ignore[arg-type]
    return [(e.name, e.value, e.t_ns) for e in rec.events if e.kind is EventKind.operator]


def test_done(tmp_path: Path) -> None:
    res = _run(tmp_path)
    _check_safe(res, RunState.completed, "", EXIT_OK)
    assert _operator_events(res) == []
    rec = read(res.recording)  # type: ignore[arg-type]
    assert [e.name for e in rec.events[-2:]] == ["loop timing", "end"]
    timing = rec.events[-2]
    assert timing.value == "unpaced" and "longest loop stall" in timing.detail
    assert [int(r.values["condition"]) for r in res.outcome.rows] == [0, 1]
    assert all(r.passed for r in res.outcome.rows)


def test_a_realtime_run_records_its_deadline_misses(tmp_path: Path) -> None:
    one = SHORT.replace("dspeed_rpm = [30.0, 40.0]", "dspeed_rpm = [30.0]")
    res = _run(tmp_path, text=one, realtime=True)
    _check_safe(res, RunState.completed, "", EXIT_OK)
    timing = [e for e in read(res.recording).events if e.name == "loop timing"]  # type: ignore[arg-type]
    assert len(timing) == 1 and timing[0].value == "paced"
    assert timing[0].number == res.outcome.deadline_misses
    assert timing[0].detail.startswith(f"{res.outcome.deadline_misses} deadline misses; bench ")


def test_limit_trip(tmp_path: Path) -> None:
    text = SHORT + "[limits.shaft_torque_nm]\nwarning = 3.0\nalarm = 4.0\ntrip = 5.0\n"
    res = _run(tmp_path, text=text)
    _check_safe(res, RunState.tripped, "limit trip: shaft_torque_nm", EXIT_TRIPPED)
    rec = read(res.recording)  # type: ignore[arg-type]
    assert [e.kind.value for e in rec.events if e.name == "shaft_torque_nm"] == [
        "warning",
        "alarm",
        "trip",
    ]


def test_ctrl_c_once_finishes_the_engagement_then_stops(tmp_path: Path) -> None:
    hook = _at(1.5, lambda _s: os.kill(os.getpid(), signal.SIGINT))
    res = _run(tmp_path, hook, install_signals=True)
    _check_safe(res, RunState.aborted, "Ctrl-C (stopped after the current engagement)",
                EXIT_ABORTED)  # fmt: skip
    assert [int(r.values["condition"]) for r in res.outcome.rows] == [0]  # finished, not 1
    # recorded when the operator pressed (the tick after), not when the run stopped
    [(action, state, t_ns)] = _operator_events(res)
    assert (action, state) == ("ctrl-c", "aborted")
    assert 1_500_000_000 <= t_ns <= 1_502_000_000


def test_ctrl_c_twice_stops_at_once(tmp_path: Path) -> None:
    def twice(_s: Sequencer) -> None:
        os.kill(os.getpid(), signal.SIGINT)
        os.kill(os.getpid(), signal.SIGINT)

    res = _run(tmp_path, _at(1.5, twice), install_signals=True)
    _check_safe(res, RunState.aborted, "Ctrl-C twice", EXIT_ABORTED)
    assert res.outcome.rows == []
    assert [e[:2] for e in _operator_events(res)] == [("ctrl-c twice", "aborted")]


def test_signals_while_the_recording_is_finished_leave_a_completed_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The run is over and the rig safe; an impatient Ctrl-C (or a SIGTERM) now must not cut
    # the file's end record and summary short: it would read as unfinished, not completed.
    import recordings.writer

    real_close = recordings.writer.Recorder.close

    def close(self, status):  # type: ignore[no-untyped-def]
        os.kill(os.getpid(), signal.SIGINT)
        _send(signal.SIGTERM)
        return real_close(self, status)

    monkeypatch.setattr(recordings.writer.Recorder, "close", close)
    said: list[str] = []
    res = _run(tmp_path, install_signals=True, notify=said.append)
    _check_safe(res, RunState.completed, "", EXIT_OK)
    assert _operator_events(res) == []
    assert said.count(RUN_OVER_MESSAGE) == 2
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back


def test_signals_while_the_devices_are_closed_leave_the_run_as_it_ended(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real_close = bench.rig.Rig.close

    def close(self):  # type: ignore[no-untyped-def]
        os.kill(os.getpid(), signal.SIGINT)
        return real_close(self)

    monkeypatch.setattr(bench.rig.Rig, "close", close)
    said: list[str] = []
    res = _run(tmp_path, install_signals=True, notify=said.append)
    _check_safe(res, RunState.completed, "", EXIT_OK)
    assert said.count(RUN_OVER_MESSAGE) == 1
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back after


def test_cli_a_late_ctrl_c_does_not_change_the_exit_code(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The second press of an impatient operator, landing while the summary prints: the
    # run's exit code (here 0) stands, not 130 from a KeyboardInterrupt.
    from typer.testing import CliRunner

    import bench.run_cmd
    from bench.cli import app

    real_summary = bench.run_cmd._summary

    def summary(*args):  # type: ignore[no-untyped-def]
        os.kill(os.getpid(), signal.SIGINT)
        return real_summary(*args)

    monkeypatch.setattr(bench.run_cmd, "_summary", summary)
    seq = tmp_path / "seq.toml"
    seq.write_text(SHORT, encoding="utf-8")
    res = CliRunner().invoke(app, ["run", str(seq), "--out", str(tmp_path / "run.mcap")])
    assert res.exit_code == EXIT_OK, res.output
    assert RUN_OVER_MESSAGE in " ".join(res.output.split())
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def _send(num: int) -> None:
    # Only with a handler in place: a regression must fail the test, not kill pytest.
    assert signal.getsignal(num) not in (signal.SIG_DFL, None)
    os.kill(os.getpid(), num)


def _sigterm(_seq: Sequencer) -> None:
    _send(signal.SIGTERM)


def test_sigterm_stops_at_once(tmp_path: Path) -> None:
    res = _run(tmp_path, _at(1.5, _sigterm), install_signals=True)
    _check_safe(res, RunState.aborted, "SIGTERM", EXIT_ABORTED)
    assert signal.getsignal(signal.SIGTERM) is signal.SIG_DFL  # handlers restored
    [(action, state, t_ns)] = _operator_events(res)
    assert (action, state) == ("sigterm", "aborted") and t_ns <= 1_502_000_000


def test_exception(tmp_path: Path) -> None:
    def boom(_s: Sequencer) -> None:
        raise RuntimeError("injected failure")

    res = _run(tmp_path, _at(1.0, boom))
    _check_safe(res, RunState.aborted, "exception: RuntimeError: injected failure", EXIT_ERROR)


def test_a_recording_that_fails_does_not_keep_the_rig_from_the_safe_state(
    tmp_path: Path,
) -> None:
    # Every sample the loop hands on raises from t = 1 s (a full disk under the recorder):
    # the run ends as an exception, and the safe state's own events fail too.
    seen: list[Sequencer] = []

    def disk_full(_sample: object) -> None:
        raise OSError(28, "No space left on device")

    def break_recording(s: Sequencer) -> None:
        seen.append(s)
        s._emit_fn = disk_full  # type: ignore[assignment]

    try:
        _run(tmp_path, _at(1.0, break_recording))
    except Exception:  # the run may end in an error after the safe state: not asserted here
        pass
    (s,) = seen
    assert s.safe.entered_ns >= 0, s.safe.problems  # the pressure switch showed 'release'
    assert 0 <= s.safe.entered_ns - s.safe.started_ns <= SAFE_WITHIN_NS
    assert any("recording failed" in p for p in s.safe.problems)
    assert s.rig.valve.commanded is not None and s.rig.valve.commanded.name == "RELEASE"
    assert not s.rig.motor.read().enabled


def test_device_fault(tmp_path: Path) -> None:
    res = _run(tmp_path, _at(1.0, lambda s: s.rig.motor.inject_fault(0x2310)))  # type: ignore[attr-defined]
    _check_safe(
        res, RunState.tripped, "device fault: motor drive fault 0x2310", EXIT_FAULT, ramped=False
    )


def test_stale_telemetry(tmp_path: Path) -> None:
    res = _run(tmp_path, _at(1.0, lambda s: s.rig.torque_sensor.inject_dropout(1.0)))  # type: ignore[attr-defined]
    _check_safe(res, RunState.tripped, "stale telemetry: telemetry_stale_s", EXIT_FAULT)
    rec = read(res.recording)  # type: ignore[arg-type]
    trip = next(e for e in rec.events if e.kind.value == "trip")
    assert 1.0 + 0.05 <= trip.t_ns / 1e9 <= 1.0 + 0.06  # at the trip level, 50 ms


def test_watchdog(tmp_path: Path) -> None:
    res = _run(tmp_path, _at(1.0, lambda _s: time.sleep(0.6)), watchdog_s=0.2)
    _check_safe(res, RunState.tripped, "watchdog: the control loop stalled", EXIT_FAULT)


def test_a_host_pause_does_not_trip_an_unpaced_simulated_run(tmp_path: Path) -> None:
    # On unpaced virtual time the loop's pace is not the wall clock's: the watchdog only
    # catches a hung loop (WATCHDOG_UNPACED_S), and a 0.6 s pause of a loaded host is no fault.
    seen: list[float] = []
    res = _run(tmp_path, _at(1.0, lambda s: (seen.append(s.watchdog_s), time.sleep(0.6))))
    assert seen == [WATCHDOG_UNPACED_S]
    assert res.outcome.status.state is RunState.completed, res.outcome.status
    # The recording says which threshold was in force; the outcome, the pause it saw.
    start = next(e for e in read(res.recording).events if e.name == "start")  # type: ignore[arg-type]
    assert start.detail == f"loop watchdog {WATCHDOG_UNPACED_S:g} s"
    assert res.outcome.watchdog_s == WATCHDOG_UNPACED_S
    assert 0.55 <= res.outcome.longest_stall_s < WATCHDOG_UNPACED_S


def test_the_rig_file_sets_the_loop_watchdog(tmp_path: Path) -> None:
    rig = tmp_path / "rig.toml"
    text = bench.rig.resolve("sim")[0].replace("seed = 0", "seed = 0\nloop_watchdog_s = 0.3")
    rig.write_text(text, "utf-8")
    seq = tmp_path / "seq.toml"
    seq.write_text(SHORT, encoding="utf-8")
    hook = _at(1.0, lambda _s: time.sleep(0.6))  # trips at 0.3 s, not at the sim's 5 s
    res = run_sequence(seq, str(rig), out=tmp_path / "run.mcap", on_tick=hook)
    _check_safe(res, RunState.tripped, "stalled for more than 0.3 s", EXIT_FAULT)


def _sim_hardware():  # type: ignore[no-untyped-def]
    """The shipped sim rig's plant as hardware, for clocks made in a test."""
    from sim.devices import SimHardware
    from sim.simulate import Plant

    return SimHardware(Plant(topology="rig", synchronizer="unilateral", motor_rpm=500.0))


def test_the_watchdog_guards_real_time_on_the_wall_clock_and_when_paced() -> None:
    from bench.clock import VirtualClock, WallClock

    hw = _sim_hardware()
    assert default_watchdog_s(WallClock()) == WATCHDOG_S
    assert default_watchdog_s(VirtualClock(hw, pace=True)) == WATCHDOG_S
    assert default_watchdog_s(VirtualClock(hw)) == WATCHDOG_UNPACED_S


def test_a_real_time_rig_file_that_lengthens_the_watchdog_is_warned_of() -> None:
    from types import SimpleNamespace

    from bench.clock import VirtualClock, WallClock
    from bench.run import _watchdog_warning

    def rig(clock: object, key: str) -> object:
        cfg = bench.rig.parse(bench.rig.resolve("sim")[0].replace("seed = 0", key), "<t>")
        return SimpleNamespace(config=cfg, clock=clock)

    hw = _sim_hardware()
    assert "loop watchdog 2 s" in _watchdog_warning(rig(WallClock(), "loop_watchdog_s = 2"), None)  # type: ignore[arg-type]
    paced = VirtualClock(hw, pace=True)
    assert "2 s" in _watchdog_warning(rig(paced, "loop_watchdog_s = 2"), None)  # type: ignore[arg-type]
    assert _watchdog_warning(rig(WallClock(), "loop_watchdog_s = 0.3"), None) == ""  # type: ignore[arg-type]
    assert _watchdog_warning(rig(WallClock(), "seed = 0"), None) == ""  # type: ignore[arg-type]
    assert _watchdog_warning(rig(VirtualClock(hw), "loop_watchdog_s = 9"), None) == ""  # type: ignore[arg-type]
    # A caller's explicit threshold is a choice made in code, not a rig file's surprise.
    assert _watchdog_warning(rig(WallClock(), "loop_watchdog_s = 2"), 3.0) == ""  # type: ignore[arg-type]


@pytest.mark.parametrize("transport", ["canopen", "analog"])
def test_io_unit_watchdog_trip_is_a_device_fault(tmp_path: Path, transport: str) -> None:
    # On the emulated rig (real driver, pseudo-terminal): the host stops its heartbeat, the
    # unit's own watchdog releases the valve; the host must stop the run, not carry on. With
    # the analog drive the unit also disables it and zeroes the setpoint DAC: the safe
    # state's release, zero and disable are then already done (the unit refuses them), and
    # the motor coasts.
    def silence(s: Sequencer) -> None:
        s.rig.io_unit.heartbeat = lambda: None  # type: ignore[method-assign, union-attr]

    rig = tmp_path / "rig.toml"
    text = (Path(bench.rig.__file__).parent / "rigs" / "emulated.toml").read_text("utf-8")
    rig.write_text(text.replace('transport = "canopen"', f'transport = "{transport}"'), "utf-8")
    seq = tmp_path / "seq.toml"
    seq.write_text(SHORT, encoding="utf-8")
    res = run_sequence(seq, str(rig), out=tmp_path / "run.mcap", on_tick=_at(1.0, silence))
    _check_safe(
        res, RunState.tripped, "device fault: LinkLost: io_unit: the unit's watchdog tripped",
        EXIT_FAULT, ramped=transport == "canopen",
    )  # fmt: skip
    trip = read(res.recording).status.t_ns / 1e9  # type: ignore[arg-type]
    assert 1.0 + 0.25 <= trip <= 1.0 + 0.25 + 1.0  # watchdog_s after the last heartbeat, then safe


def test_a_failed_engagement_is_a_row_and_the_rig_recovers(tmp_path: Path) -> None:
    # The unilateral prototype refuses a slower sleeve: a failed row, then the sequencer
    # re-engages with the sleeve faster and runs the next condition.
    text = SHORT.replace(
        "dspeed_rpm = [30.0, 40.0]",
        'dspeed_rpm = [30.0]\ndirection = ["sleeve-slower", "sleeve-faster"]',
    ).replace("[steps]", "[steps]\ndetect_timeout_s = 0.6")
    res = _run(tmp_path, text=text)
    o = res.outcome
    assert o.exit_code == 1  # completed, a row failed its criteria
    first, second = o.rows
    assert not first.passed and "not engaged" in first.reason
    assert first.values["dspeed_at_fire_rpm"] < 0.0
    assert second.passed and second.values["engaged"] == 1.0
    rec = read(res.recording)  # type: ignore[arg-type]
    assert any(e.name == "recovered" for e in rec.events)


def test_bad_inputs_are_refused_before_anything_moves(tmp_path: Path) -> None:
    with pytest.raises(RunInputError, match="cannot read the sequence"):
        run_sequence(tmp_path / "missing.toml", "sim", out=tmp_path / "x.mcap")
    with pytest.raises(RunInputError, match="rig"):
        run_sequence(None, tmp_path / "missing-rig.toml", out=tmp_path / "x.mcap")
    (tmp_path / "x.mcap").write_bytes(b"")
    with pytest.raises(RunInputError, match="exists already"):
        run_sequence(None, "sim", out=tmp_path / "x.mcap")
    assert not (tmp_path / "x.csv").exists()
    # The result CSV beside the recording is never written over either, nor a folder there.
    (tmp_path / "y.csv").write_text("someone's rows\n")
    (tmp_path / "z.csv").mkdir()
    for name in ("y", "z"):
        with pytest.raises(RunInputError, match=rf"{name}\.csv exists already"):
            run_sequence(None, "sim", out=tmp_path / f"{name}.mcap")
        assert not (tmp_path / f"{name}.mcap").exists()
    assert (tmp_path / "y.csv").read_text() == "someone's rows\n"


def test_the_default_name_is_never_one_taken(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from bench.run import default_path
    from bench.sequence import load

    seq = load()
    monkeypatch.setattr("bench.run.time.strftime", lambda _fmt: "20261214-120000")
    first = default_path(seq, tmp_path)
    assert first.name == "20261214-120000-thesis-rig.mcap"
    first.with_suffix(".csv").write_text("")  # the CSV alone takes the name
    second = default_path(seq, tmp_path)
    assert second.name == "20261214-120000-thesis-rig-2.mcap"
    second.write_bytes(b"")
    assert default_path(seq, tmp_path).name == "20261214-120000-thesis-rig-3.mcap"


def test_csv_beside_the_recording_holds_every_row(tmp_path: Path) -> None:
    res = _run(tmp_path)
    lines = Path(res.csv).read_text(encoding="utf-8").splitlines()  # type: ignore[arg-type]
    assert lines[0].startswith("condition,repeat,motor_rpm,dspeed_rpm")
    assert len(lines) == 3
    rec = read(res.recording)  # type: ignore[arg-type]
    peaks = [r.values["torque_peak_nm"] for r in rec.results]
    col = lines[0].split(",").index("torque_peak_nm")  # by name: columns may be added
    assert np.allclose(peaks, [float(x.split(",")[col]) for x in lines[1:]], rtol=1e-5)


# --- the safe state cannot be hurried, cut short or skipped ----------------------------


def _patched_in_safe(res_seq: list[Sequencer], device: str, method: str, fail):  # type: ignore[no-untyped-def]
    """on_start hook: wrap rig.<device>.<method> so that fail(seq, n) runs before each call
    made during the safe state (n counts those calls from 0)."""

    def on_start(seq: Sequencer, _conds: object) -> None:
        res_seq.append(seq)
        dev = getattr(seq.rig, device) if device else seq.rig  # "": the rig's own service()
        orig = getattr(dev, method)
        calls = [0]

        def wrapped(*a: object, **k: object) -> object:
            if seq.step.value == "safe":
                n = calls[0]
                calls[0] += 1
                fail(seq, n)
            return orig(*a, **k)

        setattr(dev, method, wrapped)

    return on_start


@pytest.mark.parametrize("sig", ["SIGHUP", "SIGQUIT"])
def test_a_closed_terminal_or_a_quit_stops_at_once_through_the_safe_state(
    tmp_path: Path, sig: str
) -> None:
    num = getattr(signal, sig)
    res = _run(tmp_path, _at(1.5, lambda _s: _send(num)), install_signals=True)
    _check_safe(res, RunState.aborted, f"{sig}: stopped at once", EXIT_ABORTED)
    assert signal.getsignal(num) is signal.SIG_DFL  # handlers restored
    [(action, state, _t)] = _operator_events(res)
    assert (action, state) == (sig.lower(), "aborted")


def test_a_signal_inside_the_loops_own_stop_request_does_not_deadlock(tmp_path: Path) -> None:
    # A signal handler runs on the loop's thread: if it lands while the loop's own
    # request_stop (a trip) holds the lock, its request_stop must not wait on that lock.
    seqs: list[Sequencer] = []
    done = []

    def trip_then_signal(seq: Sequencer) -> None:
        def handler_inside_the_lock() -> None:
            with seq._stop_lock:  # the loop's request_stop, interrupted by the handler
                seq.request_stop(
                    RunState.aborted, "SIGTERM: stopped at once", immediate=True,
                    exit_code=EXIT_ABORTED, action="sigterm",
                )  # fmt: skip
            done.append(True)

        t = __import__("threading").Thread(target=handler_inside_the_lock, daemon=True)
        t.start()
        t.join(timeout=2.0)
        seqs.append(seq)

    # The lock is taken on another thread here, so take it re-entrantly on that thread:
    # what matters is that one thread can request a stop while it holds the lock.
    res = _run(tmp_path, _at(1.0, trip_then_signal))
    assert done == [True], "request_stop deadlocked inside the stop lock"
    _check_safe(res, RunState.aborted, "SIGTERM: stopped at once", EXIT_ABORTED)


def test_a_stop_asked_for_during_the_safe_state_is_noted_not_taken(tmp_path: Path) -> None:
    seqs: list[Sequencer] = []

    def ask(seq: Sequencer, n: int) -> None:
        if n == 0:
            seq.request_stop(
                RunState.aborted, "SIGTERM: stopped at once", immediate=True,
                exit_code=EXIT_ABORTED, action="sigterm",
            )  # fmt: skip

    res = _run(tmp_path, on_start=_patched_in_safe(seqs, "motor", "disable", ask))
    _check_safe(res, RunState.completed, "", EXIT_OK)  # the run had completed: it stays so
    [(action, value, _t)] = _operator_events(res)
    assert (action, value) == ("sigterm", "ignored")


@pytest.mark.parametrize(
    ("device", "method", "exc"),
    [
        ("valve", "release", KeyboardInterrupt()),
        ("valve", "release", SystemExit(1)),  # rich printing to a closed pipe raises this
        ("valve", "release", AttributeError("an error no driver declares")),
        ("motor", "set_speed_rpm", KeyboardInterrupt()),
    ],
)
def test_an_interrupt_or_any_error_in_the_safe_state_is_retried_and_cannot_skip_it(
    tmp_path: Path, device: str, method: str, exc: BaseException
) -> None:
    seqs: list[Sequencer] = []

    def fail_twice(_seq: Sequencer, n: int) -> None:
        if n < 2:
            raise exc

    hook = _at(1.0, lambda s: s.request_stop(
        RunState.aborted, "test stop", immediate=True, exit_code=EXIT_ABORTED))  # fmt: skip
    res = _run(tmp_path, hook, on_start=_patched_in_safe(seqs, device, method, fail_twice))
    o = res.outcome
    assert o.exit_code == EXIT_ABORTED and o.status.reason.startswith("test stop")
    assert any(f"{type(exc).__name__}" in p for p in o.safe.problems), o.safe.problems
    (seq,) = seqs
    # Retried until it went through: released, ramped to standstill, then disabled.
    assert seq.rig.valve.commanded is not None and seq.rig.valve.commanded.name == "RELEASE"
    assert abs(seq.motor_rpm) < 5.0
    assert not seq.rig.motor.read().enabled
    assert o.safe.entered_ns >= 0 and o.safe.complete_ns >= o.safe.entered_ns
    rec = read(res.recording)  # type: ignore[arg-type]
    done = [e for e in rec.events if e.name == "safe state complete"]
    assert done and done[-1].value == "motor disabled"


def test_a_failed_read_in_the_safe_state_still_follows_the_motor_down(tmp_path: Path) -> None:
    # The I/O unit's link lost (encoder reads fail), the drive's still up: the motor is
    # ramped to standstill on the drive's own speed, not disabled at speed.
    seqs: list[Sequencer] = []

    def lost(_seq: Sequencer, _n: int) -> None:
        raise OSError(5, "Input/output error")

    hook = _at(1.0, lambda s: s.request_stop(
        RunState.aborted, "test stop", immediate=True, exit_code=EXIT_ABORTED))  # fmt: skip
    res = _run(tmp_path, hook, on_start=_patched_in_safe(seqs, "", "service", lost))
    o = res.outcome
    assert any("reading the devices failed" in p for p in o.safe.problems), o.safe.problems
    (seq,) = seqs
    assert abs(seq.rig.motor.read().speed_rpm) < 5.0  # at standstill when disabled
    assert not seq.rig.motor.read().enabled


def test_an_exception_after_a_stop_was_asked_for_is_still_said(tmp_path: Path) -> None:
    def stop_then_raise(s: Sequencer) -> None:
        s.request_stop(RunState.tripped, "watchdog: test", immediate=True, exit_code=EXIT_FAULT)
        raise RuntimeError("what the stall was")

    res = _run(tmp_path, _at(1.0, stop_then_raise))
    o = res.outcome
    assert o.exit_code == EXIT_FAULT and o.status.reason.startswith("watchdog: test")
    assert "after the stop was asked for: RuntimeError: what the stall was" in o.status.reason


def test_a_recorder_that_fails_mid_run_ends_the_run_in_error_not_a_traceback(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from recordings import writer

    orig = writer.Recorder._handle
    count = [0]

    def full_disk(self: writer.Recorder, item: object) -> object:
        count[0] += 1
        if count[0] > 200:
            raise OSError(28, "No space left on device")
        return orig(self, item)

    monkeypatch.setattr(writer.Recorder, "_handle", full_disk)
    res = _run(tmp_path)
    o = res.outcome
    assert o.exit_code == EXIT_ERROR
    assert "recording failed" in o.status.reason and "No space left" in o.status.reason
    assert o.safe.complete_ns >= 0  # the rig went through its safe state first


def test_a_stop_ramp_timeout_shorter_than_the_ramp_down_is_warned_of(tmp_path: Path) -> None:
    # 540 rpm at the sim rig's 2000 rpm/s takes 0.27 s to ramp down; 0.1 s would end a
    # stop at that speed with the drive disabled at speed, coasting.
    notes: list[str] = []
    text = SHORT.replace("[steps]\n", "[steps]\nstop_ramp_timeout_s = 0.1\n")
    res = _run(tmp_path, text=text, notify=notes.append)
    warned = [n for n in notes if "stop_ramp_timeout_s = 0.1 s" in n]
    assert len(warned) == 1 and "540 rpm at 2000 rpm/s (0.3 s)" in warned[0], notes
    rec = read(res.recording)  # type: ignore[arg-type]
    assert [e.detail for e in rec.events if e.name == "stop ramp"] == warned
    (tmp_path / "q").mkdir()
    quiet: list[str] = []
    _run(tmp_path / "q", notify=quiet.append)  # the default 10 s: no warning
    assert not any("stop_ramp_timeout_s" in n for n in quiet)


def test_a_ctrl_c_in_library_use_cannot_cut_the_safe_state_short(tmp_path: Path) -> None:
    # No operator handlers (run_sequence's default): Python's own SIGINT handler would
    # raise KeyboardInterrupt wherever the safe state is; it is held off there and noted.
    seqs: list[Sequencer] = []

    def press(_seq: Sequencer, n: int) -> None:
        if n in (0, 5):  # at the start and in the middle of the ramp-down
            os.kill(os.getpid(), signal.SIGINT)

    hook = _at(1.0, lambda s: s.request_stop(
        RunState.aborted, "test stop", immediate=True, exit_code=EXIT_ABORTED))  # fmt: skip
    res = _run(tmp_path, hook, on_start=_patched_in_safe(seqs, "motor", "read", press))
    _check_safe(res, RunState.aborted, "test stop", EXIT_ABORTED)  # ramped, disabled, no problem
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # put back
    assert ("ctrl-c", "ignored") in [(a, v) for a, v, _t in _operator_events(res)]


def test_a_drive_that_switches_itself_off_stops_the_run_as_a_fault(tmp_path: Path) -> None:
    # A CANopen drive's quick stop on a lost host heartbeat, or its own protection: the run
    # must not go on as if the motor still turned under its speed loop.
    res = _run(tmp_path, _at(1.0, lambda s: s.rig.motor.disable()))
    _check_safe(  # a drive that is off cannot ramp: the motor coasts
        res, RunState.tripped, "left 'operation enabled' by itself", EXIT_FAULT, ramped=False
    )


def test_a_stop_now_is_never_replaced_by_a_finish_the_engagement(tmp_path: Path) -> None:
    # Whatever the order (a handler nested inside another's request_stop included).
    seqs: list[Sequencer] = []

    def on_start(seq: Sequencer, _c: object) -> None:
        seqs.append(seq)

    _run(tmp_path, on_start=on_start)
    (seq,) = seqs
    seq._stop_now = seq._stop_later = None
    seq._in_safe = False
    now = dict(immediate=True, exit_code=EXIT_ABORTED, action="sigterm")
    later = dict(immediate=False, exit_code=EXIT_ABORTED, action="ctrl-c")
    seq.request_stop(RunState.aborted, "now", **now)  # type: ignore[arg-type]
    seq.request_stop(RunState.aborted, "later", **later)  # type: ignore[arg-type]
    assert seq.stop_requested is not None and seq.stop_requested.reason == "now"
    seq._stop_now = seq._stop_later = None
    seq.request_stop(RunState.aborted, "later", **later)  # type: ignore[arg-type]
    seq.request_stop(RunState.aborted, "now", **now)  # type: ignore[arg-type]
    assert seq.stop_requested.reason == "now"  # type: ignore[union-attr]


def test_an_ignored_sighup_stays_ignored(tmp_path: Path) -> None:
    # nohup harpoon-bench run ...: a closed terminal must not stop the run.
    old = signal.signal(signal.SIGHUP, signal.SIG_IGN)
    seen: list[object] = []
    try:
        res = _run(tmp_path, _at(1.0, lambda _s: seen.append(signal.getsignal(signal.SIGHUP))),
                   install_signals=True)  # fmt: skip
    finally:
        signal.signal(signal.SIGHUP, old)
    assert seen == [signal.SIG_IGN]
    _check_safe(res, RunState.completed, "", EXIT_OK)


def test_a_recording_that_cannot_be_started_leaves_no_file(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from mcap.writer import Writer

    def disk_full(*_a: object, **_k: object) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Writer, "start", disk_full)
    with pytest.raises(RunInputError, match="cannot create the recording: No space left"):
        _run(tmp_path)
    assert not list(tmp_path.glob("*.mcap")) and not list(tmp_path.glob("*.csv"))


def test_a_failing_display_of_the_rows_does_not_end_the_run(tmp_path: Path) -> None:
    def on_row(_row: object) -> None:
        raise OSError("the terminal went away")

    said: list[str] = []
    res = _run(tmp_path, on_row=on_row, notify=said.append)
    _check_safe(res, RunState.completed, "", EXIT_OK)
    assert len(res.outcome.rows) == 2  # both engagements ran, and are in the CSV
    assert len(res.csv.read_text().splitlines()) == 3  # type: ignore[union-attr]
    assert said == ["warning: result rows are no longer shown (OSError('the terminal went away'))"]


def test_a_run_whose_output_pipes_are_closed_still_completes(tmp_path: Path) -> None:
    # `harpoon-bench run 2>&1 | head`, or a `| tee` killed: nobody reads the rows or the
    # summary; the run goes on, ends in its safe state and exits with its own code.
    import subprocess
    import sys

    seq = tmp_path / "seq.toml"
    seq.write_text(SHORT, encoding="utf-8")
    out = tmp_path / "run.mcap"
    code = "import sys; from bench.cli import app; sys.argv[0] = 'harpoon-bench'; app()"
    proc = subprocess.Popen(
        [sys.executable, "-c", code, "run", str(seq), "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()
    proc.stderr.close()
    assert proc.wait(timeout=300) == EXIT_OK
    rec = read(out)
    assert rec.finished and rec.status.state is RunState.completed
    assert len(rec.results) == 2


def test_the_program_keeps_a_finished_runs_exit_code_through_its_shutdown(
    tmp_path: Path,
) -> None:
    # A Ctrl-C and a SIGTERM while the interpreter shuts down after the run (a few hundred
    # ms, which an operator's late second press can hit): the run's code, 0, stands; not
    # 130 from a KeyboardInterrupt, nor 143 from SIGTERM's default. (Here in an atexit
    # hook; the later part of the shutdown, where Python has put its handlers back to the
    # default, is why the program ignores them at the OS level: tested by hand.)
    import subprocess
    import sys

    seq = tmp_path / "seq.toml"
    seq.write_text(SHORT, encoding="utf-8")
    out = tmp_path / "run.mcap"
    script = (
        "import atexit, os, signal, sys, time\n"
        "import bench.run_cmd\n"
        "from bench.main import main\n"
        "real_run = bench.run_cmd.run_sequence\n"
        "def run_then_signals(*args, **kwargs):\n"  # just after the run, before the exit
        "    result = real_run(*args, **kwargs)\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    time.sleep(0.05)\n"
        "    return result\n"
        "bench.run_cmd.run_sequence = run_then_signals\n"
        "def late():\n"
        "    os.kill(os.getpid(), signal.SIGINT)\n"
        "    os.kill(os.getpid(), signal.SIGTERM)\n"
        "    time.sleep(0.2)\n"
        "atexit.register(late)\n"
        f"sys.argv = ['harpoon-bench', 'run', {str(seq)!r}, '--out', {str(out)!r}]\n"
        "main()\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=300
    )
    assert proc.returncode == EXIT_OK, proc.stderr
    assert "Traceback" not in proc.stderr and "KeyboardInterrupt" not in proc.stderr
    assert "the shutdown after the command took over" not in proc.stderr
    assert read(out).finished


@pytest.mark.parametrize(
    ("ending", "code"),
    [
        ("raise SystemExit(4)", 4),
        ("raise SystemExit(None)", 0),
        ("raise SystemExit('a message')", 1),
        ("raise RuntimeError('a bug')", 1),
        ("return", 0),
    ],
)
def test_a_shutdown_that_hangs_ends_with_the_commands_exit_code(ending: str, code: int) -> None:
    # A thread that never ends (a driver's, say) would keep the interpreter's shutdown
    # waiting for good, with the stop signals ignored after a run: the program ends itself
    # after its grace time, with the command's own code and one line saying why.
    import subprocess
    import sys

    script = (
        "import sys, threading, time\n"
        "import bench.cli, bench.main\n"
        "bench.main.EXIT_GRACE_S = 0.5\n"
        "def command():\n"
        "    threading.Thread(target=time.sleep, args=(3600,)).start()  # not a daemon\n"
        f"    {ending}\n"
        "bench.cli.app = command\n"
        "bench.main.main()\n"
    )
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=120
    )  # without the grace: the thread's hour, and the timeout fails the test
    assert proc.returncode == code, proc.stderr
    assert f"took over 0.5 s (a thread or exit hook that does not end); exiting with {code}" in (
        proc.stderr
    )


def test_a_ctrl_c_while_the_program_loads_is_one_line_and_exit_130(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import builtins

    from bench.main import main

    real_import = builtins.__import__

    def loading(name: str, *args, **kwargs):  # type: ignore[no-untyped-def]
        if name == "bench.cli":
            raise KeyboardInterrupt  # as a Ctrl-C lands in the import of numba and the model
        return real_import(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", loading)
    with pytest.raises(SystemExit) as ended:
        main()
    assert ended.value.code == 130
    assert capsys.readouterr().err == "harpoon-bench: interrupted while starting; nothing was run\n"
