"""The live dead-weight procedure: an operator loads the bar, the sensor's samples settle.

Hardware-neutral: the voltage comes from any ``VoltageSource`` (the torque-sensor driver's
raw voltage on the rig, a simulated sensor in tests) and the loads from any ``Operator``
(a console prompt in the CLI, ``ScriptedOperator`` from a file of masses for unattended
runs). Each step waits until the signal has been settled for ``hold_s`` or ``max_wait_s``
has passed, then the whole stream goes through ``settle_points``, so a live run and an
offline run of the same samples give the same points.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
import numpy.typing as npt

from calibration.points import SERIES, PointDefaults, PointsError, Series
from calibration.settle import (
    DEFAULT_STD_THRESHOLD_V,
    DEFAULT_WINDOW_S,
    SettleResult,
    Step,
    settle_points,
)

FloatArray = npt.NDArray[np.float64]


class VoltageSource(Protocol):
    """Raw sensor voltage: the samples (times in s, volts) since the last call."""

    def read_voltage(self) -> tuple[FloatArray, FloatArray]:
        """Return (t_s, voltage_v) of the samples since the last call (may be empty)."""
        ...


@dataclass(frozen=True, slots=True)
class Load:
    """What the operator has put on the bar: a mass or a known torque, and the series."""

    mass_kg: float | None = None
    known_torque_nm: float | None = None
    series: Series = "loading"


class Operator(Protocol):
    """Whoever changes the load: return the next load once it is on, None when done."""

    def next_load(self) -> Load | None:
        """Put the next load on (or prompt for it) and return it; None ends the procedure."""
        ...


@dataclass
class ScriptedOperator:
    """An operator reading its loads from a list (unattended runs, tests)."""

    loads: list[Load]
    _i: int = field(default=0, repr=False)

    def next_load(self) -> Load | None:
        """Return the next scripted load."""
        if self._i >= len(self.loads):
            return None
        self._i += 1
        return self.loads[self._i - 1]

    @classmethod
    def from_file(cls, path: Path | str) -> ScriptedOperator:
        """Read loads, one per line: a mass in kg, optionally followed by the series.

        ``#`` starts a comment. Example: ``0``, ``2.5``, ``2.5 unloading``.
        """
        path = Path(path)
        try:
            lines = path.read_text(encoding="utf-8").splitlines()
        except OSError as exc:
            raise PointsError(f"{path}: cannot read ({exc.strerror})") from None
        loads = []
        for n, line in enumerate(lines, 1):
            words = line.split("#", 1)[0].split()
            if not words:
                continue
            try:
                mass = float(words[0])
            except ValueError:
                raise PointsError(f"{path} line {n}: {words[0]!r} is not a mass in kg") from None
            series = words[1] if len(words) > 1 else "loading"
            if not np.isfinite(mass) or mass < 0:
                raise PointsError(f"{path} line {n}: mass {words[0]} must be finite and >= 0")
            if series not in SERIES or len(words) > 2:
                raise PointsError(
                    f"{path} line {n}: expected 'MASS [loading|unloading]', got {line.strip()!r}"
                )
            loads.append(Load(mass_kg=mass, series=series))
        if not loads:
            raise PointsError(f"{path}: no masses")
        return cls(loads)


@dataclass
class ConsoleOperator:
    """An operator at the rig: prompt for each load, wait for Enter ("q" stops early).

    ``ask`` shows a prompt and returns the answer (``input`` by default); the loads come
    from a list, as for ``ScriptedOperator``, so the prompts say exactly what to hang.
    """

    loads: list[Load]
    ask: Callable[[str], str] = input
    _i: int = field(default=0, repr=False)

    def next_load(self) -> Load | None:
        """Prompt for the next load; return it once the operator confirms it is on."""
        if self._i >= len(self.loads):
            return None
        load = self.loads[self._i]
        what = (
            f"hang {load.mass_kg:g} kg"
            if load.mass_kg is not None
            else f"apply {load.known_torque_nm:g} Nm"
        )
        step = f"step {self._i + 1}/{len(self.loads)} ({load.series})"
        try:
            answer = self.ask(f"{step}: {what}, press Enter (q to stop) ")
        except EOFError:
            return None
        if answer.strip().lower() in ("q", "quit"):
            return None
        self._i += 1
        return load


def run_procedure(
    source: VoltageSource,
    operator: Operator,
    *,
    window_s: float = DEFAULT_WINDOW_S,
    std_threshold_v: float = DEFAULT_STD_THRESHOLD_V,
    hold_s: float | None = None,
    max_wait_s: float = 30.0,
    defaults: PointDefaults | None = None,
    max_empty_reads: int = 100_000,
) -> tuple[SettleResult, FloatArray, FloatArray, list[Step]]:
    """Run the dead-weight steps; return the settled points and the raw stream with marks.

    A step ends once the signal has been settled (every ``window_s`` window within
    ``std_threshold_v``) for ``hold_s`` (default three windows), or after ``max_wait_s`` of
    sensor time; unsettled steps come back as rejected, with the reason.
    """
    hold = 3 * window_s if hold_s is None else hold_s
    ts: list[FloatArray] = []
    vs: list[FloatArray] = []
    steps: list[Step] = []
    while (load := operator.next_load()) is not None:
        seg_t, seg_v = _collect(
            source, window_s, std_threshold_v, hold, max_wait_s, max_empty_reads
        )
        if seg_t.size == 0:
            continue
        steps.append(
            Step(
                t_s=float(seg_t[0]),
                mass_kg=load.mass_kg,
                known_torque_nm=load.known_torque_nm,
                series=load.series,
            )
        )
        ts.append(seg_t)
        vs.append(seg_v)
    t = np.concatenate(ts) if ts else np.zeros(0)
    v = np.concatenate(vs) if vs else np.zeros(0)
    result = settle_points(
        t, v, steps, window_s=window_s, std_threshold_v=std_threshold_v, defaults=defaults
    )
    return result, t, v, steps


def _collect(
    source: VoltageSource,
    window_s: float,
    threshold: float,
    hold_s: float,
    max_wait_s: float,
    max_empty_reads: int,
) -> tuple[FloatArray, FloatArray]:
    t_parts: list[FloatArray] = []
    v_parts: list[FloatArray] = []
    empty = 0
    next_check = 0.0
    while empty < max_empty_reads:
        t, v = source.read_voltage()
        if t.size == 0:
            empty += 1
            continue
        empty = 0
        t_parts.append(np.asarray(t, dtype=np.float64))
        v_parts.append(np.asarray(v, dtype=np.float64))
        elapsed = float(t_parts[-1][-1] - t_parts[0][0])
        if elapsed >= max_wait_s:
            break
        if elapsed < next_check:
            continue
        # Checking a quarter window apart keeps the cost linear in the step's samples.
        next_check = elapsed + window_s / 4
        seg_t, seg_v = np.concatenate(t_parts), np.concatenate(v_parts)
        t_parts, v_parts = [seg_t], [seg_v]
        res = settle_points(
            seg_t,
            seg_v,
            [Step(float(seg_t[0]), 0.0)],
            window_s=window_s,
            std_threshold_v=threshold,
        )
        if (
            res.points
            and elapsed - res.settle_time_s[0] >= hold_s
            and _no_drift(seg_t, seg_v, window_s)
        ):
            break
    if not t_parts:
        return np.zeros(0), np.zeros(0)
    return np.concatenate(t_parts), np.concatenate(v_parts)


def _no_drift(t: FloatArray, v: FloatArray, window_s: float) -> bool:
    """Whether the last window has stopped moving: its two halves agree within noise.

    A std below the threshold is not enough on its own: the tail of a ring-down (or of a
    creeping load) can sit well inside it yet bias the window's mean by more than the
    fit's own uncertainty. So the step also waits until the halves' means differ by less
    than three standard errors of that difference.
    """
    last = v[t >= t[-1] - window_s]
    n = last.size // 2
    if n < 2:
        return True
    a, b = last[:n], last[-n:]
    se = math.sqrt(a.var(ddof=1) / n + b.var(ddof=1) / n)
    return abs(a.mean() - b.mean()) <= 3.0 * se


def loads_from(masses: Iterable[float], series: Series = "loading") -> list[Load]:
    """Return loads for a list of masses (kg) in one series."""
    return [Load(mass_kg=float(m), series=series) for m in masses]


def loading_unloading(masses: Iterable[float]) -> list[Load]:
    """Return the masses as a loading series, then back down (largest not repeated) to zero.

    The unloading series ends with a second zero point (zero return) when the masses start
    with one.
    """
    up = [float(m) for m in masses]
    return loads_from(up) + loads_from(up[::-1][1:], "unloading")
