"""Study files: a base scenario, the factors to vary, how to sample them, what to keep.

A study file (TOML, docs/studies.md) names a base scenario (the fields of
``sim.Scenario``) and base parameter overrides (the sections of ``sim.Params``), then
the factors: dotted paths such as ``synchronizer.k_rg``, ``synchronizer.k_rg[0]``,
``control.dspeed_rpm`` or ``scenario.motor_rpm``, each with a list of values or a range.
Sampling is a full grid, a Latin hypercube or uniform random points, with a seed. The
expansion into points is deterministic: the same file gives the same points, in the same
order, on every machine. Validation errors name the file and the key.
"""

from __future__ import annotations

import dataclasses
import difflib
import hashlib
import itertools
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import (
    Field,
    field_validator,
    model_validator,
)

from bench.tomlfile import FileModel, FromList, parse_model, read_text
from sim import ParameterError, Params, Scenario
from sim import layout as L
from sim.params import SECTIONS, override

SHIPPED = (
    "spring-bilateral",
    "spring-unilateral",
    "chamfer-angle",
    "motor-inertia",
    "speed-difference",
    "torque-profile",
    "sobol-bilateral",
    "prong-alignment",
    "prong-alignment-rig",
)
GRID_LIMIT = 1_000_000

# Scenario fields a factor may set (params has factors of its own).
SCENARIO_FIELDS = tuple(f.name for f in dataclasses.fields(Scenario) if f.name != "params")
_SCENARIO_TYPES = {f.name: str(f.type) for f in dataclasses.fields(Scenario)}


def _scenario_type_problem(key: str, value: Any) -> str:
    """What is wrong with a [scenario] value's type ("" if nothing): no value is coerced."""
    want = _SCENARIO_TYPES.get(key, "")
    number = isinstance(value, int | float) and not isinstance(value, bool)
    ok = {
        "float": number,
        "int": isinstance(value, int) and not isinstance(value, bool),
        "bool": isinstance(value, bool),
        "str": isinstance(value, str),
        "tuple[int, ...]": isinstance(value, list | tuple)
        and all(isinstance(v, int) and not isinstance(v, bool) for v in value),
    }.get(want, True)
    if ok:
        return ""
    what = {"float": "a number", "int": "an integer", "bool": "true or false", "str": "a string"}
    return f"scenario.{key} = {value!r}: must be {what.get(want, 'a list of gears (integers)')}"


# Metrics: the keys of Result.summary() for the whole run, and each SHIFT phase's own.
RUN_METRICS = (
    "torque_peak_nm",
    "max_jerk_mps3",
    "engaging_time_s",
    "shift_time_s",
    "dspeed_rpm",
    "engaged",
)
PHASE_METRICS = tuple(
    f"phases.{ph}.{key}"
    for ph in ("I", "II", "III", "IV", "V")
    for key in ("torque_peak_nm", "max_jerk_mps3", "duration_s", "complete")
)
METRICS = RUN_METRICS + PHASE_METRICS
DEFAULT_METRICS = ("torque_peak_nm", "max_jerk_mps3", "engaging_time_s", "shift_time_s")
VEHICLE_CHANNELS = tuple(name for name, _ in L.CHANNELS)
RIG_CHANNELS = tuple(name for name, _, _ in L.RIG_CHANNELS)
CHANNELS = (*VEHICLE_CHANNELS, *(c for c in RIG_CHANNELS if c not in VEHICLE_CHANNELS))


class StudyFileError(ValueError):
    """A study file that cannot be used; the message names the file and the key."""


def _param_factor_names() -> dict[str, int | None]:
    """Every parameter path a factor may name, with the tuple length of tuple fields."""
    params = Params()
    names: dict[str, int | None] = {}
    for section in SECTIONS:
        for f in dataclasses.fields(getattr(params, section)):
            value = getattr(getattr(params, section), f.name)
            if isinstance(value, tuple):
                names[f"{section}.{f.name}"] = len(value)
                for i in range(len(value)):
                    names[f"{section}.{f.name}[{i}]"] = None
            elif isinstance(value, int | float):
                names[f"{section}.{f.name}"] = None
    return names


PARAM_FACTORS = _param_factor_names()
FACTOR_NAMES = tuple(f"scenario.{n}" for n in SCENARIO_FIELDS) + tuple(PARAM_FACTORS)


def known_factors_text() -> str:
    """The factor names, for error messages and --help."""
    return ", ".join(FACTOR_NAMES)


Value = float | int | bool | str | list[int]


class Factor(FileModel):
    """One factor: a list of values, or a range [low, high] (``steps`` levels on a grid)."""

    name: str
    values: list[Value] | None = Field(None, min_length=1)
    range: Annotated[tuple[float, float], FromList] | None = None
    steps: int | None = Field(None, ge=1, le=GRID_LIMIT)
    log: bool = False

    @model_validator(mode="after")
    def _check(self) -> Factor:
        if self.name not in FACTOR_NAMES:
            close = difflib.get_close_matches(self.name, FACTOR_NAMES, n=3)
            hint = f" (did you mean {', '.join(close)}?)" if close else ""
            raise ValueError(
                f"unknown factor {self.name!r}{hint}; known factors: {known_factors_text()}"
            )
        if (self.values is None) == (self.range is None):
            raise ValueError(f"{self.name}: give exactly one of 'values' or 'range'")
        if self.values is not None and self.name.startswith("scenario."):
            for v in self.values:  # as strict as a [scenario] value: none is coerced
                problem = _scenario_type_problem(self.name.removeprefix("scenario."), v)
                if problem:
                    raise ValueError(f"factor {problem}")
        if self.range is not None:
            lo, hi = self.range
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"{self.name}: range {list(self.range)} must be finite")
            if not lo < hi:
                raise ValueError(f"{self.name}: range {list(self.range)} is empty; need low < high")
            if self.log and lo <= 0.0:
                raise ValueError(f"{self.name}: a log range needs low > 0, got {lo}")
            if self.steps == 1:  # a grid of one point over a range is its low end only
                raise ValueError(
                    f"{self.name}: steps = 1 over range {list(self.range)} would run the low "
                    f"end only; give steps >= 2, or values = [{lo:g}] for one value"
                )
        elif self.steps is not None or self.log:
            raise ValueError(f"{self.name}: 'steps' and 'log' go with 'range', not 'values'")
        return self

    @property
    def continuous(self) -> bool:
        """A range: sampled anywhere between its bounds by LHS, random and Sobol."""
        return self.range is not None

    def levels(self) -> list[Any]:
        """The grid levels: the values, or ``steps`` points over the range (ends included)."""
        if self.values is not None:
            return [_plain(v) for v in self.values]
        assert self.range is not None
        lo, hi = self.range
        n = self.steps or 0
        grid = np.geomspace(lo, hi, n) if self.log else np.linspace(lo, hi, n)
        return [float(v) for v in grid]

    def at(self, u: float) -> Any:
        """The factor's value at u in [0, 1): a place in the range, or one of the values."""
        if self.values is not None:
            return _plain(self.values[min(int(u * len(self.values)), len(self.values) - 1)])
        assert self.range is not None
        lo, hi = self.range
        if self.log:
            return float(math.exp(math.log(lo) + u * (math.log(hi) - math.log(lo))))
        return float(lo + u * (hi - lo))


def _plain(v: Any) -> Any:
    if isinstance(v, list):
        return tuple(v)
    if isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    return v


class Sampling(FileModel):
    """How the factors become points."""

    method: Literal["grid", "lhs", "random"] = "grid"
    points: int | None = Field(None, ge=1)
    seed: int = 0

    @model_validator(mode="after")
    def _points(self) -> Sampling:
        if self.method != "grid" and self.points is None:
            raise ValueError(f"points: method {self.method!r} needs the number of points")
        return self


class Outputs(FileModel):
    """What to keep of each point: metrics in the table, channels in an NPZ per point."""

    metrics: list[str] = Field(default_factory=lambda: list(DEFAULT_METRICS), min_length=1)
    channels: list[str] = Field(default_factory=list)

    @field_validator("metrics")
    @classmethod
    def _metrics(cls, metrics: list[str]) -> list[str]:
        for m in metrics:
            if m not in METRICS:
                raise ValueError(f"unknown metric {m!r}; known: {', '.join(METRICS)}")
        if len(set(metrics)) != len(metrics):
            raise ValueError("a metric is listed twice")
        return metrics

    @field_validator("channels")
    @classmethod
    def _channels(cls, channels: list[str]) -> list[str]:
        for c in channels:
            if c not in CHANNELS:
                raise ValueError(f"unknown channel {c!r}; known: {', '.join(CHANNELS)}")
        return channels


class StudyInfo(FileModel):
    name: str = Field(min_length=1, pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""


class StudyFile(FileModel):
    """A whole study file."""

    study: StudyInfo
    scenario: dict[str, Any] = Field(default_factory=dict)
    params: dict[str, dict[str, Any]] = Field(default_factory=dict)
    factor: list[Factor] = Field(min_length=1)
    sampling: Sampling = Sampling()
    outputs: Outputs = Outputs()

    @model_validator(mode="after")
    def _factors(self) -> StudyFile:
        seen: set[str] = set()
        for f in self.factor:
            # k_rg and k_rg[0] set the same number: one of them would silently win.
            base = f.name.split("[")[0]
            for key in (f.name, base):
                if key in seen:
                    raise ValueError(f"factor {f.name!r}: set twice (also as {key!r} or an item)")
            seen.add(f.name)
            if f.name != base:
                seen.add(base)
            else:
                seen.update(f"{base}[{i}]" for i in range(PARAM_FACTORS.get(base) or 0))
        for key, value in self.scenario.items():
            if key not in SCENARIO_FIELDS:
                raise ValueError(
                    f"scenario.{key}: unknown field; known: {', '.join(SCENARIO_FIELDS)}"
                )
            problem = _scenario_type_problem(key, value)
            if problem:
                raise ValueError(problem)
        # The rig's channels are not the vehicle's (sim.layout.RIG_CHANNELS): a channel the
        # topology has not got would be missing from every point's NPZ.
        if any(f.name == "scenario.topology" for f in self.factor):
            # Every point must have them: the channels both topologies have.
            where = "both topologies (scenario.topology is a factor)"
            known: tuple[str, ...] = tuple(c for c in VEHICLE_CHANNELS if c in RIG_CHANNELS)
        else:
            topology = str(self.scenario.get("topology", "vehicle"))
            where = f"the {topology} topology"
            known = RIG_CHANNELS if topology == "rig" else VEHICLE_CHANNELS
        for c in self.outputs.channels:
            if c not in known:
                raise ValueError(
                    f"outputs.channels: {c!r} is not a channel of {where}; "
                    f"its channels: {', '.join(known)}"
                )
        return self


@dataclass(frozen=True, slots=True)
class Point:
    """One point of the study: its index and the value of each factor, in factor order."""

    index: int
    values: tuple[Any, ...]


@dataclass(frozen=True, slots=True)
class Study:
    """A validated study, where it came from, and its text."""

    spec: StudyFile
    source: str
    text: str

    @property
    def name(self) -> str:
        """The study's name."""
        return self.spec.study.name

    @property
    def factors(self) -> list[Factor]:
        """The factors, in file order."""
        return list(self.spec.factor)

    @property
    def factor_names(self) -> list[str]:
        """The factors' names, in file order."""
        return [f.name for f in self.spec.factor]

    @property
    def seed(self) -> int:
        """The sampling seed."""
        return self.spec.sampling.seed

    def fingerprint(self) -> str:
        """Hash of what decides the points and the rows (not the comments or the layout)."""
        canon = json.dumps(self.spec.model_dump(mode="json"), sort_keys=True)
        return hashlib.sha256(canon.encode()).hexdigest()[:16]

    def grid_size(self) -> int:
        """Number of points a full grid would have."""
        return math.prod(len(f.levels()) for f in self.spec.factor)

    def size(self) -> int:
        """Number of points the sampling gives."""
        s = self.spec.sampling
        return self.grid_size() if s.method == "grid" else int(s.points or 0)

    def points(self) -> list[Point]:
        """Expand the factors into points, in index order (deterministic for a given file)."""
        s = self.spec.sampling
        if s.method == "grid":
            levels = [f.levels() for f in self.spec.factor]
            return [Point(i, tuple(v)) for i, v in enumerate(itertools.product(*levels))]
        d = len(self.spec.factor)
        n = int(s.points or 0)
        if s.method == "lhs":
            from scipy.stats import qmc

            u = qmc.LatinHypercube(d=d, rng=np.random.default_rng(s.seed)).random(n)
        else:
            u = np.random.default_rng(s.seed).random((n, d))
        return [
            Point(i, tuple(f.at(float(u[i, j])) for j, f in enumerate(self.spec.factor)))
            for i in range(n)
        ]

    def scenario(self, values: tuple[Any, ...] = ()) -> Scenario:
        """The base scenario with the factors set to ``values`` (raises ParameterError)."""
        return build_scenario(self.spec, dict(zip(self.factor_names, values, strict=False)))

    def check(self, allow_large: bool = False) -> None:
        """Check what the schema cannot: sizes, and every factor value on the base scenario."""
        if self.spec.sampling.method == "grid":
            for f in self.spec.factor:
                if f.range is not None and f.steps is None:
                    raise StudyFileError(
                        f"{self.source}: factor {f.name}: a range on a grid needs 'steps'"
                    )
            n = self.grid_size()
            if n > GRID_LIMIT and not allow_large:
                raise StudyFileError(
                    f"{self.source}: the grid has {n:,} points (over {GRID_LIMIT:,}); "
                    "pass --yes to run it anyway, or use sampling.method = 'lhs'"
                )
        try:
            self.scenario()
        except (ParameterError, TypeError, ValueError) as exc:
            raise StudyFileError(f"{self.source}: base scenario: {exc}") from None
        base = dict.fromkeys(self.factor_names)
        for f in self.spec.factor:
            probes = f.levels() if f.values is not None else list(f.range or ())
            for v in probes:
                try:
                    build_scenario(self.spec, {**base, f.name: v}, only=f.name)
                except (ParameterError, TypeError, ValueError) as exc:
                    raise StudyFileError(
                        f"{self.source}: factor {f.name}: value {_text(v)}: {exc}"
                    ) from None


def _text(v: Any) -> str:
    return "-".join(str(int(g)) for g in v) if isinstance(v, tuple) else repr(v)


def build_scenario(spec: StudyFile, values: dict[str, Any], only: str | None = None) -> Scenario:
    """The base scenario with factor values applied (``only``: just that one factor)."""
    scen: dict[str, Any] = dict(spec.scenario)
    sections: dict[str, dict[str, Any]] = {k: dict(v) for k, v in spec.params.items()}
    base_params = override(Params(), sections, "[params]") if sections else Params()
    over: dict[str, dict[str, Any]] = {}
    for name, v in values.items():
        if v is None or (only is not None and name != only):
            continue
        head, _, field = name.partition(".")
        if head == "scenario":
            scen[field] = v
            continue
        if "[" in field:
            field, idx = field[:-1].split("[")
            current = over.get(head, {}).get(field)
            if current is None:
                current = list(getattr(getattr(base_params, head), field))
            current[int(idx)] = v
            over.setdefault(head, {})[field] = current
        elif PARAM_FACTORS.get(name):
            # A scalar on a per-gear tuple (k_rg, ring_phase_rad, gear_ratios): every gear.
            over.setdefault(head, {})[field] = [v] * int(PARAM_FACTORS[name] or 0)
        else:
            over.setdefault(head, {})[field] = v
    params = override(base_params, over, "factors") if over else base_params
    if "gears" in scen:
        scen["gears"] = tuple(int(g) for g in scen["gears"])
    return Scenario(**scen, params=params)


def resolve(study: str | Path) -> tuple[str, str]:
    """(text, source) of a study file path or a shipped study's name."""
    return read_text(
        study,
        package="bench.studies",
        shipped=SHIPPED,
        kind="study",
        kinds="studies",
        error=StudyFileError,
    )


def _label(loc: list[Any], data: dict[str, Any]) -> list[Any]:
    if len(loc) >= 2 and loc[0] == "factor" and isinstance(loc[1], int):
        return [f"factor[{loc[1]}]{_factor_label(data, loc[1])}", *loc[2:]]
    return loc


def parse(text: str, source: str) -> Study:
    """Validate a study file's text; StudyFileError names the source and the key."""
    spec, _ = parse_model(text, source, StudyFile, StudyFileError, _label)
    return Study(spec, source, text)


def _factor_label(data: dict[str, Any], i: int) -> str:
    try:
        return f" ({data['factor'][i]['name']})"
    except (KeyError, IndexError, TypeError):
        return ""


def load(study: str | Path, allow_large: bool = False) -> Study:
    """Read, validate and check a study (file path or shipped name)."""
    text, source = resolve(study)
    s = parse(text, source)
    s.check(allow_large)
    return s
