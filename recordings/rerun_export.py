"""Show a recording in Rerun: an .rrd file with a blueprint, and the viewer to open it.

rerun-sdk is an optional extra; it is imported only here, only when needed.
"""

from __future__ import annotations

import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from recordings.reader import Recording
from recordings.types import Event, EventKind, RecordingError, SignalBlock

TIMELINE = "bench_time"
APPLICATION_ID = "harpoon-bench"
INSTALL_HINT = 'pip install "harpoon-bench[viewer]"'

# Entity groups of the blueprint, by channel unit or name.
_SPEED_UNITS = {"rpm", "rad/s", "1/min"}
_TORQUE_UNITS = {"Nm", "N m", "N·m"}
_TRAVEL_UNITS = {"mm", "m"}
_STATE_KINDS = {EventKind.step: "step", EventKind.phase: "phase", EventKind.stage: "stage"}
_LEVELS = {
    EventKind.warning: "WARN",
    EventKind.alarm: "WARN",
    EventKind.trip: "ERROR",
    EventKind.fault: "ERROR",
    EventKind.operator: "INFO",
}


def require_rerun() -> ModuleType:
    """Import rerun, or raise RecordingError saying how to install it."""
    try:
        import rerun
    except ImportError:
        raise RecordingError(
            f"Rerun is not installed; the viewer is an optional extra: {INSTALL_HINT}"
        ) from None
    return rerun


def entity_path(block: SignalBlock) -> str:
    """Return the entity a channel is shown as: /speeds, /torques, /travel or /signals."""
    unit, name = block.unit, block.channel
    if unit in _SPEED_UNITS or "speed" in name:
        group = "speeds"
    elif unit in _TORQUE_UNITS or "torque" in name:
        group = "torques"
    elif unit in _TRAVEL_UNITS or "travel" in name:
        group = "travel"
    else:
        group = "signals"
    return f"/{group}/{'plant/' if block.plant else ''}{name}"


def blueprint(rr: Any) -> Any:
    """Return the layout: speeds, torques, travel and states stacked on one timeline."""
    rrb = rr.blueprint
    plots = [
        rrb.TimeSeriesView(origin="/speeds", name="speeds"),
        rrb.TimeSeriesView(origin="/torques", name="torques"),
        rrb.TimeSeriesView(origin="/travel", name="sleeve travel"),
        rrb.TimeSeriesView(origin="/states", name="sequencer step, SHIFT phase, stage"),
        rrb.TimeSeriesView(origin="/results/values", name="engagement results"),
    ]
    side = rrb.Vertical(
        rrb.TextDocumentView(origin="/results/table", name="results"),
        rrb.TextLogView(origin="/log", name="events"),
        rrb.TimeSeriesView(origin="/signals", name="other signals"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*plots), side, column_shares=[3, 1]),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


def send(rec: Any, rr: Any, recording: Recording) -> dict[str, int]:
    """Send a loaded recording into a Rerun stream in columns; return rows per entity."""
    rows: dict[str, int] = {}
    for block in recording.channels():
        if len(block):
            rows[entity_path(block)] = _scalars(
                rec, rr, entity_path(block), block.t_ns, block.values
            )
    for kind, name in _STATE_KINDS.items():
        evs = [e for e in recording.events if e.kind == kind and np.isfinite(e.number)]
        if evs:
            t = np.array([e.t_ns for e in evs], np.int64)
            rows[f"/states/{name}"] = _scalars(
                rec, rr, f"/states/{name}", t, np.array([e.number for e in evs])
            )
    rows.update(_log(rec, rr, recording.events))
    rows.update(_results(rec, rr, recording))
    return rows


def export_rrd(recording: Recording, out: str | Path) -> dict[str, int]:
    """Write the recording as an .rrd file with the blueprint; return rows per entity."""
    rr = require_rerun()
    out = Path(out)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=_recording_id(recording))
    try:
        rec.save(str(out), default_blueprint=blueprint(rr))
        rows = send(rec, rr, recording)
        rec.flush()
    finally:
        rec.disconnect()
    return rows


def spawn_viewer(rrd: Path) -> subprocess.Popen[bytes]:
    """Open an .rrd in a Rerun viewer process of its own (it outlives this command)."""
    require_rerun()
    return subprocess.Popen(
        [sys.executable, "-m", "rerun", str(rrd)],
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )


def _recording_id(recording: Recording) -> str:
    m = recording.metadata
    return f"{m.host or 'run'}-{m.start_time_ns}" if m.start_time_ns else str(recording.path)


def _time(rr: Any, t_ns: np.ndarray) -> Any:
    return rr.TimeColumn(TIMELINE, duration=np.asarray(t_ns, np.int64).view("timedelta64[ns]"))


def _scalars(rec: Any, rr: Any, path: str, t_ns: np.ndarray, values: np.ndarray) -> int:
    rec.send_columns(path, indexes=[_time(rr, t_ns)], columns=rr.Scalars.columns(scalars=values))
    return len(t_ns)


def _log(rec: Any, rr: Any, events: Iterable[Event]) -> dict[str, int]:
    evs = list(events)
    if not evs:
        return {}
    text = [
        " ".join(x for x in (e.kind.value, e.name, e.value, e.detail) if x)
        + ("" if not np.isfinite(e.number) or e.kind in _STATE_KINDS else f" ({e.number:g})")
        for e in evs
    ]
    level = [_LEVELS.get(e.kind, "INFO") for e in evs]
    t = np.array([e.t_ns for e in evs], np.int64)
    rec.send_columns(
        "/log", indexes=[_time(rr, t)], columns=rr.TextLog.columns(text=text, level=level)
    )
    return {"/log": len(evs)}


def _results(rec: Any, rr: Any, recording: Recording) -> dict[str, int]:
    rows: dict[str, int] = {}
    res = recording.results
    if not res:
        return rows
    names = sorted({k for r in res for k in r.values})
    for name in names:
        pts = [(r.t_ns, r.values[name]) for r in res if name in r.values]
        t = np.array([p[0] for p in pts], np.int64)
        path = f"/results/values/{name}"
        rec.log(path, rr.SeriesPoints(names=name), static=True)
        rows[path] = _scalars(rec, rr, path, t, np.array([p[1] for p in pts]))
    units = {k: u for r in res for k, u in r.units.items() if u}
    head = ["engagement", *(f"{n} [{units[n]}]" if n in units else n for n in names), "verdict"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in res:
        verdict = {None: "-", True: "pass", False: f"fail: {r.reason}"}[r.passed]
        cells = [f"{r.values[n]:.6g}" if n in r.values else "" for n in names]
        lines.append("| " + " | ".join([str(r.engagement), *cells, verdict]) + " |")
    rec.log(
        "/results/table",
        rr.TextDocument("\n".join(lines), media_type=rr.MediaType.MARKDOWN),
        static=True,
    )
    rows["/results/table"] = 1
    return rows
