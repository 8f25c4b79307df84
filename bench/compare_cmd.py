"""`harpoon-bench compare`: a recording against the model or another recording; fits."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from bench.compare import (
    CompareError,
    Comparison,
    Tolerances,
    compare_model,
    compare_recordings,
    compare_saved,
    fit,
    load,
    parse_bounds,
)
from bench.term import ResultConsole, echo, error_text, output_problem
from sim import ParameterError, SimulationError, load_params


def _f(v: float, fmt: str) -> str:
    return "-" if not math.isfinite(v) else format(v, fmt)


def _table(c: Comparison, title: str) -> Table:
    t = Table(title=title)
    cols = ("#", "dspeed", "peak test", "peak ref", "peak err", "peak err %", "t_eng test",
            "t_eng ref", "t err", "NRMSE", "fit", "lag", "peak lag", "result")  # fmt: skip
    for col in cols:
        t.add_column(col, justify="left" if col == "result" else "right")
    for m in c.engagements:
        t.add_row(
            str(m.condition),
            _f(m.dspeed_at_fire_rpm, "+.1f") + " rpm",
            _f(m.test_peak_nm, ".2f") + " Nm",
            _f(m.model_peak_nm, ".2f") + " Nm",
            _f(m.peak_err_nm, "+.2f") + " Nm",
            _f(m.peak_err_pct, "+.1f") + " %",
            _f(m.test_time_s * 1e3, ".1f") + " ms",
            _f(m.model_time_s * 1e3, ".1f") + " ms",
            _f(m.time_err_ms, "+.1f") + " ms",
            _f(m.nrmse, ".3f"),
            _f(m.fit_pct, ".1f") + " %",
            _f(m.lag_ms, "+.1f") + " ms",
            _f(m.peak_lag_ms, "+.1f") + " ms",
            "[green]pass[/]" if m.passed else f"[red]FAIL[/] {m.reason}",
        )
    return t


def register(app: typer.Typer) -> None:
    """Add `compare` to the app."""

    @app.command("compare")
    def compare_cmd(
        recording: Annotated[Path, typer.Argument(help="The recording (.mcap) to compare.")],
        params_file: Annotated[
            Path | None,
            typer.Option(
                "--params",
                help="Model parameters (TOML) \\[default: the model's defaults]. Never read "
                "from the recording: a simulated rig's own parameters are its truth.",
            ),
        ] = None,
        against: Annotated[
            Path | None,
            typer.Option(
                "--against",
                help="Compare with another recording (test against test, for repeatability; "
                "engagements paired by condition) or with a saved simulation (.npz from "
                "simulate --topology rig --out; paired by the speed difference at firing) "
                "instead of the model.",
            ),
        ] = None,
        brake_current: Annotated[
            float | None,
            typer.Option(
                "--brake-field-current-a",
                help="The brake's field current during the test (A), for every engagement, "
                "instead of the one each result row records (the sequence's setting) "
                "\\[default: as recorded; for a recording without it, the model's "
                "rig.brake_field_current_a].",
                show_default=False,
            ),
        ] = None,
        fit_names: Annotated[
            str | None,
            typer.Option(
                "--fit",
                help="Estimate these parameters from the recording (comma separated, "
                "section.field, e.g. rig.k_rg,rig.c_sensor), by least squares on the "
                "logarithm of each within \\[start/5, start*5] unless --bounds says otherwise.",
            ),
        ] = None,
        bounds_text: Annotated[
            str | None,
            typer.Option(
                "--bounds",
                help="With --fit: bounds of some of its parameters, name=lo:hi[,name=lo:hi] "
                "(e.g. rig.k_rg=500:3000), around the start value. Bounds that reach zero "
                "or below fit the parameter on a linear scale (needed for a start of zero).",
            ),
        ] = None,
        write_params: Annotated[
            Path | None,
            typer.Option("--write-params", help="With --fit: save the estimates (TOML)."),
        ] = None,
        plot: Annotated[
            Path | None,
            typer.Option(
                "--plot",
                help="Folder for a PNG per engagement (torques and speeds overlaid, the "
                "engagement window shaded) and a summary PNG.",
            ),
        ] = None,
        rerun: Annotated[
            Path | None,
            typer.Option("--rerun", help="Write test and model series on one timeline (.rrd)."),
        ] = None,
        as_json: Annotated[bool, typer.Option("--json", help="Print the numbers as JSON.")] = False,
        force: Annotated[
            bool,
            typer.Option(
                "--force", help="Let --write-params, --plot and --rerun replace what exists."
            ),
        ] = False,
        peak_tol: Annotated[
            float, typer.Option("--peak-tol-pct", help="Torque-peak tolerance (%).")
        ] = 25.0,
        time_tol: Annotated[
            float, typer.Option("--time-tol-ms", help="Engaging-time tolerance (ms).")
        ] = 50.0,
        nrmse_tol: Annotated[
            float, typer.Option("--nrmse-tol", help="Torque NRMSE tolerance (fraction).")
        ] = 0.25,
        max_lag: Annotated[
            float | None,
            typer.Option(
                "--max-lag-ms",
                help="Largest shift of the model onto the test \\[default: the time the speed "
                "difference takes to turn one tooth pitch].",
                show_default=False,
            ),
        ] = None,
    ) -> None:
        """Compare a recording with the model run under its recorded conditions.

        Each engagement is run by the model through the bench's own recorded commands
        (drive setpoint, valve), from the start of its cycle, with the recording's plant
        topology and synchronizer. Model and test are lined up on the fire command and the
        shift refined by the torque (within --max-lag-ms). Reported per engagement: torque
        peak error, engaging-time error (fire command to the collapse of the speed
        difference, measured alike on both sides), NRMSE and fit of the torque over the
        engagement window, the lags; pass/fail against the tolerances. Exit code 0 when
        every engagement passes, 1 when one does not, 2 for bad input.
        """
        err = Console(stderr=True)
        out = ResultConsole()
        tol = Tolerances(peak_tol, time_tol, nrmse_tol, max_lag)
        try:
            _check_tolerances(peak_tol, time_tol, nrmse_tol, max_lag)
            if brake_current is not None and not (
                math.isfinite(brake_current) and brake_current >= 0
            ):
                raise CompareError(
                    f"--brake-field-current-a = {brake_current:g}: must be a field current "
                    "of 0 A or more"
                )
            _check_outputs(write_params, plot, rerun, force)
            for given, option in ((write_params, "--write-params"), (bounds_text, "--bounds")):
                if given is not None and fit_names is None:
                    raise CompareError(f"{option} goes with --fit (there is nothing fitted)")
            if fit_names is not None and against is not None:
                raise CompareError("--fit fits the model: it does not go with --against")
            rec = load(recording)
            params = load_params(params_file)
            if brake_current is not None:  # checked here, and the fallback of a row without one
                params = params.replace(rig={"brake_field_current_a": brake_current})
            if against is not None and against.suffix.lower() == ".npz":
                result = compare_saved(rec, against, tol)
                fitted = None
            elif against is not None:
                result = compare_recordings(rec, load(against), tol)
                fitted = None
            elif fit_names is not None:
                names = [n.strip() for n in fit_names.split(",") if n.strip()]
                bounds = parse_bounds(bounds_text) if bounds_text is not None else None
                with err.status(f"fitting {', '.join(names)} to {recording}"):
                    fitted = fit(
                        rec, names, params, bounds=bounds, tol=tol,
                        brake_field_current_a=brake_current,
                    )  # fmt: skip
                result = fitted.after
            else:
                fitted = None
                result = compare_model(rec, params, tol, brake_field_current_a=brake_current)
        except (CompareError, ParameterError) as exc:
            err.print(error_text(exc))
            raise typer.Exit(2) from None
        except SimulationError as exc:  # the model could not run with these parameters
            err.print(error_text(f"the model run failed: {exc}"))
            raise typer.Exit(1) from None
        for note in result.notes:
            err.print(f"[yellow]note:[/] {note}", soft_wrap=True)
        if as_json:
            data = result.to_dict()
            if fitted is not None:
                data["fit"] = fitted.to_dict()
            echo(json.dumps(data, indent=2))
        else:
            if fitted is not None:
                out.print_whole(_table(fitted.before, "before the fit"))
                ft = Table(title="fitted parameters (95 % intervals from the Jacobian)")
                for col in ("parameter", "start", "estimate", "95 % interval", "bounds"):
                    ft.add_column(col, justify="right" if col != "parameter" else "left")
                for n, s0, e, c, b in zip(
                    fitted.names, fitted.start, fitted.estimate, fitted.ci95, fitted.bounds,
                    strict=True,
                ):  # fmt: skip
                    ft.add_row(
                        n, f"{s0:.5g}", f"{e:.5g}", f"± {c:.3g}", f"[{b[0]:.5g}, {b[1]:.5g}]"
                    )
                out.print_whole(ft)
                out.print(
                    f"cost {fitted.cost_start:.4g} -> {fitted.cost_end:.4g} in "
                    f"{fitted.evaluations} model evaluations"
                )
            title = "after the fit" if fitted else f"{recording} against the {result.reference}"
            out.print_whole(_table(result, title))
            o = result.overall()
            out.print(
                f"{o['passed']} of {o['engagements']} engagements within tolerance; mean |peak "
                f"error| {o.get('mean_abs_peak_err_pct', math.nan):.1f} %, mean |time error| "
                f"{o.get('mean_abs_time_err_ms', math.nan):.0f} ms, mean NRMSE "
                f"{o.get('mean_nrmse', math.nan):.3f}"
            )
        try:
            if fitted is not None and write_params is not None:
                write_params.write_text(fitted.toml(), encoding="utf-8")
                err.print(f"fitted parameters written to {write_params}")
            if plot is not None:
                from bench.compare_plots import plot_comparison

                files = plot_comparison(result, plot)
                err.print(f"{len(files)} plots written to {plot}")
            if rerun is not None:
                from bench.compare_plots import rerun_comparison

                rerun_comparison(result, rerun)
                err.print(f"Rerun file written to {rerun}")
        except OSError as exc:
            err.print(error_text(f"cannot write {exc.filename}: {exc.strerror}"))
            raise typer.Exit(2) from None
        except RuntimeError as exc:  # Rerun's own "failed to create file"
            err.print(error_text(f"cannot write {rerun}: {exc}"))
            raise typer.Exit(2) from None
        raise typer.Exit(0 if all(m.passed for m in result.engagements) else 1)


def _check_tolerances(
    peak_tol: float, time_tol: float, nrmse_tol: float, max_lag: float | None
) -> None:
    """Refuse a tolerance that would make every engagement fail (or pass) by typo."""
    for option, value in (
        ("--peak-tol-pct", peak_tol),
        ("--time-tol-ms", time_tol),
        ("--nrmse-tol", nrmse_tol),
    ):
        if not (math.isfinite(value) and value > 0):
            raise CompareError(f"{option} = {value:g}: must be a number > 0")
    if max_lag is not None and not (math.isfinite(max_lag) and max_lag >= 0):
        raise CompareError(f"--max-lag-ms = {max_lag:g}: must be a number >= 0")


def _check_outputs(
    write_params: Path | None, plot: Path | None, rerun: Path | None, force: bool
) -> None:
    """Check every output before the comparison runs: nothing written over unasked."""
    for option, path, ext in (
        ("--write-params", write_params, ".toml"),
        ("--rerun", rerun, ".rrd"),
    ):
        problem = "" if path is None else output_problem(option, path, (ext,), force=force)
        if problem:
            raise CompareError(problem)
    if plot is not None:
        if plot.exists() and not plot.is_dir():
            raise CompareError(f"--plot {plot}: is a file; --plot names a folder for the PNGs")
        if plot.is_dir() and any(plot.iterdir()) and not force:
            raise CompareError(f"--plot {plot}: not empty; a new folder, or --force")
