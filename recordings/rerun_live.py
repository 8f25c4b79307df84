"""A live Rerun view of a run: a listener on the bench's sample stream, like the Recorder.

`harpoon-bench run --view` tees the stream into this: each signal block, event and result
goes to a spawned viewer as it comes, on the same entities and blueprint as the export of
a finished recording (recordings.rerun_export), so the live view and the file look alike.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from recordings.rerun_export import (
    _STATE_KINDS,
    APPLICATION_ID,
    TIMELINE,
    blueprint,
    entity_path,
    require_rerun,
)
from recordings.types import Event, EventKind, ResultRow, Sample, SignalBlock

FLUSH_TIMEOUT_S = 2.0  # for the live stream's last data when the run is over

_LEVEL = {EventKind.warning: "WARN", EventKind.alarm: "WARN", EventKind.trip: "ERROR",
          EventKind.fault: "ERROR"}  # fmt: skip


class LiveView:
    """Stream samples to a Rerun viewer (spawned) or, for headless use, to an .rrd file."""

    def __init__(self, *, save: str | Path | None = None, recording_id: str = "live") -> None:
        self._rr: Any = require_rerun()
        rr = self._rr
        self._rec = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        if save is not None:
            self._rec.save(str(save), default_blueprint=blueprint(rr))
        else:
            self._rec.spawn(default_blueprint=blueprint(rr))
        self.rows = 0

    def __call__(self, sample: Sample) -> None:
        """Send one sample (never raises into the control loop: a viewer is optional)."""
        try:
            self._send(sample)
        except Exception:  # a closed or crashed viewer must not stop a run
            pass

    def _send(self, s: Sample) -> None:
        rr, rec = self._rr, self._rec
        if isinstance(s, SignalBlock):
            if len(s):
                t = rr.TimeColumn(TIMELINE, duration=s.t_ns.view("timedelta64[ns]"))
                rec.send_columns(
                    entity_path(s), indexes=[t], columns=rr.Scalars.columns(scalars=s.values)
                )
                self.rows += len(s)
        elif isinstance(s, Event):
            rec.set_time(TIMELINE, duration=np.timedelta64(s.t_ns, "ns"))
            name = _STATE_KINDS.get(s.kind)
            if name is not None and math.isfinite(s.number):
                rec.log(f"/states/{name}", rr.Scalars(s.number))
            text = f"{s.kind.value} {s.name} {s.value} {s.detail}".strip()
            rec.log("/log", rr.TextLog(text, level=_LEVEL.get(s.kind, "INFO")))
        elif isinstance(s, ResultRow):
            rec.set_time(TIMELINE, duration=np.timedelta64(s.t_ns, "ns"))
            for k, v in s.values.items():
                if math.isfinite(v):
                    rec.log(f"/results/values/{k}", rr.Scalars(v))

    def close(self) -> Exception | None:
        """Flush (for at most FLUSH_TIMEOUT_S) and let go of the viewer; never raises.

        Returns what went wrong, if anything: a viewer that died or never came up leaves
        the stream with nobody to send to, and an unbounded flush would wait forever after
        a run whose rig is already safe and whose recording is already closed.
        """
        problem: Exception | None = None
        try:
            self._rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        except Exception as exc:  # rerun raises RuntimeError on the timeout
            problem = exc
        try:
            self._rec.disconnect()  # rerun gives a dead connection a few seconds more
        except Exception as exc:
            problem = problem or exc
        return problem
