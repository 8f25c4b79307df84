"""`harpoon-bench run` without the terminal: rig + sequence + recorder + sequencer.

``run_sequence`` composes the rig a rig file names, expands the sequence, opens the
recording (provenance, the rig and sequence files as attachments), runs the sequencer,
writes every result row to a CSV beside the recording as it comes, and closes the
recording with the run's status. ``--resume`` continues an aborted or crashed sweep at
its first unfinished condition in a new recording that names the old one.
"""

from __future__ import annotations

import csv
import json
import signal
import sys
import time
import tomllib
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

from bench import rig as rigs
from bench.sequence import Condition, Sequence, SequenceFileError, brake_settings, load
from bench.sequencer import (
    EXIT_ABORTED,
    EXIT_ERROR,
    EXIT_FAILED_CRITERIA,
    EXIT_OK,
    WATCHDOG_S,
    Outcome,
    Sequencer,
    default_watchdog_s,
    recorded_channels,
)
from recordings import (
    Event,
    EventKind,
    Metadata,
    Recorder,
    RecordingError,
    ResultRow,
    RunState,
    RunStatus,
    Sample,
    read,
    signal_topic,
)

_SWITCH_INTERVAL_S = 0.05

CSV_FIELDS = (
    "condition",
    "repeat",
    "motor_rpm",
    "dspeed_rpm",
    "brake_field_current_a",
    "dspeed_at_fire_rpm",
    "torque_peak_nm",
    "engaging_time_s",
    "valve_response_s",
    "engaged",
    "passed",
    "reason",
)


class RunInputError(ValueError):
    """Bad input to a run (sequence, rig, resume file); the message says which and why."""


@dataclass
class RunResult:
    """A finished run: its outcome and where it was written."""

    outcome: Outcome
    recording: Path | None
    csv: Path | None
    conditions: list[Condition]
    sequence: Sequence


def default_path(sequence: Sequence, folder: Path = Path("runs")) -> Path:
    """./runs/<date>-<time>-<sequence>.mcap, with -2, -3, ... if that name is taken.

    Taken: the recording or its result CSV exists. Two runs started in the same second
    and racing for one name are kept apart by the exclusive creation of the files.
    """
    stamp = time.strftime("%Y%m%d-%H%M%S")
    safe = "".join(ch if ch.isalnum() or ch in "-_" else "-" for ch in sequence.name)
    path = folder / f"{stamp}-{safe}.mcap"
    n = 1
    while path.exists() or path.with_suffix(".csv").exists():
        n += 1
        path = folder / f"{stamp}-{safe}-{n}.mcap"
    return path


def _watchdog_warning(rig: rigs.Rig, watchdog_s: float | None) -> str:
    """A warning when a real-time rig's file lengthens the loop watchdog past WATCHDOG_S.

    Only the rig file's value: a caller's explicit watchdog_s is a choice made in code.
    """
    wd = rig.config.rig.loop_watchdog_s
    if watchdog_s is not None or wd is None or wd <= WATCHDOG_S:
        return ""
    if default_watchdog_s(rig.clock) != WATCHDOG_S:
        return ""
    return (
        f"loop watchdog {wd:g} s: on this real-time rig a stalled control loop trips only "
        f"after {wd:g} s (the default is {WATCHDOG_S:g} s)"
    )


def remaining_conditions(sequence: Sequence, resume: Path) -> tuple[list[Condition], str]:
    """The conditions a resumed run still has to do, and the old run's provenance line."""
    try:
        old = read(resume)
    except (RecordingError, OSError) as exc:
        raise RunInputError(f"--resume {resume}: {exc}") from None
    att = old.attachments.get("sequence.toml")
    if att is None:
        raise RunInputError(f"--resume {resume}: the recording holds no sequence.toml")
    if att.data.decode("utf-8") != sequence.text:
        raise RunInputError(
            f"--resume {resume}: the sequence has changed since that run; resume with the "
            "same sequence file"
        )
    state = old.status.state
    if state is RunState.completed:
        raise RunInputError(f"--resume {resume}: that run completed; nothing to resume")
    done = {int(r.values["condition"]) for r in old.results if "condition" in r.values}
    todo = [c for c in sequence.conditions() if c.index not in done]
    return (
        todo,
        f"{Path(resume).resolve()} ({state.value}: {old.status.reason or 'no reason recorded'})",
    )


def ramp_warning(conditions: list[Condition], cfg: rigs.RigConfig, steps_timeout_s: float) -> str:
    """A warning when the safe state's ramp-down would outlast stop_ramp_timeout_s.

    Past the timeout the drive is disabled at whatever speed it has and the motor coasts,
    so a sequence whose top speed takes longer to ramp down than that stops uncontrolled.
    The ramp is the rig file's for a simulated or emulated drive; a real drive's own
    deceleration decides on hardware, which the bench does not know.
    """
    if cfg.motor.backend == "hardware" or not conditions:
        return ""
    top = max(abs(c.motor_rpm) + abs(c.signed_dspeed_rpm) for c in conditions)
    need_s = top / cfg.motor.ramp_rpm_per_s
    if need_s <= steps_timeout_s:
        return ""
    return (
        f"warning: stop_ramp_timeout_s = {steps_timeout_s:g} s is shorter than the ramp down "
        f"from the sequence's top speed, {top:g} rpm at {cfg.motor.ramp_rpm_per_s:g} rpm/s "
        f"({need_s:.1f} s): a stop at that speed disables the drive at speed and the motor "
        "coasts"
    )


def brake_notes(conditions: list[Condition], cfg: rigs.RigConfig, base: Path) -> list[str]:
    """What the run tells the operator about the brake before it starts (one line, or none).

    The brake's field current is the operator's to set: the bench has no brake device. On
    a hardware rig the line asks for the sequence's setting (one for the whole run: the
    run cannot wait while it is changed); on a simulated rig the plant's brake takes the
    sequence's setting, and the line warns when the rig's parameter file states another.
    """
    stated = brake_settings(conditions)
    if cfg.motor.backend == "hardware":
        if len(stated) > 1:
            raise RunInputError(
                "brake_field_current_a: the conditions need "
                + ", ".join(f"{a:g}" for a in stated)
                + " A; the bench cannot set the brake and the run does not stop while the "
                "operator changes it: run one sequence per brake setting"
            )
        if not stated:
            return [
                "brake: the sequence states no field current for the eddy-current brake; "
                "the rows record none (compare then needs --brake-field-current-a)"
            ]
        return [
            f"brake: set the eddy-current brake's field current to {stated[0]:g} A on the "
            "rig (the bench cannot set it); the rows record it as stated"
        ]
    plant = _stated_plant_brake(cfg, base)
    if plant is None or all(a == plant for a in stated):
        return []
    return [
        "warning: the sequence's brake field current ("
        + ", ".join(f"{a:g}" for a in stated if a != plant)
        + f" A) overrides the rig's plant parameter rig.brake_field_current_a = {plant:g} A "
        f"({cfg.plant.params})"
    ]


def _stated_plant_brake(cfg: rigs.RigConfig, base: Path) -> float | None:
    """The brake field current the rig file's plant parameter file states, if it does.

    A file that cannot be read is the rig's own error, reported when it is built.
    """
    if cfg.plant.params is None:
        return None
    try:
        data = tomllib.loads((base / cfg.plant.params).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return None
    rig = data.get("rig")
    value = rig.get("brake_field_current_a") if isinstance(rig, dict) else None
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    return float(value)


# Signals that end a run at once, through the safe state: a kill, a closed terminal (an
# SSH session dropped), a quit key. Their default would end the process without it.
_STOP_SIGNALS = {
    getattr(signal, name): name.lower()
    for name in ("SIGTERM", "SIGHUP", "SIGQUIT")
    if hasattr(signal, name)
}


RUN_OVER_MESSAGE = "the run is over and the rig is safe: finishing the recording and the summary"


@contextmanager
def operator_signals(seq: Sequencer, notify: Callable[[str], None]) -> Iterator[Callable[[], None]]:
    """Ctrl-C once: finish the engagement and stop; twice: stop now. SIGTERM, SIGHUP,
    SIGQUIT: stop now. Every one goes through the safe state.

    Yields run_over(): call it when the sequencer has returned. From then on the rig is
    safe, and a signal only says that the run is being finished (the recording's end record
    and summary, the result CSV, the devices closed, the caller's on_end summary), so that
    an impatient Ctrl-C cannot leave a completed run's file unfinished or change its exit
    code. SIGKILL still ends it; `harpoon-bench recover` then finishes the file.
    """
    presses = 0
    over = False

    def tell(message: str) -> None:
        # A handler must not end the run itself: a message to a closed pipe (a dropped
        # terminal, `| tee` killed) raises in the printer, and that exception would land
        # in the middle of whatever the loop, or the safe state, is doing.
        try:
            notify(message)
        except BaseException:
            pass

    def closing() -> bool:
        if over:
            tell(RUN_OVER_MESSAGE)
        return over

    def run_over() -> None:
        nonlocal over
        over = True

    def on_int(_sig: int, _frame: FrameType | None) -> None:
        nonlocal presses
        if closing():
            return
        presses += 1
        if seq.in_safe_state:
            seq.request_stop(
                RunState.aborted, "operator: Ctrl-C", immediate=True,
                exit_code=EXIT_ABORTED, action="ctrl-c",
            )  # fmt: skip
            tell("Ctrl-C: the safe state is running; it finishes first")
            return
        if presses == 1:
            seq.request_stop(
                RunState.aborted,
                "operator: Ctrl-C (stopped after the current engagement)",
                immediate=False,
                exit_code=EXIT_ABORTED,
                action="ctrl-c",
            )
            tell(
                "Ctrl-C: finishing the current engagement, then the safe state "
                "(Ctrl-C again to stop now)"
            )
        else:
            seq.request_stop(
                RunState.aborted,
                "operator: Ctrl-C twice (stopped at once)",
                immediate=True,
                exit_code=EXIT_ABORTED,
                action="ctrl-c twice",
            )
            tell("Ctrl-C again: stopping now (the safe state still runs)")

    def on_term(sig: int, _frame: FrameType | None) -> None:
        if closing():
            return
        name = _STOP_SIGNALS.get(sig, f"signal {sig}")
        seq.request_stop(
            RunState.aborted,
            f"{name.upper()}: stopped at once",
            immediate=True,
            exit_code=EXIT_ABORTED,
            action=name,
        )

    old = {signal.SIGINT: signal.signal(signal.SIGINT, on_int)}
    for sig in _STOP_SIGNALS:
        if signal.getsignal(sig) is signal.SIG_IGN:
            continue  # ignored by whoever started us (nohup for SIGHUP): kept so
        old[sig] = signal.signal(sig, on_term)
    try:
        yield run_over
    finally:
        for sig, handler in old.items():
            # In the program (bench.main sets HOLD_TO_EXIT), once the run is over the
            # process only exits: ignored at the OS level from here, with no gap, since
            # the interpreter's shutdown puts a Python handler back to the default (which
            # ends the process: exit -2 / 130, or 143 for SIGTERM) and SIG_IGN not.
            signal.signal(sig, signal.SIG_IGN if over and HOLD_TO_EXIT else handler)


# Set by the program's entry point (bench.main), never by library use or tests in-process:
# the process ends when the command returns, so operator_signals() need not put the old
# handlers back after a run, and ignores the signals instead.
HOLD_TO_EXIT = False


class _CsvRows:
    """Result rows appended to a CSV as they come (flushed: a crash keeps every row).

    A value the row does not hold (the brake setting of a sequence that states none) is
    left empty.
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        # "x": never over another run's rows (a run that took the name since the check).
        self._f = open(path, "x", newline="", encoding="utf-8")  # closed in close()
        self._w = csv.writer(self._f)
        self._w.writerow(CSV_FIELDS)
        self._f.flush()

    def add(self, row: ResultRow) -> None:
        v = row.values
        self._w.writerow(
            [f"{v[k]:.6g}" if k in v else "" for k in CSV_FIELDS[:-2]]
            + ["" if row.passed is None else ("yes" if row.passed else "no"), row.reason]
        )
        self._f.flush()

    def close(self) -> None:
        self._f.close()


def run_sequence(
    sequence: str | Path | None = None,
    rig: str | Path = "sim",
    *,
    out: str | Path | None = None,
    record: bool = True,
    resume: Path | None = None,
    realtime: bool = False,
    on_row: Callable[[ResultRow], None] | None = None,
    on_start: Callable[[Sequencer, list[Condition]], None] | None = None,
    on_tick: Callable[[Sequencer], None] | None = None,
    install_signals: bool = False,
    notify: Callable[[str], None] = lambda _msg: None,
    watchdog_s: float | None = None,
    view: bool | str | Path = False,
    on_end: Callable[[RunResult], None] | None = None,
) -> RunResult:
    """Run a sequence on a rig; every ending goes through the sequencer's safe state.

    on_end(result), if given, runs when all is closed, with the operator's signal handlers
    (install_signals) still in place: the CLI prints its summary there, so that no signal
    between the run's end and the summary can change the exit code.
    """
    if view is True:
        from recordings.rerun_export import display_problem

        if no_view := display_problem():
            # Refused before anything moves or is written, not after a 10 s wait for a
            # viewer that exits at once and a stream with nobody to send to.
            raise RunInputError(
                f"--view: {no_view}. Run without --view; the recording can be shown "
                "later with `harpoon-bench view RUN.mcap` where there is a display, or "
                "written as an .rrd here with `harpoon-bench view RUN.mcap --save RUN.rrd`"
            )
    try:
        seq = load(sequence)
    except SequenceFileError as exc:
        raise RunInputError(str(exc)) from None
    conditions = seq.conditions()
    resumed_from = ""
    if resume is not None:
        conditions, resumed_from = remaining_conditions(seq, resume)
    try:
        text, source = rigs.resolve(rig)
        cfg = rigs.parse(text, source)
    except rigs.RigFileError as exc:
        raise RunInputError(str(exc)) from None
    if realtime:
        cfg = cfg.model_copy(update={"rig": cfg.rig.model_copy(update={"pace": True})})
    base = Path(source).parent if not source.startswith("<") else Path.cwd()
    notes = brake_notes(conditions, cfg, base)
    for line in notes:
        notify(line)
    ramp_note = ramp_warning(conditions, cfg, seq.spec.steps.stop_ramp_timeout_s)
    if ramp_note:
        notify(ramp_note)
    if cfg.motor.backend != "hardware":
        # Compile the simulated plant now, not at its first use inside the control loop,
        # where the stall would trip the watchdog (a fresh install compiles for a minute).
        from sim.simulate import is_cached, warm_up

        if not is_cached():
            notify(
                "compiling the simulation kernel (first run after install only, up to a "
                "minute or two on a 2-core machine; later runs load it from the cache)"
            )
        warm_up()
    path: Path | None = None
    if record:
        path = Path(out) if out is not None else default_path(seq)
        if path.suffix != ".mcap":
            raise RunInputError(f"--out {path}: a recording ends in .mcap")
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a file where a folder should be, no permission, /proc
            where = f"--out {path}" if out is not None else f"recording {path}"
            raise RunInputError(
                f"{where}: cannot make its folder {path.parent}: {exc.strerror or exc}"
            ) from None
        for p in (path, path.with_suffix(".csv")):  # the result rows go beside it
            if p.exists():
                raise RunInputError(f"--out {path}: {p} exists already; a run never overwrites one")
    try:
        the_rig = rigs.build(cfg, source, base)
    except rigs.RigFileError as exc:
        raise RunInputError(str(exc)) from None
    cal_warning = the_rig.calibration_warning()  # older than [calibration] max_age_days
    if cal_warning:
        notify(f"warning: {cal_warning}")
    wd_warning = _watchdog_warning(the_rig, watchdog_s)
    if wd_warning:
        notify(f"warning: {wd_warning}")
    recorder: Recorder | None = None
    rows_csv: _CsvRows | None = None
    live = None
    handlers = ExitStack()
    finished: RunResult | None = None
    try:
        if view:
            from recordings.rerun_live import LiveView

            try:  # True: a spawned viewer; a path: an .rrd written as the run goes
                live = LiveView(save=None if view is True else Path(view))
            except RecordingError as exc:
                raise RunInputError(f"--view: {exc}") from None
        if path is not None:
            meta = _metadata(the_rig, seq, source, resumed_from)
            for attempt in range(5):
                try:  # both created exclusively: never over a run that raced for the name
                    rows_csv = _CsvRows(path.with_suffix(".csv"))
                    recorder = Recorder(path, meta).start()
                    break
                except (OSError, RecordingError) as exc:
                    if rows_csv is not None:
                        rows_csv.close()
                        rows_csv.path.unlink(missing_ok=True)
                        rows_csv = None
                    if (
                        out is None
                        and attempt < 4
                        and (path.exists() or isinstance(exc, FileExistsError))
                    ):
                        path = default_path(seq)  # the default name was taken meanwhile
                        continue
                    why = exc.strerror if isinstance(exc, OSError) and exc.strerror else exc
                    where = f"--out {path}" if out is not None else f"recording {path}"
                    raise RunInputError(f"{where}: cannot create the recording: {why}") from None
            assert recorder is not None
            recorder.attach("rig.toml", text.encode("utf-8"), "application/toml")
            recorder.attach("sequence.toml", seq.text.encode("utf-8"), "application/toml")
            cal = the_rig.torque_sensor.calibration
            to_json = getattr(cal, "to_json", None)
            if callable(to_json):
                recorder.attach("calibration.json", str(to_json()).encode(), "application/json")
            if cal_warning:
                t_ns = the_rig.clock.now_ns()
                recorder(Event(t_ns, EventKind.warning, "calibration age", detail=cal_warning))
            if wd_warning:
                t_ns = the_rig.clock.now_ns()
                recorder(Event(t_ns, EventKind.warning, "loop watchdog", detail=wd_warning))
            for line in notes:
                kind = EventKind.warning if line.startswith("warning") else EventKind.info
                recorder(Event(the_rig.clock.now_ns(), kind, "brake setting", detail=line))
            if ramp_note:
                t_ns = the_rig.clock.now_ns()
                recorder(Event(t_ns, EventKind.warning, "stop ramp", detail=ramp_note))

        shown = [on_row]  # the caller's display of the rows, until it fails

        def row_out(row: ResultRow) -> None:
            if rows_csv is not None:
                rows_csv.add(row)  # data: a failure here ends the run (through the safe state)
            show = shown[0]
            if show is not None:
                try:
                    show(row)
                except Exception as exc:
                    # A display is not data (the row is in the recording and the CSV): a
                    # terminal gone or a printer's bug must not end a run on the rig.
                    shown[0] = None
                    try:
                        notify(f"warning: result rows are no longer shown ({exc!r})")
                    except Exception:
                        pass

        listeners = [x for x in (recorder, live) if x is not None]

        def emit(sample: Sample) -> None:
            for listen in listeners:
                listen(sample)

        sq = Sequencer(
            the_rig,
            seq,
            conditions=conditions,
            emit=emit if len(listeners) > 1 else (listeners[0] if listeners else None),
            notify=notify,
            on_row=row_out,
            on_tick=on_tick,
            watchdog_s=watchdog_s,
        )
        if on_start is not None:
            on_start(sq, conditions)
        # The control loop and the recorder's thread share the GIL; handing it over every
        # 5 ms (Python's default) costs the loop more than the recorder's work itself.
        switch = sys.getswitchinterval()
        sys.setswitchinterval(_SWITCH_INTERVAL_S)
        # The operator's handlers stay until the files and devices are closed (the
        # finally below), so that no signal after the safe state can cut that short.
        run_over = handlers.enter_context(operator_signals(sq, notify)) if install_signals else None
        try:
            outcome = sq.run()
        finally:
            sys.setswitchinterval(switch)
        if run_over is not None:
            run_over()  # the rig is safe: a signal now waits for the files to be closed
        if recorder is not None:
            try:
                recorder.close(outcome.status)
            except RecordingError as exc:
                # The rig is safe by now; the file lost data (a full disk): the run ends in
                # error, with the sequencer's reason and the recording's problem both said.
                notify(f"error: {exc}")
                st = outcome.status
                why = (st.reason + "; " if st.reason else "") + f"recording failed: {exc}"
                outcome.status = RunStatus(st.state, why, st.t_ns)
                if outcome.exit_code in (EXIT_OK, EXIT_FAILED_CRITERIA):
                    outcome.exit_code = EXIT_ERROR
        finished = RunResult(outcome, path, rows_csv.path if rows_csv else None, conditions, seq)
    except BaseException:
        if recorder is not None and recorder.status is None:
            # Failed outside the sequencer's run (which ends in its safe state whatever
            # happens inside it): the file still says how it ended.
            try:
                recorder.close(RunStatus(RunState.crashed, "harpoon-bench run failed"))
            except RecordingError:
                pass  # the first failure is the one to report
        raise
    finally:
        with handlers:  # the operator's handlers, if any, go when all is closed
            try:
                if rows_csv is not None:
                    rows_csv.close()
                if live is not None and (lost := live.close()) is not None:
                    notify(f"warning: live view: the viewer did not take the last data ({lost})")
            finally:
                the_rig.close()  # whatever the CSV or the viewer did: the devices let go
            if finished is not None and on_end is not None:
                on_end(finished)  # the caller's summary, the operator's handlers still on
    assert finished is not None  # set at the end of the try, or it raised
    return finished


def _metadata(rig: rigs.Rig, seq: Sequence, rig_source: str, resumed_from: str) -> Metadata:
    hw = rig.hardware
    params = ""
    plant: dict[str, Any] = {}
    if hw is not None:
        from recordings.types import dumps_params

        params = dumps_params(hw.plant.params)
        plant = {
            "topology": hw.plant.topology,
            "synchronizer": hw.plant.synchronizer,
            "alignment": hw.plant.alignment,
        }
    extra = {
        "sequence_name": seq.name,
        "conditions": str(len(seq.conditions())),
        "backends": json.dumps(rig.backends),
        "plant": json.dumps(plant),
    }
    if resumed_from:
        extra["resumed_from"] = resumed_from
    return Metadata.for_this_process(
        rig_file=rig_source,
        sequence_file=seq.source,
        calibration=rig.torque_sensor.calibration.id,
        model_parameters=params,
        backend=",".join(sorted(set(rig.backends.values()))),
        seed=rig.config.rig.seed,
        t0_ns=rig.clock.now_ns(),
        channels={signal_topic(n, p): u for n, u, p in recorded_channels(hw is not None)},
        extra=extra,
    )
