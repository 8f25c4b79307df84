"""The live procedure against a stand-in rig whose sensor has a hidden gain and offset."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest

from calibration import PointsError, fit_points
from calibration.live import Load, ScriptedOperator, loads_from, run_procedure

GAIN, ZERO = 24.7, 2.013  # hidden from the procedure
RATE_HZ = 2000.0
BLOCK = 20  # samples per read: a 10 ms bench tick


@dataclass
class DeadWeightRig:
    """A bar on the sensor shaft: the voltage swings to the new load and settles."""

    noise_v: float = 0.0005
    tau_s: float = 0.25
    swing_v: float = 0.03
    rng: np.random.Generator = field(default_factory=lambda: np.random.default_rng(7))
    t_s: float = 0.0
    target_v: float = ZERO
    start_v: float = ZERO
    t_load_s: float = 0.0

    def hang(self, mass_kg: float) -> None:
        self.start_v = float(self.voltage(self.t_s))
        self.target_v = ZERO + mass_kg * 9.8 * 0.79 / GAIN
        self.t_load_s = self.t_s

    def voltage(self, t: np.ndarray | float) -> np.ndarray:
        age = np.asarray(t) - self.t_load_s
        decay = np.exp(-age / self.tau_s)
        swing = self.swing_v * decay * np.sin(2 * np.pi * 2.0 * age)
        return np.asarray(self.target_v + (self.start_v - self.target_v) * decay + swing)

    def read_voltage(self) -> tuple[np.ndarray, np.ndarray]:
        t = self.t_s + np.arange(1, BLOCK + 1) / RATE_HZ
        self.t_s = float(t[-1])
        return t, self.voltage(t) + self.noise_v * self.rng.standard_normal(BLOCK)


@dataclass
class RigOperator:
    rig: DeadWeightRig
    script: ScriptedOperator

    def next_load(self) -> Load | None:
        load = self.script.next_load()
        if load is not None and load.mass_kg is not None:
            self.rig.hang(load.mass_kg)
        return load


def test_live_procedure_recovers_the_hidden_gain_and_offset() -> None:
    rig = DeadWeightRig()
    masses = [0, 1, 2, 3, 4, 5, 6]
    loads = loads_from(masses) + loads_from(masses[::-1][1:], "unloading")
    res, t, v, steps = run_procedure(
        rig, RigOperator(rig, ScriptedOperator(loads)), window_s=0.5, std_threshold_v=0.002
    )
    assert not res.rejected
    assert len(res.points) == 13 and len(steps) == 13
    assert t.size == v.size and np.all(np.diff(t) > 0)
    # Each step ends soon after it settled: not the 30 s maximum.
    assert t[-1] < 13 * 5.0
    fit = fit_points(list(res.points))
    assert abs(fit.coefficients[1] - GAIN) <= 2 * fit.u_coefficients[1]
    assert abs(fit.zero_v - ZERO) <= 2 * fit.u_zero_v
    assert fit.hysteresis is not None and fit.hysteresis.max_abs_nm < 0.05
    assert fit.zero_return is not None and abs(fit.zero_return.difference_nm) < 0.05


def test_a_step_that_never_settles_times_out_as_rejected() -> None:
    rig = DeadWeightRig(tau_s=1e6)  # the bar keeps swinging
    res, *_ = run_procedure(
        rig, RigOperator(rig, ScriptedOperator(loads_from([0, 1]))), window_s=0.5, max_wait_s=3.0
    )
    assert len(res.rejected) == 2 and not res.points
    assert res.rejected[0].reason.startswith("not settled")


def test_scripted_operator_file(tmp_path: Path) -> None:
    path = tmp_path / "masses.txt"
    path.write_text("# masses\n0\n2.5\n\n2.5 unloading  # back down\n0 unloading\n")
    op = ScriptedOperator.from_file(path)
    assert [(ld.mass_kg, ld.series) for ld in op.loads] == [
        (0.0, "loading"),
        (2.5, "loading"),
        (2.5, "unloading"),
        (0.0, "unloading"),
    ]
    for text, message in (
        ("x\n", "line 1: 'x' is not a mass"),
        ("-1\n", "line 1: mass -1"),
        ("1 down\n", "line 1: expected"),
        ("# none\n", "no masses"),
    ):
        path.write_text(text)
        with pytest.raises(PointsError, match=message):
            ScriptedOperator.from_file(path)


def test_console_operator_prompts_and_stops_on_q_or_end_of_input() -> None:
    from calibration.live import ConsoleOperator, loading_unloading

    loads = loading_unloading([0, 2.5, 5])
    assert [(ld.mass_kg, ld.series) for ld in loads] == [
        (0.0, "loading"), (2.5, "loading"), (5.0, "loading"),
        (2.5, "unloading"), (0.0, "unloading"),
    ]  # fmt: skip
    asked: list[str] = []
    answers = iter(["", "", "q"])

    def ask(prompt: str) -> str:
        asked.append(prompt)
        return next(answers)

    op = ConsoleOperator(loads, ask=ask)
    assert op.next_load() == loads[0] and op.next_load() == loads[1]
    assert op.next_load() is None  # "q": the operator stops early
    assert asked[1] == "step 2/5 (loading): hang 2.5 kg, press Enter (q to stop) "

    def eof(_prompt: str) -> str:
        raise EOFError

    assert ConsoleOperator(loads, ask=eof).next_load() is None
