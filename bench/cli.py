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

from bench.term import ResultConsole, echo, error_text, output_problem
from sim import ParameterError, Params, Result, Scenario, SimulationError, load_params, simulate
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


class Variant(StrEnum):
    """Synchronizer variant."""

    bilateral = "bilateral"
    unilateral = "unilateral"


class Topology(StrEnum):
    """Plant topology."""

    vehicle = "vehicle"
    rig = "rig"


class Direction(StrEnum):
    """Which side is faster when the rig fires the valve."""

    sleeve_faster = "sleeve-faster"
    sleeve_slower = "sleeve-slower"


@app.callback()
def main() -> None:
    """Run bench sequences, calibrate the torque sensor, record, replay, compare, simulate."""


def _fail(msg: str) -> None:
    console.print(error_text(msg))
    raise typer.Exit(2)


@app.command("simulate")
def simulate_cmd(
    from_gear: Annotated[
        int | None,
        typer.Option("--from-gear", help="Gear engaged at the start (1-3) \\[default: 1]."),
    ] = None,
    to_gear: Annotated[
        int | None, typer.Option("--to-gear", help="Target gear (1-3) \\[default: 2].")
    ] = None,
    synchronizer: Annotated[
        Variant,
        typer.Option(
            "--synchronizer",
            help="bilateral (ch. 8-9, engages either way) or unilateral (ch. 3-4, needs the "
            "sleeve faster than the dog gear).",
        ),
    ] = Variant.bilateral,
    topology: Annotated[
        Topology,
        typer.Option(
            "--topology",
            help="vehicle (ch. 4 powertrain, shift control of ch. 5/9.4) or rig (ch. 7.2 test "
            "bench: one engagement, the motor under its speed controller, the torque-sensor "
            "shaft's torque reported).",
        ),
    ] = Topology.vehicle,
    direction: Annotated[
        Direction | None,
        typer.Option(
            "--direction",
            help="Rig only: which side is faster when the valve fires \\[default: sleeve-faster].",
            show_default=False,
        ),
    ] = None,
    path: Annotated[
        str | None,
        typer.Option(
            "--path",
            help="Several shifts in a row, e.g. 1-2-3-2-1 (Figs. 6.4-6.8); replaces --from-gear "
            "and --to-gear.",
        ),
    ] = None,
    motor_rpm: Annotated[
        float | None,
        typer.Option(
            "--motor-rpm",
            help="Motor speed at the start (rpm) \\[default: 1800; rig: 500, as in Fig. 7.11].",
        ),
    ] = None,
    dspeed_rpm: Annotated[
        float | None,
        typer.Option(
            "--dspeed-rpm",
            help="Vehicle: speed-difference threshold that starts phase IV (rpm) \\[default: "
            "10]. Rig: the speed difference set before the valve fires.",
        ),
    ] = None,
    spring: Annotated[
        float | None,
        typer.Option(
            "--spring-nm-per-rad",
            help="Torque-spring stiffness k_rg of every gear (Nm/rad) \\[default: bilateral "
            "2500 (Table 9.4); unilateral 10000/4000/2500 (Table 6.1); rig 1000].",
        ),
    ] = None,
    chamfer_deg: Annotated[
        float | None,
        typer.Option(
            "--chamfer-deg", help="Dog-gear chamfer angle beta (beta_2) (deg) \\[default: 60]."
        ),
    ] = None,
    motor_inertia: Annotated[
        float | None,
        typer.Option(
            "--motor-inertia", help="Motor inertia J_m (kg m2) \\[default: 0.04, Table 10.1]."
        ),
    ] = None,
    profile: Annotated[
        Profile | None,
        typer.Option(
            "--profile",
            help="Torque profile: step (eq. 5.1) or bump (eq. 9.27) \\[default: step].",
            show_default=False,
        ),
    ] = None,
    demand_torque: Annotated[
        float | None,
        typer.Option(
            "--demand-torque-nm", help="Demand torque T of eqs. 5.1 / 9.27 (Nm) \\[default: 80]."
        ),
    ] = None,
    torque_phase: Annotated[
        float | None,
        typer.Option(
            "--torque-phase-s", help="Torque reduction/restoration time t_q1 (s) \\[default: 0.25]."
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
    force: Annotated[
        bool, typer.Option("--force", help="Let --out and --plot replace existing files.")
    ] = False,
) -> None:
    """Simulate gear shifts of the EV powertrain, or one engagement on the test rig.

    Vehicle: the run starts engaged in --from-gear at --motor-rpm under the demand torque,
    then goes through the SHIFT phases I-V of thesis ch. 9.4. Metrics: max |jerk|
    (eq. 4.34) and half-shaft torque peak at engagement (from lock-up, stage 6 or
    unilateral phase 7, over the next 0.2 s, as the thesis's Tables 6.2-6.4 and Fig. 9.7
    take them), engaging time (phase IV start to lock-up), shifting time (phase I start to
    phase V end). Each phase's own peak and jerk are listed too. With torque restoration
    on, the engagement peak is taken net of the torque the restoration passes through a
    rigid driveline; the jerk includes the ramp's.

    Rig (--topology rig): engaged at --motor-rpm, released, the motor set --dspeed-rpm away
    from the output side and held there within 0.5 rpm for 0.1 s, the valve fired (not
    fired, and said so, if the drive cannot hold it). Metrics: the torque-sensor shaft's
    peak from firing to 0.2 s after lock-up, the engaging time, and the speed difference
    at firing.

    An engagement that fails (a unilateral sleeve slower than the dog gear, a speed
    difference too small to open the guide ring) is reported with its reason. A phase the
    run ended inside is marked (JSON: "complete": false).

    --json with --path: the top level has engaged (every shift), the largest torque peak
    and jerk, and the summed engaging and shifting times; each shift's own figures and
    phases are under "shifts".

    Exit status: 0 when the run completed (engaged or not), 1 when the simulation failed
    (a non-finite state: the message says what to change), 2 for input refused before
    the run.
    """
    # Checked before the run, so a typo does not cost the simulation and a failure
    # leaves neither file.
    for opt, target, exts in (("--out", out, (".csv", ".npz")), ("--plot", plot, (".png",))):
        problem = "" if target is None else output_problem(opt, target, exts, force=force)
        if problem:
            _fail(problem)
    if out is not None and plot is not None and out.resolve() == plot.resolve():
        _fail(f"--out and --plot name one file, {out}")
    try:
        rig = topology is Topology.rig
        if rig and (path is not None or from_gear is not None or to_gear is not None):
            raise ParameterError(
                "--path/--from-gear/--to-gear: the rig has one gear; leave them out"
            )
        if path is not None and (from_gear is not None or to_gear is not None):
            raise ParameterError("--path replaces --from-gear and --to-gear; give one or the other")
        vehicle_only = [
            name
            for name, given in (
                ("--profile", profile is not None),
                ("--no-restore", no_restore),
                ("--demand-torque-nm", demand_torque is not None),
                ("--torque-phase-s", torque_phase is not None),
            )
            if given
        ]
        if rig and vehicle_only:
            raise ParameterError(
                f"{', '.join(vehicle_only)}: the vehicle's shift control (SHIFT phases I and "
                "V) only; the rig's motor stays under its speed controller"
            )
        if not rig and direction is not None:
            raise ParameterError(
                "--direction: the vehicle's shift control sets the direction; it is for "
                "--topology rig"
            )
        params = load_params(params_file)
        params = _apply_options(params, dspeed_rpm, motor_inertia, demand_torque, torque_phase)
        params = _apply_variant_options(params, synchronizer, topology, spring, chamfer_deg)
        if rig:
            gears: tuple[int, ...] = (1,)
        elif path is not None:
            gears = _parse_path(path)
        else:
            gears = (1 if from_gear is None else from_gear, 2 if to_gear is None else to_gear)
        scenario = Scenario(
            gears=gears,
            motor_rpm=motor_rpm if motor_rpm is not None else (500.0 if rig else 1800.0),
            topology=topology.value,
            synchronizer=synchronizer.value,
            direction=(direction or Direction.sleeve_faster).value,
            profile=(profile or Profile.step).value,
            restore=not no_restore,
            params=params,
        )
    except ParameterError as exc:
        _fail(str(exc))
        return
    try:
        result = _run_with_progress(scenario, quiet=as_json)
    except SimulationError as exc:
        console.print(error_text(f"simulation failed: {exc}"))
        raise typer.Exit(1) from None
    summary = result.summary()
    if as_json:
        if len(result.shifts) == 1:
            summary.pop("shifts", None)  # the one shift's keys are the top level
        echo(json.dumps(summary, indent=2))
    else:
        _print_summary(result)
    try:
        if out is not None:
            save_channels(result, out)
            console.print(f"channels written to {out}")
        if plot is not None:
            from bench.plots import plot_result

            title = (
                f"rig, {scenario.synchronizer}, {scenario.motor_rpm:g} rpm, "
                f"{scenario.params.control.dspeed_rpm:g} rpm {scenario.direction}"
                if rig
                else " -> ".join(str(g) for g in scenario.gears)
                + f" at {scenario.motor_rpm:g} rpm, {scenario.synchronizer}"
            )
            plot_result(result, plot, title=title, unilateral=scenario.synchronizer == "unilateral")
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
    motor_inertia: float | None,
    demand_torque: float | None,
    torque_phase: float | None,
) -> Params:
    over: dict[str, dict[str, Any]] = {"control": {}, "powertrain": {}}
    if dspeed_rpm is not None:
        over["control"]["dspeed_rpm"] = dspeed_rpm
    if demand_torque is not None:
        over["control"]["demand_torque_nm"] = demand_torque
    if torque_phase is not None:
        over["control"]["torque_phase_s"] = torque_phase
    if motor_inertia is not None:
        over["powertrain"]["j_m"] = motor_inertia
    return override(params, {k: v for k, v in over.items() if v}, "command-line option")


def _apply_variant_options(
    params: Params,
    variant: Variant,
    topology: Topology,
    spring: float | None,
    chamfer_deg: float | None,
) -> Params:
    """Put --spring-nm-per-rad and --chamfer-deg where the chosen variant reads them."""
    over: dict[str, dict[str, Any]] = {}
    section = variant.value if variant is Variant.unilateral else "synchronizer"
    if spring is not None:
        if topology is Topology.rig:
            over["rig"] = {"k_rg": spring}
        else:
            over[section] = {"k_rg": [spring] * 3}
    if chamfer_deg is not None:
        over.setdefault(section, {})["dog_chamfer_deg"] = chamfer_deg
    return override(params, over, "command-line option") if over else params


def _run_with_progress(scenario: Scenario, quiet: bool) -> Result:
    from sim.simulate import is_cached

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
    out = ResultConsole()
    for s in result.shifts:
        rig = s.torque_channel == "t_sensor"
        title = "rig engagement" if rig else f"shift {s.from_gear} -> {s.to_gear}"
        table = Table(title=title)
        table.add_column("metric")
        table.add_column("value", justify="right")
        table.add_row("engaged", "yes" if s.engaged else f"[red]no[/]: {s.failure}")
        table.add_row("speed difference sleeve - dog gear", _fmt(s.dspeed_rpm, "rpm", 1.0, 1))
        if rig:
            table.add_row("torque-sensor peak", _fmt(s.torque_peak_nm, "Nm"))
            table.add_row(
                "engaging time (valve fired to lock-up)", _fmt(s.engaging_time_s, "ms", 1e3, 1)
            )
        else:
            table.add_row("max |jerk| at engagement", _fmt(s.max_jerk_mps3, "m/s3"))
            table.add_row("half-shaft torque peak at engagement *", _fmt(s.torque_peak_nm, "Nm"))
            table.add_row("engaging time", _fmt(s.engaging_time_s, "ms", 1e3, 1))
            table.add_row("shifting time", _fmt(s.shift_time_s, "s", 1.0, 3))
        out.print(table)
        if not s.phases:
            continue
        phases = Table(title="SHIFT phases")
        for col in ("phase", "duration", "torque peak", "max |jerk|"):
            phases.add_column(col, justify="right")
        for ph in s.phases:
            phases.add_row(
                ph.name,
                _fmt(ph.duration_s, "ms", 1e3, 1) + ("" if ph.complete else " (run ended)"),
                _fmt(ph.torque_peak_nm, "Nm"),
                _fmt(ph.max_jerk_mps3, "m/s3"),
            )
        out.print(phases)
    if any(s.torque_channel != "t_sensor" for s in result.shifts):
        out.print(
            "* from lock-up over the next 0.2 s, net of the torque the restoration passes "
            "through a rigid driveline (simulate --help)"
        )
    seq = " ".join(e.value for e in result.events if e.kind == "stage")
    out.print(f"stages: {seq}")


def save_channels(result: Result, path: Path) -> None:
    """Write every channel to CSV (header with units) or NPZ."""
    names = list(result.channels)
    if path.suffix.lower() == ".npz":
        # With each shift's (rig: engagement's) timing and figures, so that `compare
        # RUN.mcap --against FILE.npz` can line a recording up with it.
        shifts = {
            f"shift_{k}": np.array([getattr(s, k) for s in result.shifts], dtype=np.float64)
            for k in ("engage_start_s", "lock_s", "torque_peak_nm", "dspeed_rpm")
        }
        np.savez_compressed(path, **result.channels, **shifts)  # type: ignore[arg-type]
        return
    header = ",".join(f"{n} [{result.units[n]}]" for n in names)
    data = np.column_stack([result.channels[n] for n in names])
    np.savetxt(path, data, delimiter=",", header=header, comments="", fmt="%.9g")


# Sub-commands live in modules of their own; each adds itself to the app with
# register(app). They are imported here, at the end, so they can use helpers from this
# module (one line per module, e.g. `from bench import rig_cmd` then `rig_cmd.register(app)`).
from bench import (  # noqa: E402
    calibrate_cmd,
    compare_cmd,
    recording_cmd,
    rig_cmd,
    run_cmd,
    sweep_cmd,
)

for _sub in (run_cmd, calibrate_cmd, recording_cmd, rig_cmd, sweep_cmd, compare_cmd):
    _sub.register(app)

if __name__ == "__main__":  # pragma: no cover
    app()
