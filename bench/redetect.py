"""Re-run the sequencer's engagement detection on a recording, through the driver interfaces.

The recording is served back by recordings.replay_devices in its recorded timing; at each
fire command the same EngagementDetector the sequencer uses watches the replayed encoder,
drive, torque sensor and valve, tick by tick, with the sequence's own settings. On an
unchanged detector this gives the recorded rows back; it is how a changed detector, or
other settings, can be tried on data already taken.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from bench.detect import NS, Detection, EngagementDetector
from bench.dspeed import WindowMean
from bench.sequence import Steps, parse
from recordings import EventKind, Recording, ResultRow
from recordings.replay_devices import ReplayRig


@dataclass(frozen=True, slots=True)
class Redetected:
    """One engagement: the recorded row's figures and the replayed detection's."""

    condition: int
    recorded_peak_nm: float
    recorded_time_s: float
    detection: Detection


def steps_of(rec: Recording) -> Steps:
    """The detection settings of the recorded run's sequence (defaults if none attached)."""
    att = rec.attachments.get("sequence.toml")
    if att is None:
        return Steps()
    return parse(att.data.decode("utf-8"), "<recorded sequence>").spec.steps


def redetect(rec: Recording, steps: Steps | None = None) -> list[Redetected]:
    """Every recorded engagement, detected again on the replayed devices."""
    s = steps or steps_of(rec)
    rig = ReplayRig(rec)
    fires = [
        e.t_ns
        for e in rec.events
        if e.kind is EventKind.step and e.name == "fire" and e.value != "recover"
    ]
    rows = sorted(rec.results, key=lambda r: r.t_ns)
    clock, tick = rig.clock, rig.clock.tick_ns
    out: list[Redetected] = []
    det: EngagementDetector | None = None
    fire_i = 0
    hold_until = math.inf
    t = clock.now_ns()
    # The difference at firing as the sequencer records it: the mean over the window of the
    # set_dspeed and arm ticks' readings (bench.dspeed).
    step_events = [(e.t_ns, e.name) for e in rec.events if e.kind is EventKind.step]
    step_i = 0
    collecting = False  # from the tick after set_dspeed begins to the fire tick
    mean = WindowMean(s.dspeed_window_s)
    while t <= rig.t_end_ns:
        clock.wait_until(t)
        st = rig.motor.read()
        rig.encoder.read()
        output = rig.encoder.speed_rpm
        fired_now = starts = False
        while step_i < len(step_events) and step_events[step_i][0] <= t:
            name = step_events[step_i][1]
            step_i += 1
            starts = starts or name == "set_dspeed"
            fired_now = fired_now or name == "fire"
        if collecting:
            mean.update(t, output - st.speed_rpm)
        if fired_now:
            collecting = False
        if starts:
            mean.clear()
            collecting = True
        tq = rig.torque_sensor.read()
        valve = rig.valve.sensed()
        if det is not None:
            if det.lock_ns is None:
                det.update(t, output - st.speed_rpm, tq.t_ns, tq.torque_nm, valve)
                if det.lock_ns is None and (t - det.t_fire_ns) / NS > s.detect_timeout_s:
                    out.append(_pair(rows, det))
                    det = None
                elif det.lock_ns is not None:
                    hold_until = det.lock_ns + min(s.hold_s, 0.2) * NS
            elif t <= hold_until:
                det.update(t, math.nan, tq.t_ns, tq.torque_nm, valve)
            if det is not None and det.lock_ns is not None and t >= det.lock_ns + s.hold_s * NS:
                out.append(_pair(rows, det))
                det = None
        if det is None and fire_i < len(fires) and t >= fires[fire_i]:
            det = EngagementDetector(
                t,
                mean.mean,
                lock_tolerance_rpm=s.lock_tolerance_rpm,
                confirm_s=s.lock_confirm_s,
            )
            fire_i += 1
        t += tick
    return out


def _pair(rows: list[ResultRow], det: EngagementDetector) -> Redetected:
    r = det.result()
    row = next((x for x in rows if x.t_ns >= r.t_fire_ns), None)
    if row is None:
        return Redetected(-1, math.nan, math.nan, r)
    return Redetected(
        int(row.values.get("condition", -1)),
        row.values.get("torque_peak_nm", math.nan),
        row.values.get("engaging_time_s", math.nan),
        r,
    )
