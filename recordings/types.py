"""The stream the bench emits: signal blocks, events, result rows, and the run's provenance.

Recording, viewing and replay share these types: a recorder is a listener on a stream of
them, replay is an iterator of them. Time is int64 nanoseconds of the bench clock.
"""

from __future__ import annotations

import json
import math
import os
import socket
import subprocess
import time
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from enum import StrEnum
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt


class RecordingError(Exception):
    """A file that cannot be read as a harpoon-bench recording (the message names the file)."""


@dataclass(frozen=True, slots=True, eq=False)
class SignalBlock:
    """Samples of one channel: per-sample bench-clock times and values.

    A driver returns one per tick; the recorder merges them into blocks of about 100 ms; the
    reader returns one per channel holding the whole run. ``plant`` marks the simulated
    plant's true state (sleeve travel, stage, ring speeds), which no sensor on a real rig
    sees; it is recorded on its own topic prefix.
    """

    channel: str
    unit: str
    t_ns: npt.NDArray[np.int64]
    values: npt.NDArray[np.float64]
    plant: bool = False

    def __post_init__(self) -> None:
        t = np.asarray(self.t_ns)
        v = np.asarray(self.values)
        if t.dtype != np.int64:
            if t.size and not np.issubdtype(t.dtype, np.integer):
                raise TypeError(
                    f"SignalBlock {self.channel!r}: t_ns must be integer nanoseconds, "
                    f"got dtype {t.dtype}"
                )
            t = t.astype(np.int64)
        if v.dtype != np.float64:
            v = v.astype(np.float64)
        if t.ndim != 1 or v.ndim != 1 or t.shape != v.shape:
            raise ValueError(
                f"SignalBlock {self.channel!r}: t_ns and values must be 1-D of one length, "
                f"got shapes {t.shape} and {v.shape}"
            )
        if not self.channel or self.channel.startswith("/"):
            raise ValueError(
                f"SignalBlock channel {self.channel!r}: a non-empty name not starting with '/'"
            )
        object.__setattr__(self, "t_ns", t)
        object.__setattr__(self, "values", v)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SignalBlock):
            return NotImplemented
        return (
            (self.channel, self.unit, self.plant) == (other.channel, other.unit, other.plant)
            and np.array_equal(self.t_ns, other.t_ns)
            # bit for bit: NaN equals NaN, -0.0 differs from 0.0
            and self.values.tobytes() == other.values.tobytes()
        )

    __hash__ = None  # type: ignore[assignment]

    @property
    def topic(self) -> str:
        """MCAP topic of this channel."""
        return signal_topic(self.channel, self.plant)


def signal_topic(channel: str, plant: bool = False) -> str:
    """Return the MCAP topic of a channel: ``/signals/<channel>``, or ``/plant/<channel>``."""
    return ("/plant/" if plant else "/signals/") + channel


class EventKind(StrEnum):
    """What an event reports."""

    step = "step"  # sequencer step entered (name: step name, number: step index)
    phase = "phase"  # SHIFT phase I-V entered (value: roman numeral, number: 1-5)
    stage = "stage"  # synchronizer stage 0-6 entered (number: stage)
    warning = "warning"  # a limit's warning level crossed (name: limit, number: measured value)
    alarm = "alarm"
    trip = "trip"  # a trip level crossed: the run goes to the safe state
    operator = "operator"  # an operator action (name: action, e.g. "ctrl-c", "sigterm")
    fault = "fault"  # a device reported a fault
    info = "info"  # anything else worth a line in the log


@dataclass(frozen=True, slots=True)
class Event:
    """One state change or notice at a bench-clock time.

    ``number`` is the numeric form for plotting (stage index, phase number, step index, the
    measured value of a limit) and NaN where there is none.
    """

    t_ns: int
    kind: EventKind
    name: str
    value: str = ""
    number: float = math.nan
    detail: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_ns", int(self.t_ns))
        object.__setattr__(self, "kind", EventKind(self.kind))
        object.__setattr__(self, "number", float(self.number))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Event):
            return NotImplemented
        a = (self.t_ns, self.kind, self.name, self.value, self.detail)
        b = (other.t_ns, other.kind, other.name, other.value, other.detail)
        same_number = self.number == other.number or (
            math.isnan(self.number) and math.isnan(other.number)
        )
        return a == b and same_number

    def __hash__(self) -> int:
        return hash((self.t_ns, self.kind, self.name, self.value, self.detail))


@dataclass(frozen=True, slots=True)
class ResultRow:
    """One engagement's result: named scalar fields with their units, and the verdict.

    ``values`` holds conditions and measurements alike (``speed_rpm``, ``dspeed_rpm``,
    ``torque_peak_nm``, ``engaging_time_s``, ...); ``units`` maps each to its unit.
    ``passed`` is None when no limits were checked; ``reason`` says why it failed.
    """

    t_ns: int
    engagement: int
    values: Mapping[str, float]
    units: Mapping[str, str] = field(default_factory=dict)
    passed: bool | None = None
    reason: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_ns", int(self.t_ns))
        values = {str(k): float(v) for k, v in self.values.items()}
        extra = set(self.units) - set(values)
        if extra:
            raise ValueError(
                f"ResultRow {self.engagement}: units for unknown fields {sorted(extra)}"
            )
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "units", {k: str(self.units.get(k, "")) for k in values})

    def __hash__(self) -> int:
        return hash((self.t_ns, self.engagement))


class RunState(StrEnum):
    """How a run stands or ended.

    ``unfinished`` is never written: the reader reports it for a file whose writer did not
    finish it (killed, power loss), whatever status the file last recorded.
    """

    running = "running"
    completed = "completed"
    aborted = "aborted"
    tripped = "tripped"
    crashed = "crashed"
    unfinished = "unfinished"


@dataclass(frozen=True, slots=True)
class RunStatus:
    """The run status record: state, why, and the bench-clock time it was set."""

    state: RunState
    reason: str = ""
    t_ns: int | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "state", RunState(self.state))

    def to_record(self) -> dict[str, str]:
        """Encode as an MCAP metadata record's string map."""
        rec = {"state": self.state.value, "reason": self.reason}
        if self.t_ns is not None:
            rec["t_ns"] = str(self.t_ns)
        rec["wall_time_ns"] = str(time.time_ns())
        return rec

    @classmethod
    def from_record(cls, rec: Mapping[str, str]) -> RunStatus:
        """Decode an MCAP metadata record's string map."""
        t = rec.get("t_ns")
        return cls(RunState(rec["state"]), rec.get("reason", ""), int(t) if t else None)


@dataclass(frozen=True, slots=True)
class Metadata:
    """Provenance of a run, stored as the ``harpoon.run`` metadata record.

    File fields hold the path as given; the file's content goes in as an attachment
    (``Recorder.attach``). ``model_parameters`` is text (JSON or TOML) so it stays readable
    with the plain ``mcap`` tool. ``start_time_ns`` is wall-clock Unix time; ``t0_ns`` the
    bench-clock time the run started. ``channels`` maps the topic of every channel the run
    will record to its unit: the recorder declares them at the start, and the reader lists
    a channel that is absent or empty under problems.
    """

    software_version: str = ""
    git_revision: str = ""
    rig_file: str = ""
    sequence_file: str = ""
    calibration: str = ""
    model_parameters: str = ""
    backend: str = ""
    seed: int | None = None
    host: str = ""
    start_time_ns: int = 0
    t0_ns: int = 0
    channels: Mapping[str, str] = field(default_factory=dict)
    extra: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def for_this_process(cls, **kwargs: Any) -> Metadata:
        """Fill software version, git revision, host and start time; the rest from kwargs."""
        defaults: dict[str, Any] = {
            "software_version": _software_version(),
            "git_revision": _git_revision(),
            "host": socket.gethostname(),
            "start_time_ns": time.time_ns(),
        }
        defaults.update(kwargs)
        return cls(**defaults)

    def to_record(self) -> dict[str, str]:
        """Encode as an MCAP metadata record's string map (extra keys as ``extra.<key>``)."""
        rec: dict[str, str] = {}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name == "extra":
                rec.update({f"extra.{k}": str(x) for k, x in v.items()})
            elif f.name == "channels":
                rec[f.name] = json.dumps(dict(v))
            else:
                rec[f.name] = "" if v is None else str(v)
        return rec

    @classmethod
    def from_record(cls, rec: Mapping[str, str]) -> Metadata:
        """Decode an MCAP metadata record's string map; unknown keys go to ``extra``."""
        kw: dict[str, Any] = {}
        extra: dict[str, str] = {}
        names = {f.name for f in fields(cls)} - {"extra"}
        for k, v in rec.items():
            if k in names:
                kw[k] = v
            else:
                extra[k.removeprefix("extra.")] = v
        for k in ("start_time_ns", "t0_ns"):
            if k in kw:
                kw[k] = int(kw[k] or 0)
        if "seed" in kw:
            kw["seed"] = int(kw["seed"]) if kw["seed"] else None
        if "channels" in kw:
            channels = json.loads(kw["channels"] or "{}")
            if not isinstance(channels, dict) or not all(
                isinstance(v, str) for v in channels.values()
            ):
                raise ValueError("channels: not a JSON object of topic to unit")
            kw["channels"] = channels
        return cls(**kw, extra=extra)

    def to_json(self) -> dict[str, Any]:
        """Return the fields as a JSON-able dict."""
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d["channels"] = dict(self.channels)
        d["extra"] = dict(self.extra)
        return d


Sample = SignalBlock | Event | ResultRow
"""One item of the bench's stream."""


def _software_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("harpoon-bench")
    except PackageNotFoundError:
        return "unknown"


def _git_revision(root: Path | None = None, built: Path | None = None) -> str:
    """The software's git revision (``+dirty`` if modified), or "" when it is not known.

    Run from a checkout (an editable install, the tests): the checkout's own revision, but
    only when the package's folder is the top of that work tree, so that an installed copy
    in a virtual environment inside some repository never reports that repository's.
    Installed with `pip install .`: the revision setup.py wrote into the package at build
    time (recordings/_revision.txt).
    """
    root = (root or Path(__file__).resolve().parent.parent).resolve()
    env = {**os.environ, "GIT_OPTIONAL_LOCKS": "0"}
    try:
        top = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--show-toplevel"],
            capture_output=True, text=True, timeout=5, env=env,
        )  # fmt: skip
        if top.returncode == 0 and Path(top.stdout.strip()).resolve() == root:
            out = subprocess.run(
                ["git", "-C", str(root), "describe", "--always", "--dirty", "--abbrev=12"],
                capture_output=True, text=True, timeout=5, env=env,
            )  # fmt: skip
            if out.returncode == 0:
                return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    built = built or Path(__file__).resolve().parent / "_revision.txt"
    try:
        return built.read_text(encoding="utf-8").strip()
    except OSError:
        return ""


def dumps_params(params: Any) -> str:
    """Serialise model parameters (a dataclass tree or mapping) as JSON text for Metadata."""
    import dataclasses

    def default(o: Any) -> Any:
        if dataclasses.is_dataclass(o) and not isinstance(o, type):
            return dataclasses.asdict(o)
        if isinstance(o, np.ndarray):
            return o.tolist()
        if isinstance(o, np.generic):
            return o.item()
        return str(o)

    return json.dumps(params, default=default, sort_keys=True)
