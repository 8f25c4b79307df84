"""The harpoon-bench command line."""

from __future__ import annotations

import json
import math
from enum import StrEnum
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn
from rich.table import Table

from sim import ParameterError, Params, Result, Scenario, load_params, simulate
from sim.params import override

app = typer.Typer(
    help="Hardware-in-the-loop test bench for the Harpoon-shift synchronizer rig.",
    no_args_is_help=True,
    add_completion=False,
)
console = Console(stderr=True, soft_wrap=True)


class Profile(StrEnum):
    """Torque profile of the reduction and restoration phases."""

    step = "step"
    bump = "bump"


@app.callback()
def main() -> None:
    """Run bench sequences, calibrate the torque sensor, record, replay, compare, simulate."""


def _fail(msg: str) -> None:
    console.print(f"[bold red]error:[/] {msg}")
    raise typer.Exit(2)


@app.command("simulate")
def simulate_cmd(
    from_gear: Annotated[
        int, typer.Option("--from-gear", help="Gear engaged at the start (1-3).")
    ] = 1,
    to_gear: Annotated[int, typer.Option("--to-gear", help="Target gear (1-3).")] = 2,
    path: Annotated[
        str | None,
        typer.Option(
            "--path",
            help="Several shifts in a row, e.g. 1-2-3-2-1 (Figs. 6.4-6.8); replaces --from-gear "
            "and --to-gear.",
        ),
    ] = None,
    motor_rpm: Annotated[
        float, typer.Option("--motor-rpm", help="Motor speed at the start of the shift (rpm).")
    ] = 1800.0,
    dspeed_rpm: Annotated[
        float | None,
        typer.Option(
            "--dspeed-rpm",
            help="Speed-difference threshold that starts phase IV (rpm) [default: 10].",
        ),
    ] = None,
    spring: Annotated[
        float | None,
        typer.Option(
            "--spring-nm-per-rad",
            help="Torque-spring stiffness k_rg of every gear (Nm/rad) [default: 2500, Table 9.4].",
        ),
    ] = None,
    chamfer_deg: Annotated[
        float | None,
        typer.Option("--chamfer-deg", help="Dog-gear chamfer angle beta (deg) [default: 60]."),
    ] = None,
    motor_inertia: Annotated[
        float | None,
        typer.Option(
            "--motor-inertia", help="Motor inertia J_m (kg m2) [default: 0.04, Table 10.1]."
        ),
    ] = None,
    profile: Annotated[
        Profile,
        typer.Option("--profile", help="Torque profile: step (eq. 5.1) or bump (eq. 9.27)."),
    ] = Profile.step,
    demand_torque: Annotated[
        float | None,
        typer.Option(
            "--demand-torque-nm", help="Demand torque T of eqs. 5.1 / 9.27 (Nm) [default: 80]."
        ),
    ] = None,
    torque_phase: Annotated[
        float | None,
        typer.Option(
            "--torque-phase-s", help="Torque reduction/restoration time t_q1 (s) [default: 0.25]."
        ),
    ] = None,
    no_restore: Annotated[
        bool,
        typer.Option("--no-restore", help="Keep the motor torque at zero after engagement."),
    ] = False,
    params_file: Annotated[
        Path | None, typer.Option("--params", help="TOML file overriding model parameters.")
    ] = None,
    as_json: Annotated[
        bool, typer.Option("--json", help="Print the metrics as one JSON object.")
    ] = False,
    out: Annotated[
        Path | None, typer.Option("--out", help="Save the channels (.csv or .npz by extension).")
    ] = None,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Draw speeds, torques, travel, stages (PNG).")
    ] = None,
) -> None:
    """Simulate one gear shift of the EV powertrain with the bilateral Harpoon shift.

    The run starts engaged in --from-gear at --motor-rpm under the demand torque, then goes
    through the SHIFT phases I-V of thesis ch. 9.4. Metrics: max |jerk| (eq. 4.34) and
    half-shaft torque peak at engagement (from lock-up, stage 6, over the next 0.2 s, as the
    thesis's Tables 6.2-6.4 and Fig. 9.7 take them), engaging time (phase IV start to
    stage 6), shifting time (phase I start to phase V end). Each phase's own peak and jerk
    are listed too. With torque restoration on, the engagement peak is taken net of the
    torque the restoration passes through a rigid driveline; the jerk includes the ramp's.
    """
    if out is not None and out.suffix.lower() not in (".csv", ".npz"):
        _fail(f"--out {out}: the extension must be .csv or .npz")
    if plot is not None and plot.suffix.lower() != ".png":
        _fail(f"--plot {plot}: the extension must be .png")
    for opt, target in (("--out", out), ("--plot", plot)):
        # Check before the run, so a typo does not cost the simulation.
        if target is not None and not target.resolve().parent.is_dir():
            _fail(f"{opt} {target}: the folder {target.resolve().parent} does not exist")
    try:
        params = load_params(params_file)
        params = _apply_options(
            params, dspeed_rpm, spring, chamfer_deg, motor_inertia, demand_torque, torque_phase
        )
        gears = _parse_path(path) if path is not None else (from_gear, to_gear)
        scenario = Scenario(
            gears=gears,
            motor_rpm=motor_rpm,
            profile=profile.value,
            restore=not no_restore,
            params=params,
        )
    except ParameterError as exc:
        _fail(str(exc))
        return
    result = _run_with_progress(scenario, quiet=as_json)
    summary = result.summary()
    if as_json:
        if len(result.shifts) == 1:
            summary.pop("shifts", None)  # the one shift's keys are the top level
        typer.echo(json.dumps(summary, indent=2))
    else:
        _print_summary(result)
    try:
        if out is not None:
            save_channels(result, out)
            console.print(f"channels written to {out}")
        if plot is not None:
            from bench.plots import plot_result

            title = " -> ".join(str(g) for g in scenario.gears) + f" at {motor_rpm:g} rpm"
            plot_result(result, plot, title=title)
            console.print(f"plot written to {plot}")
    except OSError as exc:
        _fail(f"cannot write {exc.filename}: {exc.strerror}")


def _parse_path(text: str) -> tuple[int, ...]:
    try:
        return tuple(int(g) for g in text.replace(",", "-").split("-"))
    except ValueError:
        raise ParameterError(f"--path {text!r}: gears separated by '-', e.g. 1-2-3-2-1") from None


def _apply_options(
    params: Params,
    dspeed_rpm: float | None,
    spring: float | None,
    chamfer_deg: float | None,
    motor_inertia: float | None,
    demand_torque: float | None,
    torque_phase: float | None,
) -> Params:
    over: dict[str, dict[str, Any]] = {"control": {}, "synchronizer": {}, "powertrain": {}}
    if dspeed_rpm is not None:
        over["control"]["dspeed_rpm"] = dspeed_rpm
    if demand_torque is not None:
        over["control"]["demand_torque_nm"] = demand_torque
    if torque_phase is not None:
        over["control"]["torque_phase_s"] = torque_phase
    if spring is not None:
        over["synchronizer"]["k_rg"] = [spring] * 3
    if chamfer_deg is not None:
        over["synchronizer"]["dog_chamfer_deg"] = chamfer_deg
    if motor_inertia is not None:
        over["powertrain"]["j_m"] = motor_inertia
    return override(params, {k: v for k, v in over.items() if v}, "command-line option")


def _run_with_progress(scenario: Scenario, quiet: bool) -> Result:
    from sim.kernel import is_cached

    if not is_cached():
        console.print(
            "compiling the simulation kernel (first run after install only, about 30 s; "
            "later runs load it from numba's cache)"
        )
    if quiet:
        return simulate(scenario)
    with Progress(
        TextColumn("simulating"),
        BarColumn(),
        TextColumn("{task.completed:.2f}/{task.total:.2f} s simulated"),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task("sim", total=scenario.duration_s)
        return simulate(scenario, progress=lambda t, _tot: bar.update(task, completed=t))


def _fmt(v: float | None, unit: str, scale: float = 1.0, digits: int = 2) -> str:
    if v is None or not math.isfinite(v):
        return "-"
    return f"{v * scale:.{digits}f} {unit}"


def _print_summary(result: Result) -> None:
    out = Console()
    for s in result.shifts:
        table = Table(title=f"shift {s.from_gear} -> {s.to_gear}")
        table.add_column("metric")
        table.add_column("value", justify="right")
        table.add_row("engaged", "yes" if s.engaged else "[red]no[/]")
        table.add_row("max |jerk| at engagement", _fmt(s.max_jerk_mps3, "m/s3"))
        table.add_row("half-shaft torque peak at engagement", _fmt(s.torque_peak_nm, "Nm"))
        table.add_row("engaging time", _fmt(s.engaging_time_s, "ms", 1e3, 1))
        table.add_row("shifting time", _fmt(s.shift_time_s, "s", 1.0, 3))
        out.print(table)
        phases = Table(title="SHIFT phases")
        for col in ("phase", "duration", "torque peak", "max |jerk|"):
            phases.add_column(col, justify="right")
        for ph in s.phases:
            phases.add_row(
                ph.name,
                _fmt(ph.duration_s, "ms", 1e3, 1),
                _fmt(ph.torque_peak_nm, "Nm"),
                _fmt(ph.max_jerk_mps3, "m/s3"),
            )
        out.print(phases)
    seq = " ".join(e.value for e in result.events if e.kind == "stage")
    out.print(f"stages: {seq}")


def save_channels(result: Result, path: Path) -> None:
    """Write every channel to CSV (header with units) or NPZ."""
    names = list(result.channels)
    if path.suffix.lower() == ".npz":
        np.savez_compressed(path, **result.channels)  # type: ignore[arg-type]
        return
    header = ",".join(f"{n} [{result.units[n]}]" for n in names)
    data = np.column_stack([result.channels[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.9g")


# Sub-commands live in modules of their own; each adds itself to the app with
# register(app). They are imported here, at the end, so they can use helpers from this
# module (one line per module, e.g. `from bench import rig_cmd` then `rig_cmd.register(app)`).
from bench import recording_cmd  # noqa: E402

recording_cmd.register(app)
from bench import calibrate_cmd  # noqa: E402, I001
calibrate_cmd.register(app)
from bench import rig_cmd  # noqa: E402, I001
rig_cmd.register(app)

if __name__ == "__main__":  # pragma: no cover
    app()
