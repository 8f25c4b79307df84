"""harpoon-bench calibrate: fit dead-weight points, show and check calibration files."""

from __future__ import annotations

import datetime as dt
import json
import math
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import numpy.typing as npt
import typer
from rich.markup import escape
from rich.table import Table

from bench import rig as rigs
from bench.cli import _fail, console
from bench.term import ResultConsole, echo, output_problem
from calibration import (
    DEFAULT_MAX_AGE_DAYS,
    CalibrationFile,
    CalibrationFileError,
    CalPoint,
    ConsoleOperator,
    FitResult,
    Load,
    Operator,
    PointDefaults,
    PointsError,
    ScriptedOperator,
    SettleResult,
    Step,
    age_warning,
    example_points_path,
    fit_points,
    from_fit,
    load_calibration,
    poly,
    read_points_csv,
    run_procedure,
)
from calibration.file import fit_summary
from calibration.fit import reference_covariance
from calibration.live import loading_unloading, loads_from
from calibration.points import write_points_csv
from calibration.settle import (
    DEFAULT_STD_THRESHOLD_V,
    DEFAULT_WINDOW_S,
    read_marks_csv,
    read_samples_csv,
    settle_points,
)
from sim.devices import SimDeadWeightFixture, SimTorqueSensor

calibrate_app = typer.Typer(
    help="Calibrate the telemetry torque sensor from dead-weight steps (thesis ch. 7.2.1).",
    no_args_is_help=True,
)


def _max_age(value: float) -> float:
    if not (math.isfinite(value) and value > 0):
        raise typer.BadParameter(f"{value:g}: must be a number of days > 0")
    return value


MaxAge = Annotated[
    float,
    typer.Option(
        "--max-age-days",
        help="Warn when the calibration is older than this (days).",
        callback=_max_age,
    ),
]
Force = Annotated[bool, typer.Option("--force", help="Replace the output file if it exists.")]

Order = Annotated[int, typer.Option("--order", help="Polynomial order (1 = straight line).")]
NoWrite = Annotated[
    bool, typer.Option("--no-write", help="Report only; write no calibration file.")
]
SensorId = Annotated[str, typer.Option("--sensor-id", help="Sensor identifier.")]
UMass = Annotated[
    float, typer.Option("--u-mass-kg", help="Standard uncertainty of each mass (kg).")
]
UBarLength = Annotated[
    float, typer.Option("--u-bar-length-m", help="Standard uncertainty of L (m).")
]
UBarAngle = Annotated[
    float, typer.Option("--u-bar-angle-deg", help="Standard uncertainty of the angle (deg).")
]
UG = Annotated[float, typer.Option("--u-g", help="Standard uncertainty of g (m/s2).")]
AsJson = Annotated[bool, typer.Option("--json", help="Print the numbers as JSON.")]


def register(app: typer.Typer) -> None:
    """Add the ``calibrate`` command group to the application."""
    app.add_typer(calibrate_app, name="calibrate")


@calibrate_app.command("fit")
def fit_cmd(
    points_csv: Annotated[
        Path | None,
        typer.Argument(help="Points CSV (columns in docs/calibration.md).", show_default=False),
    ] = None,
    example: Annotated[
        bool, typer.Option("--example", help="Fit the shipped thesis Table 7.1 points.")
    ] = False,
    order: Order = 1,
    out: Annotated[
        Path | None,
        typer.Option("--out", help="Calibration file to write \\[default: ./<points>.cal.json]."),
    ] = None,
    no_write: NoWrite = False,
    force: Force = False,
    sensor_id: SensorId = "torque-sensor",
    operator: Annotated[
        str | None,
        typer.Option("--operator", "--operator-name", help="Who calibrated \\[default: $USER]."),
    ] = None,
    date: Annotated[
        str | None,
        typer.Option("--date", help="When the points were taken (ISO 8601) \\[default: now]."),
    ] = None,
    bar_length_m: Annotated[
        float, typer.Option("--bar-length-m", help="Bar length L where the file has none (m).")
    ] = 0.79,
    g_mps2: Annotated[float, typer.Option("--g", help="Local g where the file has none.")] = 9.8,
    bar_angle_deg: Annotated[
        float, typer.Option("--bar-angle-deg", help="Bar angle where the file has none (deg).")
    ] = 0.0,
    u_mass_kg: UMass = 0.0,
    u_bar_length_m: UBarLength = 0.0,
    u_bar_angle_deg: UBarAngle = 0.0,
    u_g_mps2: UG = 0.0,
    as_json: AsJson = False,
    plot: Annotated[
        Path | None, typer.Option("--plot", help="Draw the fit and its residuals (PNG).")
    ] = None,
) -> None:
    """Fit torque against voltage, print the report and write the calibration file.

    Without --order the fit is a straight line; the report says whether an F-test on a
    quadratic term suggests order 2. Loading and unloading series (column `series`) give
    hysteresis; two zero-torque points give the zero return.
    """
    if points_csv is not None and example:
        _fail("give a points CSV or --example, not both")
    if points_csv is None and not example:
        _fail("give a points CSV, or --example for the thesis's Table 7.1")
    if no_write and out is not None:
        _fail(f"--out {out} with --no-write: nothing would be written there; drop one")
    src = example_points_path() if example else points_csv
    assert src is not None
    target = None if no_write else (out or Path(f"{src.stem}.cal.json"))
    _check_out(target, force)
    if plot is not None and (problem := output_problem("--plot", plot, (".png",), force=force)):
        _fail(problem)
    created = _parse_date(date)
    defaults = _point_defaults(
        "--bar-length-m",
        bar_length_m=bar_length_m,
        bar_angle_deg=bar_angle_deg,
        g_mps2=g_mps2,
        u_mass_kg=u_mass_kg,
        u_bar_length_m=u_bar_length_m,
        u_bar_angle_deg=u_bar_angle_deg,
        u_g_mps2=u_g_mps2,
    )
    try:
        points = read_points_csv(src, defaults)
        result = fit_points(points, order, source=str(src))
    except PointsError as exc:
        _fail(str(exc))
        return
    cal = from_fit(
        result,
        points,
        sensor_id=sensor_id,
        operator=operator or os.environ.get("USER", "unknown"),
        created=created,
        source="thesis Table 7.1 (shipped example)" if example else str(src),
    )
    if as_json:
        echo(json.dumps(_json_report(cal, result, target), indent=2))
    else:
        _print_fit(cal, result, points, target)
    outputs: list[tuple[Path, Callable[[Path], None]]] = []
    if plot is not None:
        title = f"{cal.sensor_id}: {src.name}"
        outputs.append((plot, lambda p: plot_fit(result, points, p, title=title)))
    if target is not None:
        outputs.append((target, cal.save))
    _write_all(outputs)
    if target is not None:
        console.print(f"calibration {cal.id} written to {target}")
    if plot is not None:
        console.print(f"plot written to {plot}")


@calibrate_app.command("show")
def show_cmd(
    cal_file: Annotated[Path, typer.Argument(help="Calibration file (.json).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print the file's numbers.")] = False,
    max_age_days: MaxAge = DEFAULT_MAX_AGE_DAYS,
) -> None:
    """Print a calibration file: provenance, curve, uncertainty, range and its points."""
    cal = _load(cal_file)
    warning = age_warning(cal, max_age_days)
    if as_json:
        echo(
            json.dumps(
                {
                    "id": cal.id,
                    "file": str(cal_file),
                    "age_warning": warning,
                    **_meta(cal),
                    "points": [p.to_dict() for p in cal.points],
                },
                indent=2,
            )
        )
    else:
        out = ResultConsole()
        out.print(_header_table(cal, cal_file))
        out.print(_summary_table(cal.summary, cal.order, cal.points))
        v = [p.voltage_v for p in cal.points]
        out.print(
            _points_table(
                cal.points,
                [str(i) for i in range(len(cal.points))],
                [float(t) for t in cal.torque_nm(np.array(v))],
                [float(u) for u in np.sqrt(np.diag(reference_covariance(cal.points)))],
                "#",
            )
        )
    if warning:
        console.print(f"[bold yellow]warning:[/] {warning}")


@calibrate_app.command("check")
def check_cmd(
    cal_file: Annotated[Path, typer.Argument(help="Calibration file (.json).")],
    max_age_days: MaxAge = DEFAULT_MAX_AGE_DAYS,
) -> None:
    """Check a calibration file: readable, content matches its id, not too old.

    Exit 0 when usable, 1 when older than --max-age-days, 2 when the file is bad.
    """
    cal = _load(cal_file)
    warning = age_warning(cal, max_age_days)
    if warning and "dated in the future" in warning:
        _fail(f"{cal_file}: {warning}: a clock was wrong when it was made, or it was edited")
    if warning:
        console.print(f"[bold yellow]warning:[/] {warning}")
        raise typer.Exit(1)
    echo(f"{cal_file}: {cal.id} ok (sensor {cal.sensor_id}, created {cal.created})")


@calibrate_app.command("settle")
def settle_cmd(
    samples_csv: Annotated[Path, typer.Argument(help="Raw samples: columns t_s, voltage_v.")],
    marks_csv: Annotated[
        Path, typer.Argument(help="Operator marks: t_s, mass_kg or torque_nm, \\[series].")
    ],
    out: Annotated[
        Path, typer.Option("--out", help="Points CSV to write (input of calibrate fit).")
    ] = Path("points.csv"),
    window_s: Annotated[
        float, typer.Option("--window-s", help="Settle window (s).")
    ] = DEFAULT_WINDOW_S,
    threshold_v: Annotated[
        float, typer.Option("--threshold-v", help="Largest std of a settled window (V).")
    ] = DEFAULT_STD_THRESHOLD_V,
    force: Force = False,
) -> None:
    """Turn a recorded sample stream and the operator's marks into settled points.

    Each mark starts a step that lasts until the next one. A step is settled from the first
    sample after which every --window-s window has a std within --threshold-v; its point
    is the mean of its last window. Unsettled steps are listed with the reason and left
    out; with no settled step nothing is written (exit 2).
    """
    if out.resolve() in (samples_csv.resolve(), marks_csv.resolve()):
        _fail(f"--out {out}: is an input of this command; it would be overwritten")
    if problem := output_problem("--out", out, force=force):
        _fail(problem)
    for name, value in (("--window-s", window_s), ("--threshold-v", threshold_v)):
        if not (math.isfinite(value) and value > 0):
            _fail(f"{name} = {value:g}: must be > 0")
    try:
        t, v = read_samples_csv(samples_csv)
        steps = read_marks_csv(marks_csv)
        res = settle_points(t, v, steps, window_s=window_s, std_threshold_v=threshold_v)
    except PointsError as exc:
        _fail(str(exc))
        return
    ResultConsole().print(_steps_table(steps, res, window_s, threshold_v))
    if not res.points:
        _fail(f"{samples_csv}: no step settled; nothing written")
    try:
        write_points_csv(
            res.points,
            out,
            comment=f"settled from {samples_csv} and {marks_csv} ({window_s:g} s window, "
            f"{threshold_v:g} V threshold)\nbar, g and uncertainties: calibrate fit options",
            with_reference=False,
        )
    except OSError as exc:
        _fail(f"cannot write {exc.filename}: {exc.strerror}")
    console.print(f"{len(res.points)} points written to {out}, {len(res.rejected)} steps rejected")


def _steps_table(
    steps: list[Step], res: SettleResult, window_s: float, threshold_v: float
) -> Table:
    table = Table(title=f"steps ({window_s:g} s window, {threshold_v * 1e3:g} mV threshold)")
    for col in ("step", "t [s]", "load", "series", "V", "std [mV]", "settled after", "status"):
        table.add_column(escape(col), justify="right")  # "[s]", "[mV]": not markup
    settled = iter(zip(res.points, res.settle_time_s, strict=True))
    rejected = {r.index: r.reason for r in res.rejected}
    for i, step in enumerate(steps):
        load = (
            f"{step.mass_kg:g} kg" if step.mass_kg is not None else f"{step.known_torque_nm:g} Nm"
        )
        if i in rejected:
            table.add_row(
                str(i), f"{step.t_s:g}", load, step.series, "-", "-", "-", f"[red]{rejected[i]}[/]"
            )
            continue
        p, after = next(settled)
        std = "-" if p.voltage_std_v is None else f"{p.voltage_std_v * 1e3:.3g}"
        table.add_row(
            str(i),
            f"{step.t_s:g}",
            load,
            step.series,
            f"{p.voltage_v:.5f}",
            std,
            f"{after:.2f} s",
            "ok",
        )
    return table


# --- calibrate live ---------------------------------------------------------------------

# Twice the simulated sensor's assumed 2 mV rms noise: a settled 1 s window of pure noise
# has a std within about 1 % of the noise, so the settle module's 2 mV default would never
# call a step on the sim rig settled. About 0.1 Nm at 25 Nm/V.
LIVE_THRESHOLD_V = 0.004
TABLE_7_1_MASSES = "0,1,2,3,4,5,6.1"


class _RigVoltage:
    """The torque sensor's raw voltage through its driver, one bench tick per read."""

    def __init__(self, rig: rigs.Rig) -> None:
        self._rig = rig
        self._t_ns = rig.clock.now_ns()

    def read_voltage(self) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
        clock = self._rig.clock
        self._t_ns += clock.tick_ns
        clock.wait_until(self._t_ns)  # on a simulated rig: steps the plant
        self._rig.service()
        blk = self._rig.torque_sensor.read().voltage
        return blk.t_ns.astype(np.float64) * 1e-9, blk.values


@dataclass
class _Hanger:
    """The operator's loads, also hung on the simulated fixture when the rig has one."""

    operator: Operator
    fixture: SimDeadWeightFixture | None
    bar_m: float
    angle_rad: float
    g_mps2: float

    def next_load(self) -> Load | None:
        load = self.operator.next_load()
        if load is not None and self.fixture is not None and load.mass_kg is not None:
            self.fixture.load(load.mass_kg, self.bar_m, self.angle_rad, self.g_mps2)
        return load


def _parse_masses(text: str) -> list[float]:
    masses = []
    for i, word in enumerate(text.split(",")):
        try:
            m = float(word)
        except ValueError:
            _fail(f"--masses: item {i + 1} {word.strip()!r} is not a mass in kg")
            raise
        if not (math.isfinite(m) and m >= 0):
            _fail(f"--masses: item {i + 1} = {word.strip()}: a mass must be finite and >= 0")
        masses.append(m)
    return masses


@calibrate_app.command("live")
def live_cmd(
    rig: Annotated[
        str,
        typer.Option(
            "--rig", help="Rig file (TOML, docs/rig-files.md) or a shipped rig (sim, emulated)."
        ),
    ] = "sim",
    masses: Annotated[
        str, typer.Option("--masses", help="Masses to hang, in kg, comma separated (loading).")
    ] = TABLE_7_1_MASSES,
    unload: Annotated[
        bool,
        typer.Option(
            "--unload", help="Then take them off again (unloading series, second zero point)."
        ),
    ] = False,
    script: Annotated[
        Path | None,
        typer.Option(
            "--script",
            help="File of masses, one per line, optionally 'unloading' (instead of --masses).",
        ),
    ] = None,
    bar_m: Annotated[
        float, typer.Option("--bar-m", "--bar-length-m", help="Bar length L (m).")
    ] = 0.79,
    bar_angle_deg: Annotated[
        float, typer.Option("--bar-angle-deg", help="Bar angle from level under load (deg).")
    ] = 0.0,
    g_mps2: Annotated[float, typer.Option("--g", help="Local g (m/s2).")] = 9.8,
    u_mass_kg: UMass = 0.0,
    u_bar_length_m: UBarLength = 0.0,
    u_bar_angle_deg: UBarAngle = 0.0,
    u_g_mps2: UG = 0.0,
    operator_kind: Annotated[
        str | None,
        typer.Option(
            "--operator",
            help="scripted (the rig hangs the masses: simulated rigs) or console (prompts) "
            "\\[default: scripted on a simulated torque sensor, console on hardware].",
            show_default=False,
        ),
    ] = None,
    order: Order = 1,
    window_s: Annotated[
        float, typer.Option("--window-s", help="Settle window (s).")
    ] = DEFAULT_WINDOW_S,
    threshold_v: Annotated[
        float,
        typer.Option(
            "--threshold-v", help="Largest std of a settled window (V); above the sensor noise."
        ),
    ] = LIVE_THRESHOLD_V,
    max_wait_s: Annotated[
        float, typer.Option("--max-wait-s", help="Give up on a step that has not settled (s).")
    ] = 30.0,
    out: Annotated[
        Path | None,
        typer.Option(
            "--out",
            help="Calibration file to write \\[default: ./<sensor-id>-<date>-<time>.cal.json].",
            show_default=False,
        ),
    ] = None,
    no_write: NoWrite = False,
    force: Force = False,
    sensor_id: SensorId = "torque-sensor",
    operator_name: Annotated[
        str | None, typer.Option("--operator-name", help="Who calibrated \\[default: $USER].")
    ] = None,
    as_json: AsJson = False,
) -> None:
    """Run the dead-weight procedure on the rig's torque sensor, fit, write the file.

    Each step: the operator hangs the next mass (console: a prompt, Enter when it is on;
    scripted on a simulated rig: the simulated dead-weight fixture hangs it), the raw
    voltage is read through the driver until it has settled for two windows, and the
    step's last window is the point. Then the fit, its report and the calibration file, as
    `calibrate fit`. The motor is left as it is: clamp the output shaft and keep the drive
    disabled on a real rig.
    """
    if operator_kind not in (None, "scripted", "console"):
        _fail(f"--operator {operator_kind}: expected scripted or console")
    defaults = _point_defaults(
        "--bar-m",
        bar_length_m=bar_m,
        bar_angle_deg=bar_angle_deg,
        g_mps2=g_mps2,
        u_mass_kg=u_mass_kg,
        u_bar_length_m=u_bar_length_m,
        u_bar_angle_deg=u_bar_angle_deg,
        u_g_mps2=u_g_mps2,
    )
    if not (window_s > 0 and threshold_v > 0 and max_wait_s > window_s):
        _fail("--window-s and --threshold-v must be > 0, --max-wait-s longer than the window")
    stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    target = None if no_write else (out or Path(f"{sensor_id}-{stamp}.cal.json"))
    _check_out(target, force)
    try:
        if script is not None:
            loads = ScriptedOperator.from_file(script).loads
        else:
            up = _parse_masses(masses)
            loads = loading_unloading(up) if unload else loads_from(up)
    except PointsError as exc:
        _fail(str(exc))
        return
    try:
        the_rig = rigs.load(rig)
    except rigs.RigFileError as exc:
        _fail(str(exc))
        return
    try:
        sim_sensor = the_rig.sim_devices.get("torque_sensor")
        simulated = isinstance(sim_sensor, SimTorqueSensor)
        kind = operator_kind or ("scripted" if simulated else "console")
        if kind == "scripted" and not simulated:
            _fail(
                f"--operator scripted: {the_rig.source} has a real torque sensor and nobody to "
                "hang the masses; use --operator console"
            )
        fixture = (
            SimDeadWeightFixture(sim_sensor) if isinstance(sim_sensor, SimTorqueSensor) else None
        )
        base: Operator = ScriptedOperator(loads) if kind == "scripted" else ConsoleOperator(loads)
        hanger = _Hanger(base, fixture, bar_m, math.radians(bar_angle_deg), g_mps2)
        console.print(
            f"calibrate live on {the_rig.source}: {len(loads)} steps, bar {bar_m:g} m at "
            f"{bar_angle_deg:g} deg, g {g_mps2:g}, {kind} operator"
            + (", simulated dead-weight fixture mounted" if fixture is not None else "")
        )
        res, _t, _v, steps = run_procedure(
            _RigVoltage(the_rig),
            hanger,
            window_s=window_s,
            std_threshold_v=threshold_v,
            max_wait_s=max_wait_s,
            defaults=defaults,
        )
        if fixture is not None:
            fixture.dismount()
    finally:
        the_rig.close()
    if not as_json:
        ResultConsole().print(_steps_table(steps, res, window_s, threshold_v))
    points = list(res.points)
    source = f"calibrate live on {the_rig.source} ({len(points)} of {len(steps)} steps settled)"
    try:
        result = fit_points(points, order, source="live points")
    except PointsError as exc:
        _fail(f"{exc}; nothing written")
        return
    cal = from_fit(
        result,
        points,
        sensor_id=sensor_id,
        operator=operator_name or os.environ.get("USER", "unknown"),
        source=source,
    )
    if as_json:
        report = _json_report(cal, result, target)
        report["rejected_steps"] = [
            {"index": r.index, "mass_kg": r.step.mass_kg, "reason": r.reason} for r in res.rejected
        ]
        echo(json.dumps(report, indent=2))
    else:
        _print_fit(cal, result, points, target)
    if res.rejected:
        console.print(f"[bold yellow]warning:[/] {len(res.rejected)} steps did not settle")
    if target is not None:
        _write_all([(target, cal.save)])
        console.print(f"calibration {cal.id} written to {target}")


# The options that give PointDefaults' fields; the bar length's differs (fit: --bar-length-m,
# live: --bar-m) and is passed in.
_DEFAULT_OPTIONS = {
    "bar_angle_deg": "--bar-angle-deg",
    "g_mps2": "--g",
    "u_mass_kg": "--u-mass-kg",
    "u_bar_length_m": "--u-bar-length-m",
    "u_bar_angle_deg": "--u-bar-angle-deg",
    "u_g_mps2": "--u-g",
}


def _point_defaults(bar_option: str, **values: float) -> PointDefaults:
    """PointDefaults from the command's options, checked before any file or rig is touched.

    A bad value exits 2 naming the option (not the first CSV row or step that uses it).
    """
    defaults = PointDefaults(**values)
    try:
        defaults.check({**_DEFAULT_OPTIONS, "bar_length_m": bar_option})
    except PointsError as exc:
        _fail(str(exc))
    return defaults


def _write_all(outputs: Sequence[tuple[Path, Callable[[Path], None]]]) -> None:
    """Write every output or none: each to a partial file beside it, then all into place.

    Any write failing removes the partial files and exits 2, so a failed plot leaves no
    calibration file behind (and the reverse). The moves are renames in one folder.
    """
    partial = [(path.with_name(f".{path.stem}.partial{path.suffix}"), path) for path, _ in outputs]
    doing = None  # the output being written, for the message (not its partial file)
    try:
        for (tmp, path), (_, write) in zip(partial, outputs, strict=True):
            doing = path
            write(tmp)
        for tmp, path in partial:
            doing = path
            tmp.replace(path)
    except OSError as exc:
        for tmp, _ in partial:
            tmp.unlink(missing_ok=True)
        _fail(f"cannot write {doing}: {exc.strerror}")


def _check_out(target: Path | None, force: bool = False) -> None:
    if target is not None and (problem := output_problem("--out", target, (".json",), force=force)):
        _fail(problem)  # a calibration file is JSON, and never replaced unasked


def _load(path: Path) -> CalibrationFile:
    try:
        return load_calibration(path)
    except CalibrationFileError as exc:
        _fail(str(exc))
        raise  # unreachable: _fail exits


def _parse_date(text: str | None) -> dt.datetime | None:
    if text is None:
        return None
    try:
        when = dt.datetime.fromisoformat(text)
    except ValueError:
        _fail(f"--date {text!r}: not an ISO 8601 date, e.g. 2026-03-01 or 2026-03-01T14:00")
        raise
    return when if when.tzinfo else when.replace(tzinfo=dt.UTC)


def _meta(cal: CalibrationFile) -> dict[str, Any]:
    return {
        "sensor_id": cal.sensor_id,
        "operator": cal.operator,
        "created": cal.created,
        "source": cal.source,
        **cal.summary,
    }


def _json_report(cal: CalibrationFile, fit: FitResult, target: Path | None) -> dict[str, Any]:
    return {
        "id": cal.id,
        "file": None if target is None else str(target),
        **_meta(cal),
        **fit_summary(fit),
        "points": [p.to_dict() for p in cal.points],
    }


def _num(x: float, u: float | None = None, digits: int = 4) -> str:
    if not math.isfinite(x):
        return str(x)
    return f"{x:.{digits}g}" + ("" if u is None else f" ± {u:.2g}")


def _curve_text(coefficients: list[float]) -> str:
    terms = []
    for k in reversed(range(len(coefficients))):
        c = coefficients[k]
        power = "" if k == 0 else " V" if k == 1 else f" V^{k}"
        sign = "-" if c < 0 else "+"
        terms.append(f"{sign} {abs(c):.5g}{power}")
    text = " ".join(terms)
    return "T = " + (text[2:] if text.startswith("+") else "-" + text[2:]) + " (Nm)"


def _header_table(cal: CalibrationFile, path: Path | None) -> Table:
    table = Table(title="calibration", show_header=False)
    table.add_column("field")
    table.add_column("value")
    table.add_row("id", cal.id)
    if path is not None:
        table.add_row("file", str(path))
    table.add_row("sensor", cal.sensor_id)
    table.add_row("operator", cal.operator)
    table.add_row("created", cal.created)
    table.add_row("points", f"{len(cal.points)} from {cal.source or '-'}")
    return table


def _summary_table(s: dict[str, Any], order: int, points: Sequence[CalPoint]) -> Table:
    table = Table(title=f"order-{order} fit of torque against voltage")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    table.add_row("curve", _curve_text(s["coefficients"]))
    # Files written before the 95 % intervals were reported have no k95: shown without.
    k95s = s.get("k95_coefficients") or [None] * len(s["coefficients"])
    for k, (c, u, k95) in enumerate(zip(s["coefficients"], s["u_coefficients"], k95s, strict=True)):
        unit = "Nm" if k == 0 else f"Nm/V{k if k > 1 else ''}"
        label = f"c{k} (± u)" if k95 is None else f"c{k} (± u; 95 % interval ± {k95:.3g} u)"
        table.add_row(label, f"{_num(c, u, 6)} {unit}")
    table.add_row("zero (T = 0) voltage", f"{_num(s['zero_v'], s['u_zero_v'], 5)} V")
    table.add_row("sensitivity at zero", f"{_num(s['sensitivity_nm_per_v'], None, 5)} Nm/V")
    table.add_row("R²", f"{s['r_squared']:.6f}")
    table.add_row("standard error of estimate", f"{_num(s['residual_std_nm'])} Nm ({s['dof']} dof)")
    table.add_row("full scale (applied span)", f"{_num(s['full_scale_nm'])} Nm")
    table.add_row("non-linearity (best straight line)", f"{s['nonlinearity_pct_fs']:.3f} % FS")
    table.add_row("max |residual| of this fit", f"{s['max_residual_pct_fs']:.3f} % FS")
    u = s["expanded_uncertainty_k2_nm"]
    table.add_row("U (k = 2) of a reading at zero", f"{_num(u['at_zero'], None, 3)} Nm")
    table.add_row("U (k = 2) at full scale", f"{_num(u['at_full_scale'], None, 3)} Nm")
    u95 = s.get("expanded_uncertainty_95_nm")
    for where, key in (("at zero", "at_zero"), ("at full scale", "at_full_scale")):
        if u95 is not None:
            table.add_row(
                f"U95 (k = {u95['k_' + key]:.3g}) {where}", f"{_num(u95[key], None, 3)} Nm"
            )
    # The range the driver flags outside of; wider than the measured span where the fitted
    # voltage of the smallest or largest applied torque lies beyond it (docs/calibration.md).
    lo, hi = s["valid_range_v"]
    t_lo, t_hi = (round(float(t), 2) + 0.0 for t in poly.evaluate(s["coefficients"], [lo, hi]))
    table.add_row(
        "valid voltage range",
        f"{lo:.5g} - {hi:.5g} V (reads {t_lo:.2f} - {t_hi:.2f} Nm); outside: flagged",
    )
    v = [p.voltage_v for p in points]
    t = [p.torque_nm for p in points]
    table.add_row(
        "measured voltage span",
        f"{min(v):.5g} - {max(v):.5g} V (applied {min(t):.4g} - {max(t):.4g} Nm)",
    )
    h, z, m = s["hysteresis"], s["zero_return"], s["model_choice"]
    table.add_row(
        "hysteresis (unloading - loading)",
        "no unloading series"
        if h is None
        else f"{h['max_abs_nm']:.3g} Nm = {h['max_pct_fs']:.3f} % FS",
    )
    table.add_row(
        "zero return",
        "no second zero point"
        if z is None
        else f"{z['difference_v'] * 1e3:+.3g} mV = {z['difference_nm']:+.3g} Nm "
        f"({z['pct_fs']:.3f} % FS)",
    )
    table.add_row(
        "model suggestion",
        "fewer than 4 points"
        if m is None
        else f"order {m['suggested_order']} ({m['reason']}); AIC {m['aic_linear']:.4g} "
        f"linear, {m['aic_quadratic']:.4g} quadratic",
    )
    return table


def _print_fit(
    cal: CalibrationFile, fit: FitResult, points: list[CalPoint], target: Path | None
) -> None:
    out = ResultConsole()
    out.print(_header_table(cal, target))
    out.print(_summary_table(cal.summary, fit.order, points))
    labels = []
    for p in points:
        # A CSV row's origin ends with its line number; a live point's is "step N at T s".
        words = p.origin.split()
        labels.append(
            words[1] if len(words) > 1 and words[0] == "step" else words[-1] if words else ""
        )
    fitted = [float(t) for t in fit.torque_nm(list(fit.voltages_v))]
    out.print(_points_table(points, labels, fitted, list(fit.u_torques_nm), "line/step"))


def _points_table(
    points: Sequence[CalPoint],
    labels: Sequence[str],
    fitted_nm: Sequence[float],
    u_torques_nm: Sequence[float],
    label_column: str,
) -> Table:
    """The points (series, load, voltage and its std) with the fit's torque and residual."""
    table = Table(title="points and residuals")
    cols = (label_column, "series", "kg", "T [Nm]", "u(T)", "V", "std [mV]", "fit [Nm]", "resid.")
    for col in cols:
        table.add_column(escape(col), justify="right")  # "[mV]" would be markup
    for label, p, t_fit, u_t in zip(labels, points, fitted_nm, u_torques_nm, strict=True):
        table.add_row(
            label,
            p.series,
            "-" if p.mass_kg is None else f"{p.mass_kg:g}",
            f"{p.torque_nm:.4f}",
            f"{u_t:.2g}",
            f"{p.voltage_v:.4f}",
            "-" if p.voltage_std_v is None else f"{p.voltage_std_v * 1e3:.3g}",
            f"{t_fit:.4f}",
            f"{p.torque_nm - t_fit:+.4f}",
        )
    return table


def plot_fit(fit: FitResult, points: list[CalPoint], path: Path, title: str = "") -> None:
    """Draw the points, the fitted curve with its k = 2 band, and the residuals into a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    lo, hi = fit.valid_range_v
    v = np.linspace(lo, hi, 200)
    band = fit.expanded_uncertainty_nm(v)
    fig, (top, bottom) = plt.subplots(
        2, 1, sharex=True, figsize=(8, 7), constrained_layout=True, height_ratios=[3, 2]
    )
    top.plot(v, fit.torque_nm(v), color="C0", label=f"order-{fit.order} fit")
    top.fill_between(
        v,
        fit.torque_nm(v) - band,
        fit.torque_nm(v) + band,
        color="C0",
        alpha=0.2,
        label="U (k = 2) of a reading",
    )
    bottom.fill_between(v, -band, band, color="C0", alpha=0.2)
    bottom.axhline(0.0, color="C0", lw=1)
    for series, marker, colour in (("loading", "o", "C1"), ("unloading", "v", "C2")):
        idx = [i for i, p in enumerate(points) if p.series == series]
        if not idx:
            continue
        vs = [fit.voltages_v[i] for i in idx]
        top.plot(vs, [fit.torques_nm[i] for i in idx], marker, color=colour, label=series)
        bottom.plot(vs, [fit.residuals_nm[i] for i in idx], marker, color=colour)
    top.set_ylabel("torque [Nm]")
    top.legend()
    top.grid(alpha=0.3)
    top.set_title(title)
    bottom.set_xlabel("telemetry voltage [V]")
    bottom.set_ylabel("residual [Nm]")
    bottom.grid(alpha=0.3)
    fig.savefig(path, dpi=110)
    plt.close(fig)
