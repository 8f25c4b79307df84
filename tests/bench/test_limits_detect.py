"""Limit levels and engagement detection on synthetic signals."""

from __future__ import annotations

import numpy as np

from bench.detect import NS, EngagementDetector
from bench.limits import LimitMonitor
from bench.sequence import Limit, Limits
from drivers.base import ValveState


def test_levels_are_reported_once_and_rearm_below_warning() -> None:
    mon = LimitMonitor(Limits(shaft_torque_nm=Limit(warning=10.0, alarm=20.0, trip=30.0)))
    assert mon.check("shaft_torque_nm", 5.0) == []
    got = mon.check("shaft_torque_nm", -25.0)  # magnitude: warning and alarm at once
    assert [c.level for c in got] == ["warning", "alarm"]
    assert mon.check("shaft_torque_nm", 22.0) == []  # still in alarm: not again
    assert mon.check("shaft_torque_nm", 3.0) == []
    assert [c.level for c in mon.check("shaft_torque_nm", 12.0)] == ["warning"]
    assert mon.tripped is None
    assert [c.level for c in mon.check("shaft_torque_nm", 31.0)] == ["alarm", "trip"]
    assert mon.tripped is not None and mon.tripped.value == 31.0
    assert mon.worst["shaft_torque_nm"] == 31.0


def _feed(det: EngagementDetector, t_ms: int, dspeed: float, torque: float, valve) -> None:  # type: ignore[no-untyped-def]
    t = t_ms * 1_000_000
    det.update(t, dspeed, np.array([t]), np.array([torque]), valve)


def test_detector_fuses_valve_torque_and_speed_collapse() -> None:
    det = EngagementDetector(0, 30.0, lock_tolerance_rpm=3.0, confirm_s=0.02)
    for ms in range(0, 40):  # valve not yet switched: a dip in the difference is ignored
        _feed(det, ms, 1.0 if ms == 20 else 30.0, 0.1, ValveState.VENT)
    for ms in range(40, 300):
        _feed(det, ms, 30.0, 0.2, ValveState.ENGAGE)
    for ms in range(300, 305):  # the collision: torque peak, the difference collapses
        _feed(det, ms, 30.0 - 6.0 * (ms - 299), -15.0 + ms - 300, ValveState.ENGAGE)
    for ms in range(305, 310):  # a bounce: out of tolerance again
        _feed(det, ms, 5.0, 3.0, ValveState.ENGAGE)
    for ms in range(310, 400):
        _feed(det, ms, 0.5, 2.0, ValveState.ENGAGE)
    r = det.result()
    assert r.valve_response_s == 0.040
    assert r.engaged
    assert r.lock_ns == 310 * NS // 1000
    assert r.engaging_time_s == 0.310
    assert r.torque_peak_nm == 15.0
    assert r.torque_onset_ns == 300 * NS // 1000


def test_detector_without_a_collapse_reports_no_engagement() -> None:
    det = EngagementDetector(0, 20.0, lock_tolerance_rpm=3.0, confirm_s=0.02)
    for ms in range(0, 500):
        _feed(det, ms, 20.0, 0.0, ValveState.ENGAGE)
    r = det.result()
    assert not r.engaged
    assert np.isnan(r.engaging_time_s)
