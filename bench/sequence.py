"""Sequence files: the engagement cycle, the sweep of conditions, limits, pass/fail criteria.

A sequence file (TOML, docs/sequences.md) says how each engagement is done (the steps of
the cycle and their settings), which conditions to run (sweeps over motor speed, speed
difference, direction, brake setting and repeats, optionally shuffled with a seed), the
limits the run is watched against (warning, alarm and trip levels) and what an engagement
must meet to pass. Validation errors name the file and the key; nothing is clipped silently.
"""

from __future__ import annotations

import itertools
import math
import random
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, model_validator

from bench.tomlfile import FileModel, FromList, parse_model, read_text

SHIPPED = ("thesis-rig",)
DEFAULT = "thesis-rig"
Direction = Literal["sleeve-faster", "sleeve-slower"]


class SequenceFileError(ValueError):
    """A sequence file that cannot be used; the message names the file and the key."""


class Steps(FileModel):
    """Settings of the engagement cycle, in the order the steps run.

    spin_up -> wait_stable -> release -> set_dspeed -> arm -> fire -> detect -> hold ->
    cool_down, then the next condition (docs/sequences.md says what each one does).
    """

    spin_up_timeout_s: float = Field(10.0, gt=0)
    stable_tolerance_rpm: float = Field(2.0, gt=0)
    stable_settle_s: float = Field(0.3, ge=0)
    stable_timeout_s: float = Field(5.0, gt=0)
    release_s: float = Field(0.15, gt=0)
    dspeed_tolerance_rpm: float = Field(1.0, gt=0)
    dspeed_settle_s: float = Field(0.1, ge=0)
    dspeed_window_s: float = Field(0.05, gt=0, le=1)
    dspeed_timeout_s: float = Field(3.0, gt=0)
    arm_s: float = Field(0.02, ge=0)
    detect_timeout_s: float = Field(1.0, gt=0)
    lock_tolerance_rpm: float = Field(3.0, gt=0)
    lock_confirm_s: float = Field(0.02, gt=0)
    hold_s: float = Field(0.3, ge=0)
    cool_down_s: float = Field(0.2, ge=0)
    recover_dspeed_rpm: float = Field(20.0, gt=0)
    stop_ramp_timeout_s: float = Field(10.0, gt=0)

    @model_validator(mode="after")
    def _window(self) -> Steps:
        if self.dspeed_window_s > self.dspeed_settle_s + self.arm_s + 1e-12:
            raise ValueError(
                f"dspeed_window_s: {self.dspeed_window_s:g} s must not exceed dspeed_settle_s "
                f"+ arm_s = {self.dspeed_settle_s + self.arm_s:g} s: the difference recorded "
                "at firing is the mean of the settled readings"
            )
        return self


def _check_brake(v: float | None) -> None:
    if v is not None and not (math.isfinite(v) and v >= 0.0):
        raise ValueError(
            f"brake_field_current_a: {v!r} must be a field current of 0 A or more (finite)"
        )


class Conditions(FileModel):
    """Conditions of every engagement unless a sweep states its own.

    brake_field_current_a: the eddy-current brake's field current (A). The operator sets
    it on the rig (the bench has no brake device); on a simulated rig the plant's brake
    takes it. None: not stated (a simulated rig keeps its plant's parameter).
    """

    brake_field_current_a: float | None = None

    @model_validator(mode="after")
    def _values(self) -> Conditions:
        _check_brake(self.brake_field_current_a)
        return self


class Sweep(FileModel):
    """Conditions: every combination of the lists, each repeated ``repeats`` times."""

    motor_rpm: list[float] = Field(min_length=1)
    dspeed_rpm: list[float] = Field(min_length=1)
    direction: list[Direction] = Field(default=["sleeve-faster"], min_length=1)
    brake_field_current_a: list[float] | None = Field(None, min_length=1)  # else [conditions]
    repeats: int = Field(1, ge=1, le=1000)

    @model_validator(mode="after")
    def _values(self) -> Sweep:
        for v in self.motor_rpm:
            if not (math.isfinite(v) and 0.0 < v <= 9000.0):
                raise ValueError(f"motor_rpm: {v!r} must be in (0, 9000] rpm")
        for v in self.dspeed_rpm:
            if not (math.isfinite(v) and 0.0 < v <= 500.0):
                raise ValueError(
                    f"dspeed_rpm: {v!r} must be in (0, 500] rpm (the sign is 'direction')"
                )
        for b in self.brake_field_current_a or []:
            _check_brake(b)
        return self


class Order(FileModel):
    """Run the conditions in file order, or shuffled with a seed."""

    randomize: bool = False
    seed: int = 0


class Limit(FileModel):
    """Warning, alarm and trip levels of one quantity (any may be left out)."""

    warning: float | None = None
    alarm: float | None = None
    trip: float | None = None

    @model_validator(mode="after")
    def _ordered(self) -> Limit:
        levels = [v for v in (self.warning, self.alarm, self.trip) if v is not None]
        for v in levels:
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{v!r}: levels must be positive numbers")
        if levels != sorted(levels):
            raise ValueError(
                f"levels must rise: warning <= alarm <= trip, got {self.warning}, "
                f"{self.alarm}, {self.trip}"
            )
        return self


class Limits(FileModel):
    """Limits on what the run measures (absolute values)."""

    motor_speed_rpm: Limit = Limit(warning=2500.0, alarm=3000.0, trip=3500.0)
    shaft_torque_nm: Limit = Limit(warning=40.0, alarm=45.0, trip=50.0)
    engaging_time_s: Limit = Limit(warning=0.5, alarm=0.8)
    telemetry_stale_s: Limit = Limit(warning=0.005, alarm=0.02, trip=0.05)
    valve_response_s: Limit = Limit(warning=0.1, alarm=0.15, trip=0.3)


class Criteria(FileModel):
    """What one engagement must meet to pass."""

    must_engage: bool = True
    torque_peak_nm: Annotated[tuple[float, float], FromList] | None = None  # the band [low, high]
    max_engaging_time_s: float | None = Field(None, gt=0)

    @model_validator(mode="after")
    def _band(self) -> Criteria:
        if self.torque_peak_nm is not None:
            lo, hi = self.torque_peak_nm
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
                raise ValueError(f"torque_peak_nm: {self.torque_peak_nm!r} must be [low, high]")
        return self


class SequenceInfo(FileModel):
    name: str = Field(min_length=1)
    description: str = ""


class SequenceFile(FileModel):
    """A whole sequence file."""

    sequence: SequenceInfo
    steps: Steps = Steps()
    conditions: Conditions = Conditions()
    sweep: list[Sweep] = Field(min_length=1)
    order: Order = Order()
    limits: Limits = Limits()
    criteria: Criteria = Criteria()


@dataclass(frozen=True, slots=True)
class Condition:
    """One engagement to run: its index in the expanded sweep and its conditions."""

    index: int
    motor_rpm: float
    dspeed_rpm: float
    direction: Direction
    repeat: int
    brake_field_current_a: float | None = None  # A; None: not stated

    @property
    def signed_dspeed_rpm(self) -> float:
        """Output side minus motor side: > 0 with the sleeve faster."""
        return self.dspeed_rpm if self.direction == "sleeve-faster" else -self.dspeed_rpm


@dataclass(frozen=True, slots=True)
class Sequence:
    """A validated sequence, where it came from, and its text (for the recording)."""

    spec: SequenceFile
    source: str
    text: str

    @property
    def name(self) -> str:
        """The sequence's name."""
        return self.spec.sequence.name

    def conditions(self) -> list[Condition]:
        """The sweep expanded into engagements, in run order (shuffled if asked, seeded).

        The brake setting is the outermost of a sweep's lists: each setting's conditions
        run together.
        """
        raw: list[tuple[float, float, Direction, int, float | None]] = []
        default_brake = self.spec.conditions.brake_field_current_a
        for sw in self.spec.sweep:
            brakes: list[float | None] = [default_brake]
            if sw.brake_field_current_a is not None:
                brakes = [*sw.brake_field_current_a]
            for b, n, dn, direction in itertools.product(
                brakes, sw.motor_rpm, sw.dspeed_rpm, sw.direction
            ):
                raw += [(n, dn, direction, r, b) for r in range(sw.repeats)]
        if self.spec.order.randomize:
            random.Random(self.spec.order.seed).shuffle(raw)
        return [Condition(i, n, dn, d, r, b) for i, (n, dn, d, r, b) in enumerate(raw)]


def brake_settings(conditions: list[Condition]) -> list[float]:
    """The brake field currents the conditions state, each once, ascending."""
    return sorted({b for c in conditions if (b := c.brake_field_current_a) is not None})


def resolve(sequence: str | Path | None) -> tuple[str, str]:
    """(text, source) of a sequence file path, a shipped name, or the default."""
    name = DEFAULT if sequence is None else sequence
    return read_text(
        name, package="bench.sequences", shipped=SHIPPED, kind="sequence", error=SequenceFileError
    )


def parse(text: str, source: str) -> Sequence:
    """Validate a sequence file's text; SequenceFileError names the source and the key."""
    spec, _ = parse_model(text, source, SequenceFile, SequenceFileError)
    return Sequence(spec, source, text)


def load(sequence: str | Path | None = None) -> Sequence:
    """Read and validate a sequence (file path, shipped name, or the default)."""
    text, source = resolve(sequence)
    return parse(text, source)
