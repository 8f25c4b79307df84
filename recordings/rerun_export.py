"""Show a recording in Rerun: an .rrd file with a blueprint, and the viewer to open it.

rerun-sdk is an optional extra; it is imported only here, only when needed.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

from recordings.reader import Recording, read
from recordings.types import Event, EventKind, Metadata, RecordingError, SignalBlock

TIMELINE = "bench_time"
APPLICATION_ID = "harpoon-bench"
INSTALL_HINT = 'pip install "harpoon-bench[viewer]"'

# Entity groups of the blueprint, by channel unit or name.
_SPEED_UNITS = {"rpm", "rad/s", "1/min"}
_TORQUE_UNITS = {"Nm", "N m", "N·m"}
_VOLTAGE_UNITS = {"V", "mV"}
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


def display_problem() -> str:
    """Why a Rerun viewer cannot open a window here, or "" when it can (as far as we know).

    On Linux the viewer needs an X11 or Wayland display; without one it exits at once, and
    a stream spawned for it waits on a port nobody opens.
    """
    if not sys.platform.startswith("linux"):
        return ""
    env = os.environ
    if env.get("DISPLAY") or env.get("WAYLAND_DISPLAY") or env.get("WAYLAND_SOCKET"):
        return ""
    return "no display here (DISPLAY and WAYLAND_DISPLAY are unset): a viewer cannot open"


def entity_path(block: SignalBlock) -> str:
    """Return the entity a channel is shown as: /speeds, /torques, /voltages, /travel or
    /signals.

    The unit decides before the name: the torque sensor's voltage (``torque_v``, V) is a
    voltage, whatever its name says.
    """
    unit, name = block.unit, block.channel
    if unit in _SPEED_UNITS or "speed" in name:
        group = "speeds"
    elif unit in _VOLTAGE_UNITS:
        group = "voltages"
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
        rrb.TimeSeriesView(origin="/voltages", name="telemetry voltage"),
        rrb.TimeSeriesView(origin="/signals", name="other signals"),
    )
    return rrb.Blueprint(
        rrb.Horizontal(rrb.Vertical(*plots), side, column_shares=[3, 1]),
        rrb.TimePanel(state="expanded"),
        collapse_panels=False,
    )


# Rows per chunk sent: small enough that Rerun's encoder (its own threads) works on one
# chunk while Python decodes or slices the next, large enough that a call's cost is small.
CHUNK_ROWS = 32_768


class _Sender:
    """Channels into a Rerun stream saved to a file, in chunks as they arrive."""

    def __init__(self, rr: Any, out: Path, source: str) -> None:
        self.rr, self.out, self.source, self.chunk_rows = rr, out, source, CHUNK_ROWS
        self.rec: Any = None
        self.rows: dict[str, int] = {}
        self._pending: dict[str, tuple[list[np.ndarray], list[np.ndarray], int]] = {}

    def open(self, meta: Metadata) -> None:
        if self.rec is None:
            rid = _recording_id(meta, self.source)
            self.rec = self.rr.RecordingStream(APPLICATION_ID, recording_id=rid)
            self.rec.save(str(self.out), default_blueprint=blueprint(self.rr))

    def block(self, block: SignalBlock, meta: Metadata) -> None:
        """Take one block of a channel (any length); send whole chunks of it on.

        Until the run record is known (a recovered file carries it at the end) blocks are
        only collected: the stream's id comes from it.
        """
        if not len(block):
            return
        if meta.start_time_ns:
            self.open(meta)
        path = entity_path(block)
        ts, vs, n = self._pending.get(path, ([], [], 0))
        ts.append(block.t_ns)
        vs.append(block.values)
        n += len(block)
        if n < self.chunk_rows or self.rec is None:
            self._pending[path] = (ts, vs, n)
            return
        t, v = np.concatenate(ts), np.concatenate(vs)
        whole = n - n % self.chunk_rows
        for i in range(0, whole, self.chunk_rows):
            self._scalars(path, t[i : i + self.chunk_rows], v[i : i + self.chunk_rows])
        self._pending[path] = ([t[whole:]], [v[whole:]], n - whole) if whole < n else ([], [], 0)

    def finish(self, recording: Recording) -> dict[str, int]:
        """Send the rest of the channels, the states, the log and the results; flush."""
        self.open(recording.metadata)
        for path, (ts, vs, n) in self._pending.items():
            if n:
                self._scalars(path, np.concatenate(ts), np.concatenate(vs))
        self._pending.clear()
        rr, rec = self.rr, self.rec
        for kind, name in _STATE_KINDS.items():
            evs = [e for e in recording.events if e.kind == kind and np.isfinite(e.number)]
            if evs:
                t = np.array([e.t_ns for e in evs], np.int64)
                self._scalars(f"/states/{name}", t, np.array([e.number for e in evs]))
        self.rows.update(_log(rec, rr, recording.events))
        for path, t, v in _result_series(recording):
            rec.log(path, rr.SeriesPoints(names=path.rsplit("/", 1)[-1]), static=True)
            self._scalars(path, t, v)
        table = _results_table(recording)
        if table:
            rec.log(
                "/results/table",
                rr.TextDocument(table, media_type=rr.MediaType.MARKDOWN),
                static=True,
            )
            self.rows["/results/table"] = 1
        rec.flush()
        return self.rows

    def close(self, *, failed: bool = False) -> None:
        """Disconnect; after a failure, remove the half-written file."""
        if self.rec is not None:
            self.rec.disconnect()
            if failed:
                self.out.unlink(missing_ok=True)

    def _scalars(self, path: str, t_ns: np.ndarray, values: np.ndarray) -> None:
        self.rows[path] = self.rows.get(path, 0) + _scalars(self.rec, self.rr, path, t_ns, values)


def export_rrd(recording: Recording, out: str | Path) -> dict[str, int]:
    """Write a loaded recording as an .rrd file with the blueprint; return rows per entity."""
    sender = _Sender(require_rerun(), Path(out), str(recording.path))
    try:
        for block in recording.channels():
            sender.block(block, recording.metadata)
        rows = sender.finish(recording)
    except BaseException:
        sender.close(failed=True)
        raise
    sender.close()
    return rows


def convert(path: str | Path, out: str | Path) -> tuple[Recording, dict[str, int]]:
    """Read an MCAP recording and write it as .rrd, sending chunks while the file is read.

    Rerun encodes and writes in threads of its own, so the decoding of the MCAP file and
    the writing of the .rrd overlap. Returns the recording (as ``read`` gives it) and the
    rows per entity. A file that is not a recording raises RecordingError, and no .rrd is
    left behind.
    """
    out = Path(out)
    sender = _Sender(require_rerun(), out, str(path))
    try:
        recording = read(path, on_block=sender.block)
        rows = sender.finish(recording)
    except BaseException:
        sender.close(failed=True)  # no half-written .rrd of a file that was not one
        raise
    sender.close()
    return recording, rows


def spawn_viewer(rrd: Path) -> subprocess.Popen[bytes]:
    """Open an .rrd in a Rerun viewer process of its own (it outlives this command)."""
    require_rerun()
    return subprocess.Popen(
        [sys.executable, "-m", "rerun", str(rrd)],
        stdin=subprocess.DEVNULL,
        start_new_session=True,
    )


def _recording_id(m: Metadata, fallback: str) -> str:
    return f"{m.host or 'run'}-{m.start_time_ns}" if m.start_time_ns else fallback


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


def _result_series(recording: Recording) -> list[tuple[str, np.ndarray, np.ndarray]]:
    res = recording.results
    out = []
    for name in sorted({k for r in res for k in r.values}):
        pts = [(r.t_ns, r.values[name]) for r in res if name in r.values]
        t = np.array([p[0] for p in pts], np.int64)
        out.append((f"/results/values/{name}", t, np.array([p[1] for p in pts])))
    return out


def _results_table(recording: Recording) -> str:
    res = recording.results
    if not res:
        return ""
    names = sorted({k for r in res for k in r.values})
    units = {k: u for r in res for k, u in r.units.items() if u}
    head = ["engagement", *(f"{n} [{units[n]}]" if n in units else n for n in names), "verdict"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in res:
        verdict = {None: "-", True: "pass", False: f"fail: {r.reason}"}[r.passed]
        cells = [f"{r.values[n]:.6g}" if n in r.values else "" for n in names]
        lines.append("| " + " | ".join([str(r.engagement), *cells, verdict]) + " |")
    return "\n".join(lines)
