"""`harpoon-bench sweep`: a parameter study on local cores or a Dask cluster."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)
from rich.table import Table

from bench.study import SHIPPED, StudyFileError, load
from bench.sweep import (
    RESULTS,
    EngineError,
    SweepError,
    SweepResult,
    default_out,
    run_sweep,
    sweep_points,
)
from bench.term import ResultConsole, error_text

EXIT_OK, EXIT_BAD_INPUT, EXIT_ENGINE, EXIT_INTERRUPTED = 0, 2, 3, 130
EPILOG = f"""Exit codes: {EXIT_OK} every point has its row (points whose simulation failed
or whose worker crashed have status 'error' and the reason); {EXIT_BAD_INPUT} bad input
(study file, output folder, resume mismatch, a missing extra); {EXIT_ENGINE} the workers
failed (--resume continues); {EXIT_INTERRUPTED} interrupted (--resume continues)."""

console = Console(stderr=True, soft_wrap=True)


def _fail(msg: str) -> None:
    console.print(error_text(msg))
    raise typer.Exit(EXIT_BAD_INPUT)


def _print_sensitivity(path: Path) -> None:
    table = Table(title="Sobol indices (95 % confidence half-widths)")
    for col in ("metric", "factor", "S1", "ST"):
        table.add_column(col, justify="left" if col in ("metric", "factor") else "right")
    with path.open(newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            if r["missing_points"] != "0":
                table.add_row(r["metric"], r["factor"], f"{r['missing_points']} points missing", "")
                continue
            s1 = f"{float(r['S1']):.3f} ± {float(r['S1_conf']):.3f}"
            st = f"{float(r['ST']):.3f} ± {float(r['ST_conf']):.3f}"
            table.add_row(r["metric"], r["factor"], s1, st)
    ResultConsole().print(table)


def _report(res: SweepResult) -> None:
    tasks = f", {res.tasks} tasks of up to {res.batch_max} points" if res.batch_max > 1 else ""
    console.print(
        f"{res.ran} points run ({res.engine}{tasks}) in {res.elapsed_s:.1f} s "
        f"(start-up {res.startup_s:.1f} s)"
        + (f", {res.skipped} already done" if res.skipped else "")
        + f"; {res.total} in the table: {res.results}"
    )
    if res.not_engaged:
        console.print(f"[yellow]{res.not_engaged} points did not engage[/] (status, reason)")
    if res.errors:
        console.print(f"[yellow]{res.errors} points failed[/] (status 'error', reason)")
    if res.plots:
        console.print(f"plots: {res.plots[0].parent}/ ({len(res.plots)} PNGs)")
    if res.sensitivity is not None:
        _print_sensitivity(res.sensitivity)
        console.print(f"indices: {res.sensitivity}")


def register(app: typer.Typer) -> None:
    """Add `sweep` to the app."""

    @app.command("sweep", epilog=EPILOG)
    def sweep_cmd(
        study: Annotated[
            str,
            typer.Argument(
                help="Study file (TOML, docs/studies.md) or a shipped study: " + ", ".join(SHIPPED),
                show_default=False,
                metavar="STUDY",
            ),
        ],
        out: Annotated[
            Path | None,
            # "\\[": a literal bracket; rich reads "[default: ...]" as markup and drops it.
            typer.Option("--out", help="Output folder \\[default: ./sweeps/<study name>/]."),
        ] = None,
        workers: Annotated[
            int | None,
            typer.Option(
                "--workers",
                min=1,
                help="Worker processes (local pool, or the LocalCluster with --dask) "
                "\\[default: all local cores]. 1 runs the points in this process.",
            ),
        ] = None,
        dask: Annotated[
            bool,
            typer.Option("--dask", help="Run on a Dask LocalCluster of --workers processes."),
        ] = False,
        scheduler: Annotated[
            str | None,
            typer.Option(
                "--scheduler",
                help="Run on the Dask cluster of this scheduler (e.g. tcp://10.0.0.5:8786).",
            ),
        ] = None,
        batch: Annotated[
            int | None,
            typer.Option(
                "--batch",
                min=1,
                help="Points per task on the local pool or Dask \\[default: as many as take "
                "about 0.25 s, from the work measured per point; fewer near the end].",
                show_default=False,
            ),
        ] = None,
        resume: Annotated[
            bool, typer.Option("--resume", help="Skip the points already in the output table.")
        ] = False,
        yes: Annotated[
            bool, typer.Option("--yes", help="Run a grid of more than a million points.")
        ] = False,
        sensitivity: Annotated[
            bool,
            typer.Option(
                "--sensitivity",
                help="Sobol indices (first-order and total, with confidence intervals) of each "
                "metric over the factors, on a Saltelli sample (SALib; every factor a range, "
                "sampling.points the base sample N, a power of 2).",
            ),
        ] = False,
        plots: Annotated[
            bool, typer.Option("--plots/--no-plots", help="Draw each metric against each factor.")
        ] = True,
        dry_run: Annotated[
            bool, typer.Option("--dry-run", help="Check the study, print its size, run nothing.")
        ] = False,
    ) -> None:
        """Run a parameter study: every point simulated, one result row per point.

        The results table (results.csv: point index, factors, metrics, seed, status,
        reason) is written as points finish, so a killed sweep keeps what it did; at the
        end it is sorted by point index, plots go to plots/ and, with --sensitivity, the
        Sobol indices to sensitivity.csv.
        """
        if dask and scheduler is not None:
            _fail("--dask starts a local cluster, --scheduler uses a running one: pick one")
        try:
            st = load(study, allow_large=yes)
            points = sweep_points(st, sensitivity) if (dry_run or sensitivity) else None
        except (StudyFileError, SweepError, RuntimeError) as exc:
            _fail(str(exc))
            return
        if dry_run:
            n = len(points or [])
            where = out or default_out(st)
            console.print(
                f"{st.name}: {n} points over {', '.join(st.factor_names)}; "
                f"metrics {', '.join(st.spec.outputs.metrics)}; out {where}"
            )
            if (where / RESULTS).exists() and not resume:
                console.print(
                    f"[yellow]note:[/] {where / RESULTS} exists: the run needs --resume (to "
                    "continue that sweep) or another --out",
                    highlight=False,
                )
            return
        with Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("errors {task.fields[errors]}"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=console,
            transient=True,
        ) as bar:
            task = bar.add_task("starting workers", total=None, errors=0)

            def started(total: int, todo: int, engine: str) -> None:
                bar.update(task, total=todo, description=f"{st.name} ({engine})")

            def progressed(done: int, todo: int, errors: int) -> None:
                bar.update(task, completed=done, errors=errors)

            try:
                res = run_sweep(
                    st,
                    out=out,
                    workers=workers,
                    scheduler=scheduler,
                    dask=dask,
                    resume=resume,
                    sensitivity=sensitivity,
                    plots=plots,
                    on_progress=progressed,
                    on_start=started,
                    batch=batch,
                )
            except EngineError as exc:
                bar.stop()
                console.print(error_text(str(exc)))
                console.print("the points done are in the table; run again with --resume")
                raise typer.Exit(EXIT_ENGINE) from None
            except (StudyFileError, SweepError, RuntimeError) as exc:
                bar.stop()
                _fail(str(exc))
                return
            except KeyboardInterrupt:
                bar.stop()
                console.print(
                    "[yellow]interrupted[/]: the points done are in the table; "
                    "run again with --resume to continue"
                )
                raise typer.Exit(EXIT_INTERRUPTED) from None
        _report(res)
