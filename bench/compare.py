"""Compare a recording against the model (or another recording), and fit model parameters.

For each engagement in the recording: its conditions (motor speed, the speed difference
at firing, the valve's response, the brake's field current) are read back, the model runs
the same engagement the bench's way (rig topology, the recording's synchronizer variant),
the two torque traces are put on one time axis (fire command at zero, refined by
cross-correlation within a bounded lag), and the differences are measured: torque peak,
engaging time, NRMSE and fit of the torque over the engagement window, the lag of the
peaks. The model's parameters come from the caller (``--params`` or the defaults), never
from the recording's own rig file: that would compare the simulated rig with itself.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from itertools import pairwise
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from bench.detect import EngagementDetector
from drivers.base import ValveState
from recordings import EventKind, Recording, RecordingError, read
from sim import ParameterError, Params, Plant, Scenario, simulate
from sim.devices import SimHardware, SimMotorSpeedController, SimPneumaticValve
from sim.params import dataclass_field_names

NS = 1e9
RPM = 30.0 / math.pi
# The sensor's true valve model has a first-order rise; the pressure switch reads "engage"
# at half force, so the dead time is the response less ln 2 of the rise.
VALVE_RISE_S = 0.010
AFTER_LOCK_S = 0.2  # the torque peak and the comparison window extend this past lock-up
PHASE_SCAN = 16  # starting angles tried per pitch when estimating an engagement's phase
FIT_BEFORE_S = 0.05  # the fitted torque window around the test's peak
FIT_AFTER_S = 0.15
ENCODER_WINDOW_S = 0.01  # the encoder driver's speed window (drivers.base.Encoder)
TICK_S = 1e-3  # the bench's control tick
LAG_STEP_S = 2.5e-4  # the grid of the fine lag search (refined between its points)
DRIVE_RAMP_RPM_PER_S = 2000.0  # the simulated drive's setpoint ramp (bench/rigs/sim.toml)


class CompareError(ValueError):
    """Input compare cannot use (the message says which and why)."""


@dataclass(frozen=True, slots=True)
class Trace:
    """One engagement's signals, time in seconds from the fire command."""

    t_s: np.ndarray
    torque_nm: np.ndarray
    speed_t_s: np.ndarray
    output_rpm: np.ndarray
    motor_rpm: np.ndarray


@dataclass(frozen=True, slots=True)
class Engagement:
    """A recorded engagement: its conditions, results and signals."""

    condition: int
    motor_rpm: float
    dspeed_rpm: float  # as set, signed (output side minus motor side)
    dspeed_at_fire_rpm: float
    valve_response_s: float
    engaged: bool
    torque_peak_nm: float
    engaging_time_s: float
    trace: Trace
    commands: Commands | None = None  # what the bench commanded over the whole cycle
    t_fire_s: float = 0.0  # the fire command, bench time
    collapse_s: float = math.nan  # fire to the speed difference's collapse (collapse_s())
    brake_field_current_a: float = math.nan  # as recorded (or stated); NaN: not recorded


@dataclass(frozen=True, slots=True)
class Commands:
    """The bench's commands over one engagement, one per control tick.

    Times in seconds from the fire command; motor setpoint (rpm) and valve command
    (-1 release, 0 vent, +1 engage), as recorded.
    """

    t_s: np.ndarray
    motor_setpoint_rpm: np.ndarray
    valve: np.ndarray
    start_rpm: float  # the motor's speed when the cycle began


@dataclass(frozen=True, slots=True)
class Tolerances:
    """When an engagement's comparison passes."""

    peak_pct: float = 25.0
    time_ms: float = 50.0
    nrmse: float = 0.25
    max_lag_ms: float | None = None  # None: one tooth pitch at the speed difference


@dataclass(frozen=True, slots=True)
class EngagementMetrics:
    """Test against model for one engagement."""

    condition: int
    dspeed_at_fire_rpm: float
    test_peak_nm: float
    model_peak_nm: float
    peak_err_nm: float
    peak_err_pct: float
    test_time_s: float  # fire command to the speed difference's collapse (collapse_s())
    model_time_s: float
    time_err_ms: float
    nrmse: float
    fit_pct: float
    lag_ms: float  # shift applied to the model by the cross-correlation
    peak_lag_ms: float  # model peak time minus test peak time, after the shift
    passed: bool
    reason: str

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {k: _num(getattr(self, k)) for k in self.__slots__}


@dataclass(slots=True)
class Comparison:
    """Every engagement's metrics and the overall figures."""

    reference: str  # "model" or the other recording's path
    engagements: list[EngagementMetrics]
    models: list[Trace | None] = field(default_factory=list)
    tests: list[Engagement] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # what the reader should know about it

    def overall(self) -> dict[str, Any]:
        """Means and worst cases over the engagements."""
        e = [m for m in self.engagements if math.isfinite(m.nrmse)]
        if not e:
            return {"engagements": len(self.engagements), "passed": 0}
        return {
            "engagements": len(self.engagements),
            "passed": sum(m.passed for m in self.engagements),
            "mean_abs_peak_err_pct": float(np.mean([abs(m.peak_err_pct) for m in e])),
            "max_abs_peak_err_pct": float(np.max([abs(m.peak_err_pct) for m in e])),
            "mean_abs_time_err_ms": float(np.mean([abs(m.time_err_ms) for m in e])),
            "max_abs_time_err_ms": float(np.max([abs(m.time_err_ms) for m in e])),
            "mean_nrmse": float(np.mean([m.nrmse for m in e])),
            "mean_fit_pct": float(np.mean([m.fit_pct for m in e])),
        }

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "reference": self.reference,
            "overall": self.overall(),
            "engagements": [m.to_dict() for m in self.engagements],
            "notes": self.notes,
        }


def _num(v: Any) -> Any:
    if isinstance(v, float | np.floating):
        return float(v) if math.isfinite(v) else None
    return v


# --- reading the recording ----------------------------------------------------------------


def load(path: Path) -> Recording:
    """Read a recording for comparison (finished or not)."""
    try:
        rec = read(path)
    except (RecordingError, OSError) as exc:
        text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
        # The reader's messages name the file already.
        raise CompareError(text if str(path) in text else f"{path}: {text}") from None
    if not rec.results:
        raise CompareError(f"{path}: the recording holds no engagement results")
    for ch in ("torque_nm", "encoder_speed_rpm", "motor_speed_rpm"):
        if ch not in rec.signals:
            raise CompareError(f"{path}: the recording has no {ch} channel")
    return rec


def _plant_metadata(rec: Recording) -> dict[str, Any]:
    try:
        plant = json.loads(rec.metadata.extra.get("plant", "{}") or "{}")
    except json.JSONDecodeError:
        return {}
    return plant if isinstance(plant, dict) else {}


def plant_of(rec: Recording) -> tuple[str, str]:
    """Topology and synchronizer the recording names (the thesis rig if it names none)."""
    plant = _plant_metadata(rec)
    return plant.get("topology", "rig"), plant.get("synchronizer", "unilateral")


def alignment_note(rec: Recording, other: Recording | None = None) -> str:
    """What the reader should know when a simulated rig drew its prong alignments at random.

    Against the model (other None): the model starts at the fixed ring_phase_rad. Against
    another test: the two met the teeth at different angles.
    """
    drew = [r for r in (rec, other) if r is not None and _random_alignment(r)]
    if not drew:
        return ""
    if other is not None:
        who = (
            "both recordings' simulated plants drew"
            if len(drew) == 2
            else f"the {'test' if drew[0] is rec else 'reference'} recording's simulated plant drew"
        )
        return (
            f"{who} the prong's starting angle at random for every firing (plant alignment "
            '"random"): engaging times and peaks also differ by where the teeth met'
        )
    field = "unilateral" if plant_of(rec)[1] == "unilateral" else "synchronizer"
    return (
        "the recording's simulated plant drew the prong's starting angle at random for every "
        "firing (plant alignment \"random\", its 'alignment' events); the model starts each "
        f"engagement at {field}.ring_phase_rad, so engaging times and peaks also differ by "
        "where the teeth met"
    )


def _random_alignment(rec: Recording) -> bool:
    return _plant_metadata(rec).get("alignment") == "random"


def engagements(rec: Recording, brake_field_current_a: float | None = None) -> list[Engagement]:
    """The recording's engagements with their signals, fire command at t = 0.

    brake_field_current_a: the brake's field current as the user states it, for every
    engagement, instead of the one each row records.
    """
    fires = [
        e.t_ns
        for e in rec.events
        if e.kind is EventKind.step and e.name == "fire" and e.value != "recover"
    ]
    # The replay starts where the condition's cycle does (spin-up): the plant engaged and
    # steady at the speed the drive had then, as on the bench.
    releases = [
        e.t_ns
        for e in rec.events
        if e.kind is EventKind.step and e.name == "spin_up" and e.value != "recover"
    ]
    tq = rec.signals["torque_nm"]
    enc = rec.signals["encoder_speed_rpm"]
    mot = rec.signals["motor_speed_rpm"]
    cmd = rec.signals.get("motor_speed_cmd_rpm")
    valve = rec.signals.get("valve_cmd")
    out: list[Engagement] = []
    for row in rec.results:
        v = row.values
        before = [t for t in fires if t <= row.t_ns]
        if not before:
            continue
        t_fire = before[-1]
        te = v.get("engaging_time_s", math.nan)
        span = (te if math.isfinite(te) else 1.0) + AFTER_LOCK_S
        lo, hi = t_fire - 0.05 * NS, t_fire + span * NS
        m = (tq.t_ns >= lo) & (tq.t_ns <= hi)
        ms = (enc.t_ns >= lo) & (enc.t_ns <= hi)
        trace = Trace(
            (tq.t_ns[m] - t_fire) / NS,
            tq.values[m],
            (enc.t_ns[ms] - t_fire) / NS,
            enc.values[ms],
            np.interp(enc.t_ns[ms], mot.t_ns, mot.values),
        )
        commands = None
        rel = [t for t in releases if t <= t_fire]
        if cmd is not None and valve is not None and rel:
            # The whole cycle, up to the next one's start: replayed back to back, the
            # cycles carry the plant's state from one engagement to the next, as on the rig.
            nxt = [t for t in releases if t > t_fire]
            end = nxt[0] if nxt else int(cmd.t_ns[-1]) + 1
            mc = (cmd.t_ns >= rel[-1]) & (cmd.t_ns < end)
            commands = Commands(
                (cmd.t_ns[mc] - t_fire) / NS,
                cmd.values[mc],
                np.interp(cmd.t_ns[mc], valve.t_ns, valve.values),
                float(np.interp(rel[-1], mot.t_ns, mot.values)),
            )
        engaged = v.get("engaged", 0.0) > 0.5
        response = v.get("valve_response_s", math.nan)
        out.append(
            Engagement(
                commands=commands,
                t_fire_s=t_fire / NS,
                collapse_s=collapse_s(trace, response, te if engaged else math.nan, windowed=True),
                condition=int(v.get("condition", len(out))),
                motor_rpm=v.get("motor_rpm", math.nan),
                dspeed_rpm=v.get("dspeed_rpm", math.nan),
                dspeed_at_fire_rpm=v.get("dspeed_at_fire_rpm", math.nan),
                valve_response_s=response,
                engaged=engaged,
                torque_peak_nm=v.get("torque_peak_nm", math.nan),
                engaging_time_s=te,
                trace=trace,
                brake_field_current_a=(
                    v.get("brake_field_current_a", math.nan)
                    if brake_field_current_a is None
                    else brake_field_current_a
                ),
            )
        )
    return out


def brake_of(eng: Engagement, params: Params) -> float:
    """The brake's field current the model runs an engagement with: the recorded one, else
    (a recording from before the bench recorded it, or a sequence that stated none) the
    parameters' rig.brake_field_current_a."""
    a = eng.brake_field_current_a
    return a if math.isfinite(a) else params.rig.brake_field_current_a


def _with_brake(params: Params, eng: Engagement) -> Params:
    a = brake_of(eng, params)
    if a == params.rig.brake_field_current_a:
        return params
    return params.replace(rig={"brake_field_current_a": a})


def brake_note(tests: Sequence[Engagement], params: Params) -> str:
    """Which engagements have no recorded brake setting, and what the model takes instead."""
    missing = [e.condition for e in tests if not math.isfinite(e.brake_field_current_a)]
    if not missing:
        return ""
    which = (
        "every engagement"
        if len(missing) == len(tests)
        else ("engagements " + ", ".join(map(str, missing)))
    )
    return (
        f"{which}: no brake field current recorded (a recording from before the bench "
        "recorded it, or a sequence that stated none); the model's "
        f"rig.brake_field_current_a = {params.rig.brake_field_current_a:g} A applies "
        "(--brake-field-current-a states it)"
    )


# --- the model's side -----------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ModelRun:
    """The model's engagement: trace, peak, engaging time (fire command to lock-up as the
    bench would detect it) and the collapse of the speed difference (collapse_s())."""

    trace: Trace
    engaged: bool
    torque_peak_nm: float
    engaging_time_s: float
    collapse_s: float


def model_engagement(
    eng: Engagement,
    params: Params,
    topology: str,
    synchronizer: str,
    lock_tolerance_rpm: float = 3.0,
    lock_confirm_s: float = 0.02,
    phase_rad: float | None = None,
) -> ModelRun:
    """Run the model under the recorded conditions of one engagement.

    phase_rad: where the prong starts against the ring teeth when the sleeve leaves
    neutral (the model's ring_phase_rad), if it has been estimated for this engagement.
    """
    params = _with_brake(params, eng)
    if phase_rad is not None:
        if synchronizer == "unilateral":
            params = params.replace(unilateral={"ring_phase_rad": phase_rad})
        else:
            params = params.replace(synchronizer={"ring_phase_rad": [phase_rad] * 3})
    dn = eng.dspeed_at_fire_rpm if math.isfinite(eng.dspeed_at_fire_rpm) else eng.dspeed_rpm
    response = eng.valve_response_s if math.isfinite(eng.valve_response_s) else 0.0
    delay = max(0.0, response - VALVE_RISE_S * math.log(2.0))
    sc = Scenario(
        topology=topology,
        synchronizer=synchronizer,
        motor_rpm=eng.motor_rpm,
        direction="sleeve-faster" if dn >= 0 else "sleeve-slower",
        params=params.replace(control={"dspeed_rpm": max(abs(dn), 0.1)}),
        valve_delay_s=min(delay, 1.0),
        valve_rise_s=VALVE_RISE_S if response > 0 else 0.0,
        tail_s=AFTER_LOCK_S + 0.05,
    )
    res = simulate(sc)
    s = res.shifts[0]
    t = res.t - s.engage_start_s
    trace = Trace(t, res["t_sensor"], t, res["w_brake"] * RPM, res["w_motor"] * RPM)
    lock = detected_lock_s(trace, response, lock_tolerance_rpm, lock_confirm_s)
    collapse = collapse_s(trace, response, lock, lock_tolerance_rpm)
    return ModelRun(trace, math.isfinite(lock), s.torque_peak_nm, lock, collapse)


def run_model(
    eng: Engagement,
    params: Params,
    topology: str,
    synchronizer: str,
    phase_rad: float | None = None,
) -> ModelRun:
    """The model's run of one engagement: through the bench's recorded commands when the
    recording has them, else the bench's procedure scripted from the recorded conditions."""
    if eng.commands is not None and eng.commands.t_s.size:
        return replay_engagement(eng, params, topology, synchronizer)
    return model_engagement(eng, params, topology, synchronizer, phase_rad=phase_rad)


def replay_all(
    tests: Sequence[Engagement], params: Params, topology: str, synchronizer: str
) -> list[ModelRun]:
    """The model's runs of a recording's engagements, replayed back to back in one plant.

    When the engagements' cycles follow one another without a gap (a whole recording) the
    plant carries its state across them: how the last engagement locked up (the ring's
    deflection, the prong's place in the groove) shapes the next release, as on the rig.
    Otherwise each is replayed on its own from a steady engaged start.
    """
    chained = bool(tests) and all(e.commands is not None and e.commands.t_s.size for e in tests)
    if chained:
        for a, b in pairwise(tests):
            ca, cb = a.commands, b.commands
            assert ca is not None and cb is not None
            gap = (cb.t_s[0] + b.t_fire_s) - (ca.t_s[-1] + a.t_fire_s)
            if abs(gap - TICK_S) > 0.5 * TICK_S:
                chained = False
                break
    if not chained:
        return [run_model(e, params, topology, synchronizer) for e in tests]
    first = tests[0].commands
    assert first is not None
    rig = _ReplayRig(_with_brake(params, tests[0]), first.start_rpm, topology, synchronizer)
    # Each cycle with its own brake setting, as the bench set it at the cycle's start.
    return [rig.run(e, brake_a=brake_of(e, params)) for e in tests]


class _ReplayRig:
    """A Plant behind the simulated drive and valve, fed the bench's recorded commands."""

    def __init__(self, params: Params, start_rpm: float, topology: str, synchronizer: str) -> None:
        plant = Plant(
            params, gear=1, motor_rpm=start_rpm, topology=topology, synchronizer=synchronizer
        )
        self.hw = SimHardware(plant, tick_s=TICK_S)
        self.motor = SimMotorSpeedController(self.hw, ramp_rpm_per_s=DRIVE_RAMP_RPM_PER_S)
        self.valve = SimPneumaticValve(self.hw)
        self.motor.enable()
        self._last_valve = math.nan

    def run(
        self,
        eng: Engagement,
        lock_tolerance_rpm: float = 3.0,
        lock_confirm_s: float = 0.02,
        brake_a: float | None = None,
    ) -> ModelRun:
        c = eng.commands
        assert c is not None
        hw, motor, valve = self.hw, self.motor, self.valve
        if brake_a is not None:
            hw.plant.set_brake_field_current_a(brake_a)
        n = c.t_s.size
        t = np.empty(n)
        torque = np.empty(n)
        out = np.empty(n)
        mot = np.empty(n)
        for i in range(n):
            # The bench records the commands in force when it reads the sensors, before it
            # decides the tick's new ones: the command applied over tick i is sample i + 1.
            j = min(i + 1, n - 1)
            motor.set_speed_rpm(float(c.motor_setpoint_rpm[j]))
            vc = float(c.valve[j])
            if vc != self._last_valve:
                self._last_valve = vc
                (valve.engage if vc > 0.5 else valve.release if vc < -0.5 else valve.vent)()
            hw.tick()
            o = hw.out
            t[i] = c.t_s[i] + TICK_S
            torque[i] = o.sensor_torque_nm
            out[i] = o.encoder_rad_s * RPM
            mot[i] = o.motor_rad_s * RPM
        trace = Trace(t, torque, t, out, mot)
        response = eng.valve_response_s if math.isfinite(eng.valve_response_s) else 0.0
        lock = detected_lock_s(trace, response, lock_tolerance_rpm, lock_confirm_s)
        m = (t >= 0.0) & (t <= (lock if math.isfinite(lock) else t[-1]) + AFTER_LOCK_S)
        peak = float(np.max(np.abs(torque[m]))) if m.any() else math.nan
        collapse = collapse_s(trace, response, lock, lock_tolerance_rpm)
        return ModelRun(trace, math.isfinite(lock), peak, lock, collapse)


def replay_engagement(
    eng: Engagement,
    params: Params,
    topology: str,
    synchronizer: str,
    lock_tolerance_rpm: float = 3.0,
    lock_confirm_s: float = 0.02,
) -> ModelRun:
    """Run the model through the bench's own commands of one engagement, tick by tick.

    The plant starts engaged and steady at the condition's speed (where the bench was when
    it released the sleeve) and gets, every 1 ms, the motor setpoint and valve command the
    bench recorded, through the same drive ramp and valve dynamics as the simulated rig's
    devices. So the model sees the same release, the same coasting and the same speed
    difference at firing as the test did.
    """
    c = eng.commands
    assert c is not None
    rig = _ReplayRig(_with_brake(params, eng), c.start_rpm, topology, synchronizer)
    return rig.run(eng, lock_tolerance_rpm, lock_confirm_s)


def bench_dspeed(trace: Trace, *, windowed: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """The speed difference as the bench sees it: ticks (s from fire, 1 ms) and rpm.

    Output side (the brake shaft's encoder speed, over the encoder's 10 ms window) minus
    motor side. windowed: the trace's output speed is an encoder reading already (a
    recording); else (the model's brake-shaft speed) it is averaged over the window here.
    """
    out, t = trace.output_rpm, trace.speed_t_s
    if not windowed:
        dt = float(np.median(np.diff(t))) if t.size > 1 else 1e-4
        n = max(1, round(ENCODER_WINDOW_S / dt))
        out = np.convolve(out, np.ones(n) / n)[: out.size]
    ticks = np.arange(0.0, float(t[-1]), TICK_S) if t.size else np.zeros(0)
    return ticks, np.interp(ticks, t, out - trace.motor_rpm)


def detected_lock_s(
    trace: Trace, valve_response_s: float, tolerance_rpm: float, confirm_s: float
) -> float:
    """Lock-up as the bench detects it, on a model trace (s from fire; NaN if never).

    The same detector the sequencer uses, on what the bench's sensors would show: the
    brake-shaft speed averaged over the encoder's 10 ms window, minus the motor speed,
    sampled at the 1 ms tick, after the valve's pressure switch would have switched.
    """
    ticks, dspeed = bench_dspeed(trace)
    det = EngagementDetector(0, math.nan, lock_tolerance_rpm=tolerance_rpm, confirm_s=confirm_s)
    empty_t, empty_v = np.zeros(0, dtype=np.int64), np.zeros(0)
    for tk, dw in zip(ticks, dspeed, strict=True):
        valve = ValveState.ENGAGE if tk >= valve_response_s else ValveState.RELEASE
        det.update(round(tk * NS), float(dw), empty_t, empty_v, valve)
        if det.lock_ns is not None:
            return det.lock_ns / NS
    return math.nan


def collapse_s(
    trace: Trace,
    valve_response_s: float,
    lock_s: float,
    tolerance_rpm: float = 3.0,
    *,
    windowed: bool = False,
) -> float:
    """The end of the engagement for the comparison (s from fire; NaN without a lock-up).

    The first time after the pressure switch that the speed difference the bench sees
    (bench_dspeed, windowed as there) comes within the lock tolerance, between ticks by
    linear interpolation (a fast collapse crosses the band within one tick): where lock-up
    begins. The bench's detector (lock_s, which says whether there was one) confirms it
    only once the driveline's ringing after it has stayed within the tolerance for its
    confirm time, and the ringing decays by half periods: when a swing peaks near the
    tolerance, one encoder count decides which half period the detector sees. The
    collapse is steep, so a count moves it by a fraction of a tick.
    """
    if not math.isfinite(lock_s):
        return math.nan
    ticks, dspeed = bench_dspeed(trace, windowed=windowed)
    after = ticks >= (valve_response_s if math.isfinite(valve_response_s) else 0.0)
    d = dspeed[after]
    t = ticks[after]
    if not d.size:
        return math.nan
    sign = 1.0 if d[0] >= 0 else -1.0
    u = sign * d  # the speed difference towards zero from the side it starts on
    inside = np.flatnonzero(u < tolerance_rpm)
    if not inside.size:
        return math.nan
    i = int(inside[0])
    if i == 0:
        return float(t[0])
    frac = (u[i - 1] - tolerance_rpm) / (u[i - 1] - u[i])
    return float(t[i - 1] + frac * (t[i] - t[i - 1]))


# --- comparing two traces -------------------------------------------------------------------


def _window(test: Engagement) -> tuple[float, float]:
    te = test.engaging_time_s if math.isfinite(test.engaging_time_s) else 1.0
    return 0.0, te + AFTER_LOCK_S


def lag_bound_s(test: Engagement, tol: Tolerances, pitch_rad: float = 2 * math.pi / 8) -> float:
    """How far the model may be shifted: the user's bound, or one tooth pitch of travel.

    Where the prong meets the ring after the valve fires depends on the teeth's angles at
    that moment, which neither the bench nor the model knows; it moves the engagement by
    up to the time the speed difference takes to turn one pitch (0.37 s at 20 rpm).
    """
    if tol.max_lag_ms is not None:
        return tol.max_lag_ms / 1e3
    dw = abs(test.dspeed_at_fire_rpm) / RPM if math.isfinite(test.dspeed_at_fire_rpm) else 0.0
    return min(0.5, pitch_rad / dw) if dw > 0 else 0.5


def best_lag(test: Engagement, ref: Trace, max_lag_s: float) -> float:
    """Shift of ref (s) that lines its torque up with the test's.

    Coarse: the peaks on one another (within the bound); fine: least squares of the torque
    over the window within 10 ms of that.
    """
    a, b = _window(test)
    m = (test.trace.t_s >= a) & (test.trace.t_s <= b) & np.isfinite(test.trace.torque_nm)
    t, y = test.trace.t_s[m], test.trace.torque_nm[m]
    if t.size < 10:
        return 0.0
    t_peak_test = float(t[np.argmax(np.abs(y))])
    mr = ref.t_s >= -0.05
    t_peak_ref = float(ref.t_s[mr][np.argmax(np.abs(ref.torque_nm[mr]))])
    coarse = float(np.clip(t_peak_test - t_peak_ref, -max_lag_s, max_lag_s))
    lo, hi = max(-max_lag_s, coarse - 0.01), min(max_lag_s, coarse + 0.01)
    lags = np.arange(lo, hi + 1e-12, LAG_STEP_S)
    sse = [float(np.sum((np.interp(t - lag, ref.t_s, ref.torque_nm) - y) ** 2)) for lag in lags]
    i = int(np.argmin(sse))
    if 0 < i < lags.size - 1:
        # Between the grid's points: the vertex of the parabola through the best and its
        # neighbours. A shift held to the grid jumps as the parameters move, and so does
        # the residual; the fit's finite differences would see the jumps, not the slope.
        a, b, c = sse[i - 1], sse[i], sse[i + 1]
        curv = a - 2.0 * b + c
        if curv > 0:
            step = 0.5 * (a - c) / curv  # within half a step of the best point
            return float(np.clip(lags[i] + step * LAG_STEP_S, -max_lag_s, max_lag_s))
    return float(lags[i])


def measure(
    test: Engagement,
    ref: Trace,
    ref_peak: float,
    ref_time: float,
    ref_engaged: bool,
    tol: Tolerances,
) -> EngagementMetrics:
    """The comparison figures of one engagement against a reference trace."""
    lag = best_lag(test, ref, lag_bound_s(test, tol))
    a, b = _window(test)
    m = (test.trace.t_s >= a) & (test.trace.t_s <= b)
    t, y = test.trace.t_s[m], test.trace.torque_nm[m]
    yhat = np.interp(t - lag, ref.t_s, ref.torque_nm)
    ok = np.isfinite(y)
    y, yhat, t = y[ok], yhat[ok], t[ok]
    span = float(np.ptp(y)) if y.size else math.nan
    rmse = float(np.sqrt(np.mean((yhat - y) ** 2))) if y.size else math.nan
    nrmse = rmse / span if span > 0 else math.nan
    dev = float(np.linalg.norm(y - y.mean())) if y.size else math.nan
    fit = 100.0 * (1.0 - float(np.linalg.norm(y - yhat)) / dev) if dev > 0 else math.nan
    peak_lag = math.nan
    if y.size:
        peak_lag = 1e3 * (float(t[np.argmax(np.abs(yhat))]) - float(t[np.argmax(np.abs(y))]))
    peak_err = ref_peak - test.torque_peak_nm
    pct = 100.0 * peak_err / test.torque_peak_nm if test.torque_peak_nm else math.nan
    time_err = 1e3 * (ref_time - test.collapse_s)
    reasons = []
    if test.engaged != ref_engaged:
        reasons.append("engaged in one, not the other")
    if not abs(pct) <= tol.peak_pct:
        reasons.append(f"peak {pct:+.0f} % (tolerance {tol.peak_pct:g} %)")
    if not abs(time_err) <= tol.time_ms:
        reasons.append(f"engaging time {time_err:+.0f} ms (tolerance {tol.time_ms:g} ms)")
    if not nrmse <= tol.nrmse:
        reasons.append(f"NRMSE {nrmse:.2f} (tolerance {tol.nrmse:g})")
    return EngagementMetrics(
        condition=test.condition,
        dspeed_at_fire_rpm=test.dspeed_at_fire_rpm,
        test_peak_nm=test.torque_peak_nm,
        model_peak_nm=ref_peak,
        peak_err_nm=peak_err,
        peak_err_pct=pct,
        test_time_s=test.collapse_s,
        model_time_s=ref_time,
        time_err_ms=time_err,
        nrmse=nrmse,
        fit_pct=fit,
        lag_ms=1e3 * lag,
        peak_lag_ms=peak_lag,
        passed=not reasons,
        reason="; ".join(reasons),
    )


def compare_model(
    rec: Recording,
    params: Params,
    tol: Tolerances = Tolerances(),
    *,
    topology: str | None = None,
    synchronizer: str | None = None,
    progress: Callable[[int, int], None] | None = None,
    brake_field_current_a: float | None = None,
) -> Comparison:
    """Every engagement of a recording against the model with these parameters.

    Each engagement's brake setting is the recorded one, or brake_field_current_a for all
    when given; where neither is, the parameters' (a note says so).
    """
    topo, sync = plant_of(rec)
    topo, sync = topology or topo, synchronizer or sync
    tests = engagements(rec, brake_field_current_a)
    notes = [n for n in (brake_note(tests, params), alignment_note(rec)) if n]
    out = Comparison("model", [], [], tests, notes)
    runs = replay_all(tests, params, topo, sync)
    for i, (e, mr) in enumerate(zip(tests, runs, strict=True)):
        out.models.append(mr.trace)
        out.engagements.append(
            measure(e, mr.trace, mr.torque_peak_nm, mr.collapse_s, mr.engaged, tol)
        )
        if progress is not None:
            progress(i + 1, len(tests))
    return out


def compare_recordings(
    rec: Recording, other: Recording, tol: Tolerances = Tolerances()
) -> Comparison:
    """Test against test: the engagements of two recordings, paired by condition."""
    tests = engagements(rec)
    refs = {e.condition: e for e in engagements(other)}
    note = alignment_note(rec, other)
    out = Comparison(str(other.path), [], [], [], [note] if note else [])
    for e in tests:
        r = refs.get(e.condition)
        if r is None:
            continue
        a, b = e.brake_field_current_a, r.brake_field_current_a
        if math.isfinite(a) and math.isfinite(b) and a != b:
            out.notes.append(
                f"engagement {e.condition}: brake field current {a:g} A, {b:g} A in {other.path}"
            )
        out.tests.append(e)
        out.models.append(r.trace)
        out.engagements.append(measure(e, r.trace, r.torque_peak_nm, r.collapse_s, r.engaged, tol))
    if not out.engagements:
        raise CompareError(f"{other.path}: no engagement with a condition of {rec.path}")
    return out


def load_saved_simulation(path: Path) -> list[tuple[float, ModelRun]]:
    """The engagements of `harpoon-bench simulate --topology rig --out FILE.npz`.

    Each as (speed difference at firing in rpm, its run), time from the fire command, its
    engaging time measured by the bench's detector as for a model run.
    """
    try:
        with np.load(path) as z:
            data = {k: z[k] for k in z.files}
    except OSError as exc:
        raise CompareError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except (ValueError, AttributeError):  # not an .npz: numpy says "pickled data" for any file
        raise CompareError(
            f"{path}: not a saved simulation (.npz); save one with harpoon-bench simulate "
            "--topology rig --out FILE.npz"
        ) from None
    need = {"t", "t_sensor", "w_brake", "w_motor", "shift_engage_start_s", "shift_dspeed_rpm"}
    missing = need - set(data)
    if missing:
        raise CompareError(
            f"{path}: not a saved rig simulation (missing {', '.join(sorted(missing))}); save "
            "one with harpoon-bench simulate --topology rig --out FILE.npz"
        )
    out = []
    for fire, dn, peak in zip(
        data["shift_engage_start_s"], data["shift_dspeed_rpm"], data["shift_torque_peak_nm"],
        strict=True,
    ):  # fmt: skip
        t = data["t"] - fire
        trace = Trace(t, data["t_sensor"], t, data["w_brake"] * RPM, data["w_motor"] * RPM)
        lock = detected_lock_s(trace, 0.0, 3.0, 0.02)
        run = ModelRun(trace, math.isfinite(lock), float(peak), lock, collapse_s(trace, 0.0, lock))
        out.append((float(dn), run))
    return out


def compare_saved(
    rec: Recording, path: Path, tol: Tolerances = Tolerances(), match_pct: float = 10.0
) -> Comparison:
    """A recording against a saved simulation: each engagement against the saved one whose
    speed difference at firing is within match_pct of it."""
    saved = load_saved_simulation(path)
    out = Comparison(str(path), [], [], [])
    for e in engagements(rec):
        dn = e.dspeed_at_fire_rpm
        best = min(saved, key=lambda s: abs(s[0] - dn)) if saved else None
        if best is None or not abs(best[0] - dn) <= match_pct / 100 * abs(dn):
            continue
        mr = best[1]
        out.tests.append(e)
        out.models.append(mr.trace)
        out.engagements.append(
            measure(e, mr.trace, mr.torque_peak_nm, mr.collapse_s, mr.engaged, tol)
        )
    if not out.engagements:
        have = ", ".join(f"{s[0]:+.1f}" for s in saved)
        raise CompareError(
            f"{path}: no engagement of {rec.path} within {match_pct:g} % of the saved "
            f"speed difference ({have} rpm)"
        )
    return out


# --- fitting parameters -------------------------------------------------------------------


@dataclass(slots=True)
class FitResult:
    """Estimated parameters with 95 % confidence intervals, and the metrics around it."""

    names: list[str]
    start: list[float]
    estimate: list[float]
    ci95: list[float]
    bounds: list[tuple[float, float]]
    cost_start: float
    cost_end: float
    evaluations: int
    params: Params
    before: Comparison
    after: Comparison

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "parameters": {
                n: {"start": s, "estimate": e, "ci95": c, "bounds": list(b)}
                for n, s, e, c, b in zip(
                    self.names, self.start, self.estimate, self.ci95, self.bounds, strict=True
                )
            },
            "cost_start": self.cost_start,
            "cost_end": self.cost_end,
            "evaluations": self.evaluations,
            "before": self.before.overall(),
            "after": self.after.overall(),
        }

    def toml(self) -> str:
        """The fitted values as a parameter file the plant loads (--params)."""
        by_section: dict[str, list[str]] = {}
        for name, value in zip(self.names, self.estimate, strict=True):
            section, fld = name.split(".", 1)
            cur = getattr(getattr(self.params, section), fld)
            text = f"[{value!r}, {value!r}, {value!r}]" if isinstance(cur, tuple) else repr(value)
            by_section.setdefault(section, []).append(f"{fld} = {text}")
        lines = ["# Fitted by harpoon-bench compare --fit (95 % intervals in the report)"]
        for section, items in by_section.items():
            lines += ["", f"[{section}]", *items]
        return "\n".join(lines) + "\n"


def parameter(params: Params, name: str) -> float:
    """The value of a dotted parameter name (a per-gear tuple gives its first gear)."""
    section, fld = _split(name)
    v = getattr(getattr(params, section), fld)
    return float(v[0] if isinstance(v, tuple) else v)


def with_values(params: Params, names: Sequence[str], values: Sequence[float]) -> Params:
    """Params with the named fields set (a per-gear tuple gets the value on every gear)."""
    over: dict[str, dict[str, Any]] = {}
    for name, value in zip(names, values, strict=True):
        section, fld = _split(name)
        cur = getattr(getattr(params, section), fld)
        over.setdefault(section, {})[fld] = (
            [float(value)] * len(cur) if isinstance(cur, tuple) else float(value)
        )
    try:
        return params.replace(**over)
    except ParameterError as exc:
        raise CompareError(str(exc)) from None


def _split(name: str) -> tuple[str, str]:
    known = dataclass_field_names()
    if "." not in name:
        raise CompareError(
            f"--fit {name!r}: give section.field, e.g. rig.k_rg or synchronizer.c_sr"
        )
    section, fld = name.split(".", 1)
    if section not in known or fld not in known[section]:
        sections = ", ".join(sorted(known))
        hint = (
            f"; fields of [{section}]: {', '.join(sorted(known[section]))}"
            if section in known
            else ""
        )
        raise CompareError(f"--fit {name!r}: unknown parameter (sections: {sections}){hint}")
    return section, fld


def residuals(
    tests: Sequence[Engagement],
    params: Params,
    topology: str,
    synchronizer: str,
    tol: Tolerances = Tolerances(),
    phases: Sequence[float | None] | None = None,
) -> np.ndarray:
    """Model minus test torque around each engagement's collision, at 1 kHz, lined up.

    Each model run is shifted onto its test (best_lag) before the difference is taken:
    the teeth's angles at firing, which nobody knows, move the engagement in time but do
    not change its shape. For the same reason the engaging time is not fitted. A model
    run that does not engage counts as its whole torque missing.
    """
    parts = []
    if all(e.commands is not None for e in tests):
        runs = replay_all(tests, params, topology, synchronizer)
    else:
        runs = [
            run_model(e, params, topology, synchronizer, phases[i] if phases else None)
            for i, e in enumerate(tests)
        ]
    for e, mr in zip(tests, runs, strict=True):
        ok = np.isfinite(e.trace.torque_nm)
        t_all, y_all = e.trace.t_s[ok], e.trace.torque_nm[ok]
        if not t_all.size:
            continue
        t_peak = float(t_all[np.argmax(np.abs(y_all))])
        m = (t_all >= t_peak - FIT_BEFORE_S) & (t_all <= t_peak + FIT_AFTER_S)
        t, y = t_all[m][::10], y_all[m][::10]
        lag = best_lag(e, mr.trace, lag_bound_s(e, tol))
        parts.append(np.interp(t - lag, mr.trace.t_s, mr.trace.torque_nm) - y)
    return np.concatenate(parts) if parts else np.zeros(0)


def _peak_time(tr: Trace, after: float = -0.05) -> float:
    m = tr.t_s >= after
    return float(tr.t_s[m][np.argmax(np.abs(tr.torque_nm[m]))])


def estimate_phase(
    e: Engagement, params: Params, topology: str, synchronizer: str, pitch_rad: float
) -> float:
    """The prong's starting angle that puts the model's torque peak where the test's is.

    A nuisance parameter of each engagement: the bench cannot see the teeth's angles at
    firing, and they set when the collision comes. A scan over one pitch, then a finer one
    around the best.
    """
    ok = np.isfinite(e.trace.torque_nm)
    target = _peak_time(Trace(e.trace.t_s[ok], e.trace.torque_nm[ok], e.trace.t_s[:0],
                              e.trace.t_s[:0], e.trace.t_s[:0]))  # fmt: skip

    def miss(phase: float) -> float:
        mr = model_engagement(e, params, topology, synchronizer, phase_rad=phase)
        return abs(_peak_time(mr.trace) - target) if mr.engaged else math.inf

    grid = np.linspace(0.0, pitch_rad, PHASE_SCAN, endpoint=False)
    errs = [miss(float(g)) for g in grid]
    best = float(grid[int(np.argmin(errs))])
    step = pitch_rad / PHASE_SCAN
    fine = np.linspace(best - step, best + step, PHASE_SCAN // 2 + 1)
    errs = [miss(float(g)) for g in fine]
    return float(fine[int(np.argmin(errs))])


def parse_bounds(text: str) -> dict[str, tuple[float, float]]:
    """--bounds name=lo:hi[,name=lo:hi] as {name: (lo, hi)} (checked against --fit by fit())."""
    out: dict[str, tuple[float, float]] = {}
    for item in (i.strip() for i in text.split(",")):
        name, _, rng = item.partition("=")
        lo_text, colon, hi_text = rng.partition(":")
        try:
            if not name.strip() or not colon:
                raise ValueError
            lo, hi = float(lo_text), float(hi_text)
        except ValueError:
            raise CompareError(
                f"--bounds {item!r}: give name=lo:hi, e.g. rig.k_rg=500:3000"
            ) from None
        name = name.strip()
        if name in out:
            raise CompareError(f"--bounds {name}: given twice")
        out[name] = (lo, hi)
    return out


def _fit_space(
    names: Sequence[str], x0: np.ndarray, bounds: Mapping[str, tuple[float, float]]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each parameter's bounds and whether it is fitted on its logarithm.

    On the logarithm by default, within [start/5, start*5]: a stiffness or a damping
    matters by ratio, and it stays positive. A parameter whose bounds reach zero or below
    (the user's) is fitted on a linear scale across them; one that starts at zero or
    below cannot be fitted without them.
    """
    lo, hi = np.empty(x0.size), np.empty(x0.size)
    for i, (name, x) in enumerate(zip(names, x0, strict=True)):
        if name in bounds:
            a, b = bounds[name]
            given = f"--bounds {name}={a:g}:{b:g}"
            if not (math.isfinite(a) and math.isfinite(b)):
                raise CompareError(f"{given}: the bounds must be finite numbers")
            if not a < b:
                raise CompareError(f"{given}: the lower bound must be below the upper")
            if not a <= x <= b:
                raise CompareError(
                    f"{given}: the start value {x:g} (from --params or the defaults) lies "
                    "outside; the fit starts there"
                )
        elif x > 0:
            a, b = x / 5.0, x * 5.0
        else:
            raise CompareError(
                f"--fit {name}: starts at {x:g}; without --bounds a parameter is fitted on "
                "the logarithm of its value (within [start/5, start*5]), which needs a start "
                f"above zero. Give --bounds {name}=LO:HI around the start (LO <= 0 fits it "
                "on a linear scale), or a positive start with --params"
            )
        lo[i], hi[i] = a, b
    return lo, hi, lo > 0


def fit(
    rec: Recording,
    names: Sequence[str],
    params: Params,
    *,
    bounds: Mapping[str, tuple[float, float]] | None = None,
    tol: Tolerances = Tolerances(),
    topology: str | None = None,
    synchronizer: str | None = None,
    max_evaluations: int = 60,
    brake_field_current_a: float | None = None,
) -> FitResult:
    """Least-squares estimate of the named parameters from the recording's engagements.

    bounds: (lo, hi) for some or all of the names (the others: [start/5, start*5]).
    brake_field_current_a: the brake setting of every engagement, as compare_model's.
    """
    if not names:
        raise CompareError("--fit: name at least one parameter")
    for i, name in enumerate(names):
        if name in names[:i]:
            raise CompareError(f"--fit {name}: named twice")
    bounds = dict(bounds or {})
    for name in bounds:
        if name not in names:
            raise CompareError(
                f"--bounds {name}: not one of the parameters of --fit ({', '.join(names)})"
            )
    x0 = np.array([parameter(params, n) for n in names])
    lo, hi, log = _fit_space(names, x0, bounds)
    # The fit moves z = 1 + the logarithm of the value over the start's, or 1 + the value's
    # distance from the start over the bounds' width: steps of 0.01 in z are 1 % of the
    # value, or of the width. Not 0 at the start: least_squares' first trust region is
    # |z|, and a start on a bound (nudged off it by 1e-10) would leave it none.
    width = np.where(log, 1.0, hi - lo)
    z_lo, z_hi = 1.0 + (lo - x0) / width, 1.0 + (hi - x0) / width
    z_lo[log], z_hi[log] = 1.0 + np.log(lo[log] / x0[log]), 1.0 + np.log(hi[log] / x0[log])

    def value(z: np.ndarray) -> np.ndarray:
        x = x0 + (z - 1.0) * width
        x[log] = x0[log] * np.exp(z[log] - 1.0)
        return x

    topo, sync = plant_of(rec)
    topo, sync = topology or topo, synchronizer or sync
    tests = engagements(rec, brake_field_current_a)
    stated = sorted(
        {e.brake_field_current_a for e in tests if math.isfinite(e.brake_field_current_a)}
    )
    if "rig.brake_field_current_a" in names and stated:
        raise CompareError(
            "--fit rig.brake_field_current_a: the brake's field current is a condition of "
            f"the test, recorded or stated ({', '.join(f'{a:g}' for a in stated)} A), not a "
            "model parameter; fit the brake's characteristic (rig.brake_rated_torque_nm)"
        )
    pitch = params.synchronizer.pitch_rad
    phases = [
        estimate_phase(e, params, topo, sync, pitch) if e.commands is None else None for e in tests
    ]
    calls = 0

    def fun(z: np.ndarray) -> np.ndarray:
        nonlocal calls
        calls += 1
        return residuals(
            tests, with_values(params, names, value(z).tolist()), topo, sync, tol, phases
        )

    z0 = np.ones(x0.size)
    before = compare_model(
        rec, params, tol, topology=topo, synchronizer=sync,
        brake_field_current_a=brake_field_current_a,
    )  # fmt: skip
    r0 = fun(z0)
    sol = least_squares(
        fun,
        z0,
        bounds=(z_lo, z_hi),
        diff_step=0.01,
        x_scale=1.0,
        max_nfev=max_evaluations,
        method="trf",
    )
    est = np.clip(value(sol.x), lo, hi)
    m, n = sol.fun.size, sol.x.size
    s2 = 2.0 * sol.cost / max(m - n, 1)
    # The residuals are samples of smooth signals, not independent: neighbours share
    # most of their error. Counting them as independent would make the intervals far too
    # narrow, so the variance is scaled by m / m_eff, m_eff from the lag-1 autocorrelation
    # (m_eff = m (1 - rho) / (1 + rho), the AR(1) effective sample size).
    r = sol.fun
    rho = float(np.corrcoef(r[:-1], r[1:])[0, 1]) if m > 3 and np.std(r) > 0 else 0.0
    rho = min(max(rho, 0.0), 0.999)
    s2 *= (1.0 + rho) / (1.0 - rho)
    try:
        cov_z = s2 * np.linalg.inv(sol.jac.T @ sol.jac)
        # The delta method back from z: d x = x d z on the logarithm, width d z on the line.
        ci = 1.96 * np.sqrt(np.clip(np.diag(cov_z), 0.0, None)) * np.where(log, est, width)
    except np.linalg.LinAlgError:
        ci = np.full(n, math.nan)
    fitted = with_values(params, names, est)
    after = compare_model(
        rec, fitted, tol, topology=topo, synchronizer=sync,
        brake_field_current_a=brake_field_current_a,
    )  # fmt: skip
    return FitResult(
        names=list(names),
        start=x0.tolist(),
        estimate=est.tolist(),
        ci95=ci.tolist(),
        bounds=[(float(a), float(b)) for a, b in zip(lo, hi, strict=True)],
        cost_start=0.5 * float(r0 @ r0),
        cost_end=float(sol.cost),
        evaluations=calls,
        params=fitted,
        before=before,
        after=after,
    )
