"""Simulation result: named channels, stage/phase events, and per-shift metrics."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sim import layout as L

PHASE_NAMES = {1: "I", 2: "II", 3: "III", 4: "IV", 5: "V"}
SUBSTATE_NAMES = {0: "", 1: "a", 2: "b", 3: "c"}


@dataclass(frozen=True, slots=True)
class Event:
    """A timestamped discrete event of the run."""

    t_s: float
    kind: str  # "stage", "phase", "lock", "nudge", "alignment" (Plant, alignment "random")
    value: str


@dataclass(frozen=True, slots=True)
class PhaseMetrics:
    """Half-shaft torque peak, max |jerk| and duration of one SHIFT phase."""

    name: str
    start_s: float
    end_s: float
    torque_peak_nm: float
    max_jerk_mps3: float
    # False when the run ended before the phase did: its figures are those up to the end.
    complete: bool = True

    @property
    def duration_s(self) -> float:
        """Length of the phase."""
        return self.end_s - self.start_s


@dataclass(frozen=True, slots=True)
class ShiftMetrics:
    """Metrics of one gear shift (ch. 4.4 and 9.5)."""

    from_gear: int
    to_gear: int
    engaged: bool
    start_s: float
    engage_start_s: float
    lock_s: float
    end_s: float
    torque_peak_nm: float
    max_jerk_mps3: float
    phases: tuple[PhaseMetrics, ...]
    # Sleeve minus dog-gear speed when the sleeve left neutral (rpm; > 0: sleeve faster).
    dspeed_rpm: float = float("nan")
    failure: str = ""  # why it did not engage ("" when it did)
    torque_channel: str = "t_halfshaft"  # what torque_peak_nm was read from

    @property
    def engaging_time_s(self) -> float:
        """Sleeve leaving neutral in phase IV until stage 6 (nan if it never locked)."""
        return self.lock_s - self.engage_start_s if self.engaged else float("nan")

    @property
    def shift_time_s(self) -> float:
        """Start of phase I to the end of phase V.

        nan if the shift did not finish, and for a rig engagement, which has no SHIFT
        phases (the bench releases, sets the speed difference and fires the valve).
        """
        if not self.phases:
            return float("nan")
        return self.end_s - self.start_s

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form (keys as the CLI prints them)."""
        return {
            "from_gear": self.from_gear,
            "to_gear": self.to_gear,
            "engaged": self.engaged,
            "max_jerk_mps3": _num(self.max_jerk_mps3),
            "torque_peak_nm": _num(self.torque_peak_nm),
            "engaging_time_s": _num(self.engaging_time_s),
            "shift_time_s": _num(self.shift_time_s),
            "dspeed_rpm": _num(self.dspeed_rpm),
            "failure": self.failure or None,
            "torque_channel": self.torque_channel,
            "phases": {
                ph.name: {
                    "torque_peak_nm": _num(ph.torque_peak_nm),
                    "max_jerk_mps3": _num(ph.max_jerk_mps3),
                    "duration_s": _num(ph.duration_s),
                    "complete": ph.complete,
                }
                for ph in self.phases
            },
        }


def _num(v: float) -> float | None:
    return None if not np.isfinite(v) else float(v)


def _nanmax(values: list[float]) -> float | None:
    finite = [v for v in values if np.isfinite(v)]
    return float(max(finite)) if finite else None


@dataclass(slots=True)
class Result:
    """Channels sampled at a fixed period, events, and metrics of every shift."""

    channels: dict[str, np.ndarray]
    units: dict[str, str]
    events: list[Event]
    shifts: list[ShiftMetrics] = field(default_factory=list)
    events_dropped: int = 0

    @property
    def t(self) -> np.ndarray:
        """Sample times (s)."""
        return self.channels["t"]

    def __getitem__(self, name: str) -> np.ndarray:
        return self.channels[name]

    def stage_sequence(self) -> list[int]:
        """Stages in the order they were entered (repeats of the same stage collapsed)."""
        seq: list[int] = []
        for ev in self.events:
            if ev.kind == "stage":
                s = int(ev.value[0])
                if not seq or seq[-1] != s:
                    seq.append(s)
        return seq

    def summary(self) -> dict[str, Any]:
        """Metrics as one JSON-ready dict: the single shift's keys, plus every shift."""
        if not self.shifts:
            return {"engaged": False, "shifts": []}
        if len(self.shifts) == 1:
            out = self.shifts[0].to_dict()
        else:
            out = {
                "engaged": all(s.engaged for s in self.shifts),
                "max_jerk_mps3": _nanmax([s.max_jerk_mps3 for s in self.shifts]),
                "torque_peak_nm": _nanmax([s.torque_peak_nm for s in self.shifts]),
                "engaging_time_s": _num(sum(s.engaging_time_s for s in self.shifts)),
                "shift_time_s": _num(sum(s.shift_time_s for s in self.shifts)),
            }
        out["shifts"] = [s.to_dict() for s in self.shifts]
        return out


def decode_events(ev: np.ndarray, n: int) -> list[Event]:
    """Turn the kernel's event array into Event objects."""
    out: list[Event] = []
    for t, code, value in ev[: min(n, ev.shape[0])]:
        c = int(code)
        if c == L.EV_STAGE:
            v = round(value)
            out.append(Event(float(t), "stage", f"{v // 10}{SUBSTATE_NAMES[v % 10]}"))
        elif c == L.EV_PHASE:
            out.append(Event(float(t), "phase", PHASE_NAMES.get(int(value), "0")))
        elif c == L.EV_LOCK:
            out.append(Event(float(t), "lock", f"gear {int(value)}"))
        elif c == L.EV_NUDGE:
            out.append(Event(float(t), "nudge", f"{value:+.0f}"))
    return out


def _window_stats(t: np.ndarray, torque: np.ndarray, jerk: np.ndarray, a: float, b: float):
    m = (t >= a) & (t <= b)
    if not m.any():
        return float("nan"), float("nan")
    return float(np.max(np.abs(torque[m]))), float(np.max(np.abs(jerk[m])))


def failure_reason(
    unilateral: bool,
    dspeed_rpm: float,
    ring_travel_rad: float,
    t_s: float,
    phases: frozenset[int] = frozenset(),
    last_phase: int = 0,
    dspeed_end_rpm: float = 0.0,
) -> str:
    """Say why an engagement that started did not lock up within t_s.

    Unilateral: phases are the phases 1-7 the engagement went through, last_phase the one
    it ended in; they tell where the prong stopped (ch. 4.3). dspeed_end_rpm, the speed
    difference at the end, tells whether it had run out or the time had.
    """
    if not unilateral:
        return f"did not lock up within {t_s:.2f} s of leaving neutral"
    if dspeed_rpm <= 0.0:
        return (
            f"sleeve slower than the dog gear ({dspeed_rpm:+.1f} rpm): the unilateral "
            "Harpoon shift engages only with the sleeve faster (ch. 3.2)"
        )
    moved = phases - {0}
    if not moved:
        return f"the sleeve did not leave neutral within {t_s:.2f} s"
    if last_phase in (5, 6):
        where = "on the dog-gear chamfer" if last_phase == 5 else "in the dog-gear groove"
        return (
            f"not locked up within {t_s:.2f} s: the prong was still {where} "
            f"({dspeed_end_rpm:+.1f} rpm left of {dspeed_rpm:+.1f}; guide ring pushed "
            f"{ring_travel_rad * 1e3:.1f} mrad)"
        )
    spent = abs(dspeed_end_rpm) < max(1.0, 0.2 * abs(dspeed_rpm))
    if not spent:
        return (
            f"not locked up within {t_s:.2f} s: phase {last_phase} at the end, "
            f"{dspeed_end_rpm:+.1f} rpm left of {dspeed_rpm:+.1f}"
        )
    if 5 in moved:
        return (
            f"speed difference too small ({dspeed_rpm:+.1f} rpm) for the spring: the guide "
            f"ring was pushed {ring_travel_rad * 1e3:.1f} mrad, the prong reached the dog-gear "
            "chamfer and the springs pushed it back before the groove opened"
        )
    if 4 in moved:
        return (
            f"speed difference too small ({dspeed_rpm:+.1f} rpm): the prong pushed the guide "
            f"ring {ring_travel_rad * 1e3:.1f} mrad on its springs but never reached the "
            "dog-gear chamfer"
        )
    return (
        f"speed difference too small ({dspeed_rpm:+.1f} rpm): it died away before the prong "
        "reached the guide ring's flank (phase 4), with the prong on the ring's face or the "
        "dog gear's"
    )


def phases_reached(
    channels: dict[str, np.ndarray], t0: float, t1: float
) -> tuple[frozenset[int], int]:
    """The stages (phases) the stage channel shows within [t0, t1], and the last of them."""
    t = channels["t"]
    st = channels["stage"][(t >= t0) & (t <= t1)]
    if not st.size:
        return frozenset(), 0
    return frozenset(int(v) for v in np.unique(st)), int(st[-1])


def dspeed_at(channels: dict[str, np.ndarray], gear: int, t_s: float) -> float:
    """Sleeve minus dog-gear speed (rpm) at the last sample at or before t_s."""
    t = channels["t"]
    if not t.size or not np.isfinite(t_s):
        return float("nan")
    i = max(0, min(int(np.searchsorted(t, t_s, side="right")) - 1, t.size - 1))
    return float((channels["w_sleeve"][i] - channels[f"w_dog{gear}"][i]) * 30.0 / np.pi)


def engagement_facts(
    channels: dict[str, np.ndarray], gear: int, t0: float, t1: float
) -> tuple[float, float]:
    """Speed difference (rpm) at t0 and the ring's largest deflection (rad) over [t0, t1]."""
    t = channels["t"]
    if not t.size or not np.isfinite(t0):
        return float("nan"), float("nan")
    i = min(int(np.searchsorted(t, t0)), t.size - 1)
    dw = channels["w_sleeve"][i] - channels[f"w_dog{gear}"][i]
    m = (t >= t0) & (t <= t1)
    travel = float(np.max(np.abs(channels["ring_deflection"][m]))) if m.any() else 0.0
    return float(dw * 30.0 / np.pi), travel


def shift_metrics(
    channels: dict[str, np.ndarray],
    events: list[Event],
    gears: tuple[int, ...],
    post_s: float,
    rigid_gain: tuple[float, float, float] = (0.0, 0.0, 0.0),
    unilateral: bool = False,
) -> list[ShiftMetrics]:
    """Split the run into shifts by their phase events and measure each one.

    rigid_gain[g]: half-shaft torque per Nm of motor torque through a rigid driveline in
    gear g + 1. The engagement's torque peak is taken on the half-shaft torque less that
    rigid part, so that a torque restoration under way is not counted as shock; without
    restoration the motor torque is zero and this is the plain half-shaft torque.
    """
    t = channels["t"]
    torque = channels["t_halfshaft"]
    jerk = channels["jerk"]
    t_end_run = float(t[-1]) if t.size else 0.0
    phase_ev = [(e.t_s, e.value) for e in events if e.kind == "phase"]
    lock_ev = [e.t_s for e in events if e.kind == "lock"]
    out: list[ShiftMetrics] = []
    i = 0
    for k in range(len(gears) - 1):
        while i < len(phase_ev) and phase_ev[i][1] != "I":
            i += 1
        if i >= len(phase_ev):
            # The run ended before this shift began: report it, not engaged.
            nan = float("nan")
            out.append(
                ShiftMetrics(
                    gears[k],
                    gears[k + 1],
                    False,
                    nan,
                    nan,
                    nan,
                    nan,
                    nan,
                    nan,
                    (),
                    failure="the run ended before this shift began",
                )
            )
            continue
        starts: dict[str, float] = {}
        j = i
        while j < len(phase_ev):
            ts, name = phase_ev[j]
            if name == "I" and starts:
                break
            starts.setdefault(name, ts)
            j += 1
            if name == "0":
                break
        i = j
        order = ["I", "II", "III", "IV", "V", "0"]
        present = [n for n in order if n in starts]
        phases = []
        for a_name, b_name in zip(present, [*present[1:], None], strict=False):
            a = starts[a_name]
            b = starts[b_name] if b_name is not None else t_end_run
            if a_name == "0":
                continue
            tp, jm = _window_stats(t, torque, jerk, a, b)
            phases.append(PhaseMetrics(a_name, a, b, tp, jm, complete=b_name is not None))
        t_iv = starts.get("IV", float("nan"))
        t_lock = (
            next((lt for lt in lock_ev if lt >= t_iv), float("nan"))
            if "IV" in starts
            else float("nan")
        )
        engaged = bool(np.isfinite(t_lock))
        # At and after the engaging point (Tables 6.2-6.4, Fig. 9.7 point D): from lock-up
        # over the post-lock window.
        if engaged:
            dynamic = torque - rigid_gain[gears[k + 1] - 1] * channels["t_motor"]
            tp, jm = _window_stats(t, dynamic, jerk, t_lock, min(t_lock + post_s, t_end_run))
        else:
            tp, jm = float("nan"), float("nan")
        t_stop = starts.get("0", t_end_run) if engaged else t_end_run
        dspeed, travel = engagement_facts(channels, gears[k + 1], t_iv, t_stop)
        failure = (
            ""
            if engaged
            else (
                failure_reason(
                    unilateral,
                    dspeed,
                    travel,
                    t_end_run - t_iv,
                    *phases_reached(channels, t_iv, t_stop),
                    dspeed_at(channels, gears[k + 1], t_stop),
                )
                if "IV" in starts
                else "the run ended before the sleeve left neutral"
            )
        )
        out.append(
            ShiftMetrics(
                from_gear=gears[k],
                to_gear=gears[k + 1],
                engaged=engaged,
                start_s=starts["I"],
                engage_start_s=t_iv,
                lock_s=t_lock,
                end_s=starts.get("0", float("nan")),
                torque_peak_nm=tp,
                max_jerk_mps3=jm,
                phases=tuple(phases),
                dspeed_rpm=dspeed,
                failure=failure,
            )
        )
    return out
