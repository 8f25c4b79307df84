"""`harpoon-bench run`: a bench sequence on a rig, with a live result table and a recording."""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console, Group
from rich.live import Live
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from bench import rig as rigs
from bench.run import RunInputError, RunResult, run_sequence
from bench.sequence import SHIPPED as SHIPPED_SEQUENCES
from bench.sequencer import (
    EXIT_ABORTED,
    EXIT_BAD_INPUT,
    EXIT_ERROR,
    EXIT_FAILED_CRITERIA,
    EXIT_FAULT,
    EXIT_OK,
    EXIT_TRIPPED,
    Sequencer,
)
from bench.term import ResultConsole, error_text
from recordings import ResultRow, RunState

EXIT_CODES = f"""Exit codes: {EXIT_OK} completed, every engagement passed; {EXIT_FAILED_CRITERIA}
completed, some engagement failed its criteria; {EXIT_BAD_INPUT} bad input (sequence, rig or
resume file); {EXIT_TRIPPED} a limit trip (or a step that could not complete); {EXIT_ABORTED}
stopped by the operator (Ctrl-C, SIGTERM); {EXIT_FAULT} a device fault, stale telemetry or
the watchdog; {EXIT_ERROR} an internal error. Every one of them ends in the safe state."""


def _table() -> Table:
    t = Table(title="engagements", expand=False)
    for col, just in (
        ("#", "right"),
        ("motor", "right"),
        ("dspeed set", "right"),
        ("at fire", "right"),
        ("torque peak", "right"),
        ("engaging time", "right"),
        ("valve", "right"),
        ("result", "left"),
    ):
        t.add_column(col, justify=just)  # type: ignore[arg-type]
    return t


def _f(v: float, fmt: str, unit: str) -> str:
    return "-" if not math.isfinite(v) else f"{v:{fmt}} {unit}"


def _cells(row: ResultRow) -> list[str]:
    """A result row as the table's cells (rich markup)."""
    v = row.values
    verdict = "[green]pass[/]" if row.passed else f"[red]FAIL[/] {escape(row.reason)}"
    return [
        f"{int(v['condition'])}",
        _f(v["motor_rpm"], ".0f", "rpm"),
        _f(v["dspeed_rpm"], "+.1f", "rpm"),
        _f(v["dspeed_at_fire_rpm"], "+.1f", "rpm"),
        _f(v["torque_peak_nm"], ".2f", "Nm"),
        _f(v["engaging_time_s"] * 1e3, ".0f", "ms"),
        _f(v["valve_response_s"] * 1e3, ".0f", "ms"),
        verdict,
    ]


def _add(table: Table, row: ResultRow) -> None:
    table.add_row(*_cells(row))


def _line(row: ResultRow, done: int, total: int, wall_s: float) -> str:
    """A result row as one log line, with the progress and the ETA (not on a terminal)."""
    c = _cells(row)
    eta = wall_s / done * (total - done) if done else math.nan
    when = f", about {eta:.0f} s to go" if math.isfinite(eta) and done < total else ""
    return (
        f"engagement #{c[0]} ({done} of {total}{when}): motor {c[1]}, dspeed set {c[2]}, "
        f"at fire {c[3]}, torque peak {c[4]}, engaging time {c[5]}, valve {c[6]}: {c[7]}"
    )


def register(app: typer.Typer) -> None:
    """Add `run` to the app."""

    @app.command("run", epilog=EXIT_CODES)
    def run_cmd(
        sequence: Annotated[
            str | None,
            typer.Argument(
                help="Sequence file (TOML, docs/sequences.md) or a shipped name "
                f"({', '.join(SHIPPED_SEQUENCES)}) \\[default: thesis-rig, the thesis's rig "
                "study: 500 rpm with 10-55 rpm, 200 and 300 rpm with 35 rpm].",
                show_default=False,
            ),
        ] = None,
        rig: Annotated[
            str,
            typer.Option(
                "--rig",
                help="Rig file (TOML, docs/rig-files.md) or a shipped rig: sim (every device "
                "simulated on the plant) or emulated (the real drivers against protocol "
                "emulators).",
            ),
        ] = "sim",
        out: Annotated[
            Path | None,
            typer.Option(
                "--out",
                help="Recording to write (.mcap); the result CSV goes beside it "
                "\\[default: ./runs/<date>-<time>-<sequence>.mcap].",
                show_default=False,
            ),
        ] = None,
        resume: Annotated[
            Path | None,
            typer.Option(
                "--resume",
                help="Continue an aborted or crashed run's sweep at its first unfinished "
                "condition, in a new recording that names the old one.",
            ),
        ] = None,
        dry_run: Annotated[
            bool,
            typer.Option(
                "--dry-run",
                help="Run the whole sequence on the simulated rig only, without a recording: "
                "check every limit and print the duration to expect on the real rig.",
            ),
        ] = False,
        realtime: Annotated[
            bool,
            typer.Option(
                "--realtime",
                help="Pace the simulated rig to the wall clock and report deadline misses.",
            ),
        ] = False,
        view: Annotated[
            bool,
            typer.Option(
                "--view",
                help='Stream the run live to a spawned Rerun viewer (pip install ".\\[viewer]").',
            ),
        ] = False,
    ) -> None:
        """Run a bench sequence of synchronizer engagements and record it.

        Each condition of the sweep: spin up (engaged), wait for stable speed, release, set
        the speed difference against the output side, arm, fire the valve, detect the
        engagement (speed difference collapsed, torque peak, valve state), hold, cool down.
        Result rows print as they come and go into the recording and a CSV beside it.
        Ctrl-C once finishes the current engagement and stops; twice stops at once.
        """
        console = ResultConsole(stderr=True)  # a closed stderr must not end the run
        out_console = ResultConsole()
        table = _table()
        progress = Progress(
            TextColumn("conditions"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("bench {task.fields[bench]:.1f} s"),
            TimeRemainingColumn(),
            console=console,
        )
        task = progress.add_task("run", total=None, bench=0.0)
        live = Live(Group(table, progress), console=console, refresh_per_second=8, transient=True)

        # Not a terminal (a log file, a pipe): no live table, which would show only at
        # the end, but one line per row as it comes, so a log shows how far a run got.
        interactive = console.is_terminal
        t_start = [0.0]  # wall time when the run started

        def on_start(_seq: Sequencer, conds: list[object]) -> None:
            progress.update(task, total=len(conds))
            t_start[0] = time.monotonic()
            if interactive:
                live.start()
            else:
                console.print(f"{len(conds)} conditions", soft_wrap=True)

        def on_row(row: ResultRow) -> None:
            _add(table, row)
            progress.advance(task)
            if not interactive:
                done, total = len(table.rows), int(progress.tasks[0].total or 0)
                wall = time.monotonic() - t_start[0]
                console.print(_line(row, done, total, wall), soft_wrap=True)

        def on_tick(seq: Sequencer) -> None:
            if seq.clock.now_ns() % 100_000_000 == 0:
                progress.update(task, bench=seq.clock.now_ns() / 1e9)

        rig_name = "sim" if dry_run else rig
        if dry_run:
            problem = _dry_run_problem(rig, out, view)
            if problem:
                console.print(error_text(problem))
                raise typer.Exit(EXIT_BAD_INPUT)
            if rig != "sim":
                console.print(f"dry run: on the simulated rig instead of {rig} (its file checked)")

        def on_end(result: RunResult) -> None:
            # Inside the run's signal handling: no signal from the run's end to here can
            # change the exit code. A closed stdout (`| head`) ends the output, not the
            # exit code either (ResultConsole).
            live.stop()  # the live table gives way to the summary
            _summary(out_console, console, table, result, dry_run, realtime)

        try:
            result = run_sequence(
                sequence,
                rig_name,
                out=out,
                record=not dry_run,
                resume=resume,
                realtime=realtime,
                on_row=on_row,
                on_start=on_start,  # type: ignore[arg-type]
                on_tick=on_tick,
                install_signals=True,
                view=view,
                notify=lambda m: console.print(f"[yellow]{m}[/]", soft_wrap=True),
                on_end=on_end,
            )
        except RunInputError as exc:
            live.stop()
            console.print(error_text(exc))
            raise typer.Exit(EXIT_BAD_INPUT) from None
        finally:
            live.stop()
        raise typer.Exit(result.outcome.exit_code)


def _dry_run_problem(rig: str, out: Path | None, view: bool) -> str:
    """Why a dry run cannot go as asked ("" if it can): it writes nothing, shows nothing,
    and still checks the rig file it stands in for."""
    if out is not None:
        return f"--out {out}: a dry run writes no recording; drop --out or --dry-run"
    if view:
        return "--view: a dry run shows nothing live; drop --view or --dry-run"
    try:
        rigs.parse(*rigs.resolve(rig))
    except rigs.RigFileError as exc:
        return str(exc)
    return ""


def _summary(
    out: Console, err: Console, table: Table, r: RunResult, dry_run: bool, realtime: bool
) -> None:
    o = r.outcome
    out.print(table)
    passed = sum(1 for row in o.rows if row.passed)
    state = o.status.state.value
    colour = "green" if o.exit_code == EXIT_OK else ("yellow" if o.exit_code == 1 else "red")
    out.print(
        f"[{colour}]{state}[/]: {len(o.rows)} of {len(r.conditions)} engagements, "
        f"{passed} passed" + (f" - {o.status.reason}" if o.status.reason else "")
    )
    out.print(
        f"bench time {o.bench_s:.2f} s in {o.wall_s:.2f} s wall "
        f"({o.bench_s / o.wall_s:.1f}x real time)"
        + (f", {o.deadline_misses} deadline misses" if realtime else "")
        + f"; longest loop stall {o.longest_stall_s:.2f} s (watchdog {o.watchdog_s:g} s)"
    )
    safe = o.safe
    if safe.entered_ns >= 0:
        out.print(
            f"safe state: entered {(safe.entered_ns - safe.started_ns) / 1e6:.0f} ms after the "
            f"stop, motor disabled after {(safe.complete_ns - safe.started_ns) / 1e6:.0f} ms"
        )
    for p in safe.problems:
        err.print(f"[red]{p}[/]")
    if dry_run:
        limits = Table(title="limits: the largest value the dry run reached")
        for col in ("quantity", "largest", "warning", "alarm", "trip", "margin to trip"):
            limits.add_column(col, justify="right" if col != "quantity" else "left")
        spec = r.sequence.spec.limits
        for name, worst in o.worst.items():
            lim = getattr(spec, name)
            lv = [lim.warning, lim.alarm, lim.trip]
            seen = math.isfinite(worst)  # NaN: never measured (no engagement got that far)
            margin = (
                "-" if lim.trip is None or not seen else f"{100 * (1 - worst / lim.trip):.0f} %"
            )
            limits.add_row(
                name,
                f"{worst:.4g}" if seen else "-",
                *["-" if x is None else f"{x:g}" for x in lv],
                margin,
            )
        out.print(limits)
        if o.status.state is RunState.completed:
            out.print(f"dry run: expect about {o.bench_s:.0f} s on the real rig for this sequence")
        else:
            out.print(
                f"dry run: ended {o.status.state.value} after {o.bench_s:.1f} s of bench time, "
                f"{len(o.rows)} of {len(r.conditions)} engagements: fix that before the real "
                "rig; the duration to expect is not known",
                markup=False,
            )
    if r.recording is not None:
        out.print(f"recording: {r.recording}")
        out.print(f"results:   {r.csv}")
