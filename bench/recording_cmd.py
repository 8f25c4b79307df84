"""Commands on recordings: info, view, replay, recover, export.

Exit codes (docs/recording-format.md): 0 the file read whole; 2 a file that cannot be read
(not MCAP, another schema, empty, missing, truncated inside its header) or a partial
result: an unfinished file, or one with problems (a missing or empty channel, a damaged
chunk), which is shown, labelled partial, with its problems. ``recover`` exits 0 once it
has written a finished copy.
"""

from __future__ import annotations

import importlib.util
import json
import math
from enum import StrEnum
from pathlib import Path
from typing import Annotated, NoReturn

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from bench.term import ResultConsole, echo, error_text, output_problem
from recordings import Recording, RecordingError, read, recover
from recordings.recover import default_output

console = Console(stderr=True, soft_wrap=True)
RunArg = Annotated[Path, typer.Argument(help="The recording (.mcap).", show_default=False)]


class ExportFormat(StrEnum):
    """File format of `export`."""

    csv = "csv"
    parquet = "parquet"


def _fail(msg: str) -> NoReturn:
    console.print(error_text(msg), highlight=False)
    raise typer.Exit(2)


def _load(path: Path) -> Recording:
    try:
        rec = read(path)
    except RecordingError as exc:
        _fail(str(exc))
    _warn_unfinished(rec)
    return rec


def _warn_unfinished(rec: Recording) -> None:
    if not rec.finished:
        console.print(
            f"[yellow]warning:[/] {rec.path} was not finished; showing what it holds "
            f"(`harpoon-bench recover {rec.path}` writes a finished copy)",
            highlight=False,
        )


def _exit_if_partial(rec: Recording, *, listed: bool = False) -> None:
    """Exit 2 after the output of a partial recording, with its problems (unless listed)."""
    if not rec.partial:
        return
    if not listed:
        for p in rec.problems:
            console.print(f"[yellow]problem:[/] {p}", highlight=False)
    n = len(rec.problems)
    what = "is unfinished" if not rec.finished else f"has {n} problem{'s' * (n != 1)}"
    console.print(
        f"[yellow]partial result:[/] {rec.path} {what}; what was shown is what could be "
        "read (exit code 2)",
        highlight=False,
    )
    raise typer.Exit(2)


def info_cmd(
    run: RunArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print as one JSON object.")] = False,
) -> None:
    """Show a recording's status, provenance, channels, events, results and problems."""
    rec = _load(run)
    if as_json:
        echo(json.dumps(rec.summary(), indent=2))
        _exit_if_partial(rec)
        return
    out = ResultConsole()
    out.print(_status_line(rec), highlight=False)
    meta = Table(title="provenance", show_header=False)
    for k, v in rec.metadata.to_json().items():
        if k == "model_parameters" and v:
            v = f"{len(v)} characters of JSON"
        elif k == "channels" and v:
            v = f"{len(v)} declared"
        if v not in ("", None, {}):
            meta.add_row(k, str(v))
    out.print(meta)
    ch = Table(title="channels")
    for col in ("topic", "unit", "samples", "rate", "from", "to"):
        ch.add_column(col, justify="left" if col in ("topic", "unit") else "right")
    for c in rec.channels():
        n = len(c)
        span = (c.t_ns[-1] - c.t_ns[0]) / 1e9 if n > 1 else 0.0
        rate = f"{(n - 1) / span:.6g} Hz" if span > 0 else "-"
        t0 = f"{c.t_ns[0] / 1e9:.3f} s" if n else "-"
        t1 = f"{c.t_ns[-1] / 1e9:.3f} s" if n else "-"
        ch.add_row(c.topic, c.unit, str(n), rate, t0, t1)
    out.print(ch)
    kinds: dict[str, int] = {}
    for e in rec.events:
        kinds[e.kind.value] = kinds.get(e.kind.value, 0) + 1
    out.print(
        f"events: {len(rec.events)}"
        + (" (" + ", ".join(f"{k} {n}" for k, n in sorted(kinds.items())) + ")" if kinds else "")
    )
    out.print(f"results: {len(rec.results)} engagements")
    if rec.attachments:
        out.print("attachments: " + ", ".join(sorted(rec.attachments)))
    for p in rec.problems:
        out.print(f"[yellow]problem:[/] {p}", highlight=False, soft_wrap=True)
    _exit_if_partial(rec, listed=True)


def _status_line(rec: Recording) -> str:
    s = rec.status
    text = f"status: [bold]{s.state.value}[/]" + (f" ({s.reason})" if s.reason else "")
    state = "finished" if rec.finished else "UNFINISHED"
    text += f"; {rec.duration_s:.3f} s recorded; file {state}"
    if rec.partial:
        n = len(rec.problems)
        text += f"; PARTIAL ({n} problem{'s' * (n != 1)}, listed below)"
    return text


def replay_cmd(
    run: RunArg,
    as_json: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
    rerun: Annotated[
        bool, typer.Option("--rerun", help="Show the recording in a spawned Rerun viewer.")
    ] = False,
    redetect_: Annotated[
        bool,
        typer.Option(
            "--redetect",
            help="Serve the recording back through the driver interfaces and run the "
            "sequencer's engagement detection on it again; print recorded against re-detected.",
        ),
    ] = False,
) -> None:
    """Print a summary of a run: conditions, status, result table (or show it in Rerun)."""
    rec = _load(run)
    if redetect_:
        _print_redetect(rec, as_json=as_json)
    elif as_json:
        echo(json.dumps(rec.summary(), indent=2))
    else:
        _print_replay(rec)
    if rerun and not redetect_:
        _view(rec, None)
    _exit_if_partial(rec)


def _print_redetect(rec: Recording, *, as_json: bool = False) -> None:
    from bench.redetect import redetect

    try:
        found = redetect(rec)
    except RecordingError as exc:
        _fail(str(exc))
    if as_json:

        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None

        echo(
            json.dumps(
                {
                    "path": str(rec.path),
                    "engagements": [
                        {
                            "condition": r.condition if r.condition >= 0 else None,
                            "recorded_torque_peak_nm": num(r.recorded_peak_nm),
                            "torque_peak_nm": num(r.detection.torque_peak_nm),
                            "recorded_engaging_time_s": num(r.recorded_time_s),
                            "engaging_time_s": num(r.detection.engaging_time_s),
                        }
                        for r in found
                    ],
                },
                indent=2,
            )
        )
        return
    t = Table(title=f"{rec.path}: engagement detection re-run on the replayed devices")
    for col in ("condition", "peak recorded", "peak again", "t_eng recorded", "t_eng again"):
        t.add_column(col, justify="right")
    unmatched = 0
    for r in found:
        d = r.detection
        unmatched += r.condition < 0
        t.add_row(
            str(r.condition) if r.condition >= 0 else "-",
            _num_unit(r.recorded_peak_nm, ".3f", "Nm"),
            _num_unit(d.torque_peak_nm, ".3f", "Nm"),
            _num_unit(r.recorded_time_s * 1e3, ".0f", "ms"),
            _num_unit(d.engaging_time_s * 1e3, ".0f", "ms"),
        )
    out = ResultConsole()
    out.print(t)
    if unmatched:
        out.print(
            f"warning: {unmatched} of {len(found)} engagements have no recorded result row "
            "(the recording holds none after their fire command)",
            highlight=False,
            markup=False,
        )


def _num_unit(v: float, fmt: str, unit: str) -> str:
    return f"{v:{fmt}} {unit}" if math.isfinite(v) else "-"


def _print_replay(rec: Recording) -> None:
    out = ResultConsole()
    m = rec.metadata
    out.print(_status_line(rec), highlight=False)
    cond = [("backend", m.backend), ("seed", m.seed), ("rig", m.rig_file)]
    cond += [("sequence", m.sequence_file), ("calibration", m.calibration)]
    out.print("conditions: " + ", ".join(f"{k} {v}" for k, v in cond if v not in ("", None)))
    counts = ", ".join(f"{c.topic} {len(c)}" for c in rec.channels())
    out.print(f"samples: {counts or 'none'}")
    if not rec.results:
        out.print("results: none")
        return
    names = sorted({k for r in rec.results for k in r.values})
    units = {k: u for r in rec.results for k, u in r.units.items() if u}
    table = Table(title="engagements")
    table.add_column("#", justify="right", no_wrap=True)
    for n in names:
        head = f"{n}\n{escape(f'[{units[n]}]')}" if n in units else n
        table.add_column(head, justify="right", no_wrap=True)
    table.add_column("verdict", no_wrap=True)
    for r in rec.results:
        cells = [_num(r.values.get(n)) for n in names]
        verdict = {None: "-", True: "pass", False: f"[red]fail[/] {escape(r.reason)}"}[r.passed]
        table.add_row(str(r.engagement), *cells, verdict)
    out.print_whole(table)  # never a number cut to fit a narrow terminal or a pipe


def _num(v: float | None) -> str:
    return "-" if v is None or not math.isfinite(v) else f"{v:.6g}"


def view_cmd(
    run: RunArg,
    save: Annotated[
        Path | None,
        typer.Option("--save", help="Write the .rrd here and open no viewer (headless)."),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Let --save replace an existing file.")
    ] = False,
) -> None:
    """Convert a recording to Rerun (.rrd with a layout) and open the viewer.

    Without --save the .rrd goes beside the recording (RUN.rrd), made anew each time.
    """
    if save is not None and (problem := output_problem("--save", save, (".rrd",), force=force)):
        _fail(problem)
    _view(run, save)


def _view(rec: Recording | Path, save: Path | None) -> None:
    """Write the .rrd (straight from the file for a path, read and written at once) and
    open the viewer unless ``save`` names the file."""
    from recordings import rerun_export

    src = rec if isinstance(rec, Path) else rec.path
    target = save if save is not None else src.with_suffix(".rrd")
    if target.resolve() == src.resolve():
        _fail(f"{src}: the .rrd would overwrite the recording itself; give --save FILE.rrd")
    try:
        if isinstance(rec, Path):
            loaded, rows = rerun_export.convert(rec, target)
            _warn_unfinished(loaded)
        else:
            loaded, rows = rec, rerun_export.export_rrd(rec, target)
        partial = " of a PARTIAL recording" if loaded.partial else ""
        console.print(
            f"{target} written ({sum(rows.values())} rows in {len(rows)} entities{partial})"
        )
        if save is None:
            if no_view := rerun_export.display_problem():
                # The .rrd is the product; a viewer that would exit at once is not started.
                console.print(
                    f"[yellow]not opening the Rerun viewer: {no_view}; open {target} where "
                    "there is one (rerun FILE.rrd), or use --save to say where it goes[/]",
                    soft_wrap=True,
                )
            else:
                rerun_export.spawn_viewer(target)
    except RecordingError as exc:
        _fail(str(exc))
    except OSError as exc:
        what = "write" if exc.filename is None or Path(exc.filename) == target else "read"
        _fail(f"cannot {what} {exc.filename or target}: {exc.strerror or exc}")
    if isinstance(rec, Path):
        _exit_if_partial(loaded)


def recover_cmd(
    run: RunArg,
    out: Annotated[
        Path | None,
        typer.Option("-o", "--out", help="Output file \\[default: RUN.recovered.mcap]."),
    ] = None,
    force: Annotated[
        bool, typer.Option("--force", help="Replace the output if it exists.")
    ] = False,
) -> None:
    """Rewrite an unfinished recording (writer killed) into a finished one, status crashed."""
    try:
        dst = recover(run, out, force=force)
        rec = read(dst)
    except RecordingError as exc:
        _fail(str(exc))
    except OSError as exc:
        _fail(f"cannot write {out or default_output(run)}: {exc.strerror}")
    console.print(f"{dst} written: status {rec.status.state.value} ({rec.status.reason})")
    # Finished now, but what the crash left may lack the run record, the events or the
    # results: said, exit 2, as replay of the copy would say.
    _exit_if_partial(rec)


PARQUET_NEEDS_PYARROW = (
    'Parquet export needs pyarrow: pip install pyarrow (or "harpoon-bench[viewer]")'
)


def export_cmd(
    run: RunArg,
    out_dir: Annotated[Path, typer.Argument(help="Folder for one file per channel.")],
    fmt: Annotated[ExportFormat, typer.Option("--format", help="csv or parquet.")] = (
        ExportFormat.csv
    ),
    force: Annotated[
        bool,
        typer.Option("--force", help="Export into a folder that is not empty (files replaced)."),
    ] = False,
) -> None:
    """Write each channel to a file of its own (t_ns and value columns), plus events and results.

    The folder must be new or empty: an export never mixes with another one's files
    unless --force, which replaces the files of the same names and lists the others.
    """
    if out_dir.exists() and not out_dir.is_dir():
        _fail(f"{out_dir}: not a folder")
    if fmt is ExportFormat.parquet and importlib.util.find_spec("pyarrow") is None:
        _fail(PARQUET_NEEDS_PYARROW)  # before the folder is made: nothing left behind
    before = sorted(p.name for p in out_dir.iterdir()) if out_dir.is_dir() else []
    if before and not force:
        _fail(f"{out_dir}: not empty ({len(before)} files); export into a new folder, or --force")
    rec = _load(run)
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        written = _export(rec, out_dir, fmt)
    except OSError as exc:
        _fail(f"cannot write in {out_dir}: {exc.strerror}")
    console.print(
        f"{len(written)} files written to {out_dir}" + (" (PARTIAL)" if rec.partial else "")
    )
    others = [n for n in before if n not in written]
    if others:
        shown = ", ".join(others[:5]) + (", ..." if len(others) > 5 else "")
        console.print(
            f"warning: {out_dir} also holds {len(others)} files not from this export: {shown}",
            markup=False,
        )
    _exit_if_partial(rec)


def _export(rec: Recording, out_dir: Path, fmt: ExportFormat) -> list[str]:
    """Write the files; return their names."""
    tables: dict[str, dict[str, list[object] | np.ndarray]] = {}
    for c in rec.channels():
        name = ("plant." if c.plant else "") + c.channel.replace("/", ".")
        tables[name] = {"t_ns": c.t_ns, f"{c.channel} [{c.unit}]": c.values}
    tables["events"] = {
        "t_ns": [e.t_ns for e in rec.events],
        "kind": [e.kind.value for e in rec.events],
        "name": [e.name for e in rec.events],
        "value": [e.value for e in rec.events],
        "number": [e.number for e in rec.events],
        "detail": [e.detail for e in rec.events],
    }
    names = sorted({k for r in rec.results for k in r.values})
    res: dict[str, list[object] | np.ndarray] = {
        "engagement": [r.engagement for r in rec.results],
        "t_ns": [r.t_ns for r in rec.results],
    }
    units = {k: u for r in rec.results for k, u in r.units.items() if u}
    for k in names:
        res[f"{k} [{units[k]}]" if k in units else k] = [
            r.values.get(k, math.nan) for r in rec.results
        ]
    res["passed"] = [r.passed for r in rec.results]
    res["reason"] = [r.reason for r in rec.results]
    tables["results"] = res
    names_out = [f"{name}.{fmt.value}" for name in tables]
    if fmt is ExportFormat.parquet:
        try:
            import pyarrow as pa
            import pyarrow.parquet as pq
        except ImportError:
            _fail(PARQUET_NEEDS_PYARROW)
        for name, cols in tables.items():
            pq.write_table(pa.table(cols), out_dir / f"{name}.parquet")
        return names_out
    import csv

    # The verdict as the run's own CSV writes it: yes, no, or empty without criteria.
    res["passed"] = [{None: "", True: "yes", False: "no"}[r.passed] for r in rec.results]
    for name, cols in tables.items():
        with open(out_dir / f"{name}.csv", "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols.keys())
            # repr keeps every float bit for bit
            w.writerows(zip(*(np.asarray(v).tolist() for v in cols.values()), strict=True))
    return names_out


def register(app: typer.Typer) -> None:
    """Add the recording commands to the harpoon-bench app."""
    app.command("info")(info_cmd)
    app.command("view")(view_cmd)
    app.command("replay")(replay_cmd)
    app.command("recover")(recover_cmd)
    app.command("export")(export_cmd)
