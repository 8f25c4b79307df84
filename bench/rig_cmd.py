"""`harpoon-bench rig check [RIG]`: exercise each device of a rig and print its health."""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Annotated

import typer
from rich.console import Console
from rich.table import Table

from bench import rig as rigmod
from bench.term import ResultConsole, echo, error_text
from drivers.base import ValveState
from drivers.errors import DeviceError

console = Console(stderr=True, soft_wrap=True)


@dataclass(frozen=True, slots=True)
class CheckRow:
    """One device's verdict."""

    device: str
    backend: str
    ok: bool
    detail: str


def _run(r: rigmod.Rig, seconds: float, until: Callable[[], bool] | None = None) -> float | None:
    """Tick the rig for up to seconds, reading the sensors each tick; time until() held."""
    clock = r.clock
    t0 = clock.now_ns()
    end = t0 + round(seconds * 1e9)
    t = t0
    while t < end:
        t += clock.tick_ns
        clock.wait_until(t)
        r.service()
        r.encoder.read()
        r.torque_sensor.read()
        if until is not None and until():
            return (clock.now_ns() - t0) * 1e-9
    return None


def check(r: rigmod.Rig, *, speed_step_rpm: float = 300.0) -> list[CheckRow]:
    """Exercise valve, motor, encoder and torque sensor; one row per device."""
    rows: list[CheckRow] = []
    b = r.backends

    try:
        times = []
        for state, act in (
            (ValveState.RELEASE, r.valve.release),
            (ValveState.ENGAGE, r.valve.engage),
            (ValveState.RELEASE, r.valve.release),
        ):
            act()
            dt = _run(r, 0.5, lambda s=state: r.valve.sensed() == s)  # type: ignore[misc]
            if dt is None:
                raise DeviceError("valve", f"sensed {r.valve.sensed()} 0.5 s after {state}")
            times.append(f"{state} {dt * 1e3:.0f} ms")
        rows.append(CheckRow("valve", b["valve"], True, ", ".join(times)))
    except DeviceError as e:
        rows.append(CheckRow("valve", b["valve"], False, str(e)))

    try:
        m = r.motor
        s0 = m.read().speed_rpm
        if not math.isfinite(s0):
            _run(r, 0.01)
            s0 = m.read().speed_rpm
        m.enable()
        parts = []
        for target in (s0 + speed_step_rpm, s0):
            m.set_speed_rpm(target)
            dt = _run(r, 2.0, lambda tg=target: abs(m.read().speed_rpm - tg) < 20.0)  # type: ignore[misc]
            if dt is None:
                raise DeviceError(
                    "motor", f"at {m.read().speed_rpm:.0f} rpm 2 s after {target:.0f}"
                )
            shown = 0.0 if abs(target) < 0.5 else target  # no "-0 rpm"
            parts.append(f"{shown:.0f} rpm in {dt * 1e3:.0f} ms")
        m.disable()
        st = m.read()
        if st.fault:
            raise DeviceError("motor", f"fault 0x{st.fault_code:04x}")
        rows.append(CheckRow("motor", b["motor"], True, ", ".join(parts)))
    except (DeviceError, ValueError) as e:
        rows.append(CheckRow("motor", b["motor"], False, str(e)))
        try:
            r.motor.disable()
        except DeviceError:
            pass

    try:
        _run(r, 0.05)
        h = r.encoder.health()
        sp = r.encoder.speed_rpm
        ok = h.ok and h.glitch_count == 0 and math.isfinite(sp)
        rows.append(
            CheckRow(
                "encoder",
                b["encoder"],
                ok,
                f"{h.samples} samples, {r.encoder.counts} counts, {sp:.1f} rpm, "
                f"{h.dropout_count} dropouts, {h.glitch_count} glitches"
                + ("" if not h.stale else ", STALE"),
            )
        )
    except DeviceError as e:
        rows.append(CheckRow("encoder", b["encoder"], False, str(e)))

    try:
        _run(r, 0.01)
        r.clock.wait_until(r.clock.now_ns() + r.clock.tick_ns)
        # The tick's block may still be on the wire (emulated I/O unit): wait for it, briefly.
        deadline = time.monotonic() + 0.1
        while True:
            r.service()
            blk = r.torque_sensor.read()
            if len(blk) or time.monotonic() > deadline:
                break
            time.sleep(0.001)
        h = r.torque_sensor.health()
        tq = float(blk.torque_nm[-1]) if len(blk) else math.nan
        rows.append(
            CheckRow(
                "torque_sensor",
                b["torque_sensor"],
                h.ok and h.samples > 0,
                f"{h.samples} samples, last {tq:.2f} Nm, {h.out_of_range_count} out of range, "
                f"{h.dropout_count} dropouts" + ("" if not h.stale else ", STALE"),
            )
        )
    except DeviceError as e:
        rows.append(CheckRow("torque_sensor", b["torque_sensor"], False, str(e)))
    return rows


def register(app: typer.Typer) -> None:
    """Add the `rig` command group to the CLI."""
    rig_app = typer.Typer(help="Rig files: check the devices a rig names.", no_args_is_help=True)

    @rig_app.command("check")
    def check_cmd(
        rig: Annotated[
            str, typer.Argument(help="Rig file, or a shipped rig: sim (default), emulated.")
        ] = "sim",
        as_json: Annotated[bool, typer.Option("--json", help="Print the table as JSON.")] = False,
    ) -> None:
        """Exercise each device (motor speed step, valve cycle, encoder, torque sensor)."""
        try:
            r = rigmod.load(rig)
        except rigmod.RigFileError as e:
            console.print(error_text(e))
            raise typer.Exit(2) from None
        except DeviceError as e:
            console.print(error_text(f"{rig}: {e}"))
            raise typer.Exit(1) from None
        with r:
            rows = check(r)
        if as_json:
            echo(
                json.dumps(
                    {"rig": r.name, "source": r.source, "devices": [asdict(x) for x in rows]}
                )
            )
        else:
            t = Table(title=f"rig check: {r.name} ({r.source})")
            for col in ("device", "backend", "status", "detail"):
                t.add_column(col)
            for x in rows:
                t.add_row(x.device, x.backend, "[green]ok[/]" if x.ok else "[red]FAIL[/]", x.detail)
            ResultConsole().print(t)
        if not all(x.ok for x in rows):
            raise typer.Exit(1)

    app.add_typer(rig_app, name="rig")
