"""The engagement sequencer: an explicit state machine on the bench clock.

Each condition of the sweep runs the cycle

    SPIN_UP -> WAIT_STABLE -> RELEASE -> SET_DSPEED -> ARM -> FIRE -> DETECT -> HOLD
    -> COOL_DOWN -> (next condition)

one tick at a time (1 kHz by default): every tick reads the four devices, passes the
readings to the listeners (recorder, viewer), checks the limits and device health, then
advances the current step. A failed engagement is followed by RECOVER (release, a
sleeve-faster difference, fire) so the next condition starts engaged.

Every way the loop ends (done, a limit trip, an operator stop, SIGTERM, an exception, a
device fault, stale telemetry, the watchdog) goes through ``_safe_state``: valve
released, motor ramped down and disabled, with timeouts, and further stop requests
ignored until it is done. The reason is recorded with the final status.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import TYPE_CHECKING

import numpy as np

from bench.clock import Clock, VirtualClock
from bench.detect import NS, Detection, EngagementDetector
from bench.dspeed import WindowMean
from bench.limits import Crossing, LimitMonitor
from bench.rig import Rig
from bench.sequence import Condition, Sequence
from bench.signals import ChannelBuffer
from drivers.base import ValveState
from drivers.errors import DeviceError
from recordings import Event, EventKind, ResultRow, RunState, RunStatus, Sample

if TYPE_CHECKING:
    from sim.simulate import Plant

_VALVE_CODE: dict[ValveState | None, float] = {
    ValveState.ENGAGE: 1.0,
    ValveState.RELEASE: -1.0,
    ValveState.VENT: 0.0,
}
_FMAX = np.fmax.reduce
_PI = math.pi
_STANDSTILL_RPM = 5.0
_VALVE_SAFE_TIMEOUT_S = 1.0  # the pressure switch must show 'release' within this
# The watchdog: a loop iteration that takes longer than this on the wall clock trips the run.
# On the wall clock (real hardware) and a paced simulated rig (--realtime) it guards the
# 1 ms loop; on an unpaced simulated rig the loop's pace is not the wall clock's, so there
# it only catches a hung loop and must not trip a run because a loaded host stretched a
# tick (the emulated rig's links wait in wall time for their frames).
WATCHDOG_S = 0.5
WATCHDOG_UNPACED_S = 5.0


def default_watchdog_s(clock: Clock) -> float:
    """The watchdog's threshold for a clock: WATCHDOG_S unless unpaced virtual time."""
    unpaced = isinstance(clock, VirtualClock) and not clock.pace
    return WATCHDOG_UNPACED_S if unpaced else WATCHDOG_S


class Step(StrEnum):
    """The sequencer's states."""

    SPIN_UP = "spin_up"
    WAIT_STABLE = "wait_stable"
    RELEASE = "release"
    SET_DSPEED = "set_dspeed"
    ARM = "arm"
    FIRE = "fire"
    DETECT = "detect"
    HOLD = "hold"
    COOL_DOWN = "cool_down"
    RECOVER = "recover"
    SAFE = "safe"
    DONE = "done"


# The states as module constants: the state machine compares them every tick, and an
# enum's class attribute costs a lookup each time.
_SPIN_UP, _WAIT_STABLE, _RELEASE, _SET_DSPEED, _ARM = (
    Step.SPIN_UP,
    Step.WAIT_STABLE,
    Step.RELEASE,
    Step.SET_DSPEED,
    Step.ARM,
)
_DETECT, _HOLD, _COOL_DOWN = Step.DETECT, Step.HOLD, Step.COOL_DOWN
# How the simulated plant's drawn prong angle is counted, per synchronizer variant.
_ALIGNMENT_FROM = {
    "bilateral": "from the target ring's groove centre, within half a tooth pitch either side",
    "unilateral": "from the leading flank of the ring tooth ahead, within one tooth pitch",
}


# The channels a run records, (name, unit, plant): one value a tick, the simulated plant's
# true state only on a simulated rig, then the blocks the sensors deliver.
_TICK_CHANNELS = [
    ("motor_speed_cmd_rpm", "rpm", False),
    ("motor_speed_rpm", "rpm", False),
    ("motor_torque_nm", "Nm", False),
    ("encoder_speed_rpm", "rpm", False),
    ("valve_cmd", "-1 release / 0 vent / +1 engage", False),
    ("valve_state", "-1 release / 0 vent / +1 engage, NaN between", False),
]
_PLANT_CHANNELS = [
    ("sleeve_travel_m", "m", True),
    ("stage", "-", True),
    ("sleeve_speed_rpm", "rpm", True),
    ("dog_speed_rpm", "rpm", True),
    ("ring_speed_rpm", "rpm", True),
    ("sensor_torque_nm", "Nm", True),
]
_BLOCK_CHANNELS = [("encoder_counts", "counts"), ("torque_v", "V"), ("torque_nm", "Nm")]


def recorded_channels(simulated: bool) -> list[tuple[str, str, bool]]:
    """Every channel a run records, as (name, unit, plant); the plant's on a simulated rig."""
    scalars = _TICK_CHANNELS + (_PLANT_CHANNELS if simulated else [])
    return scalars + [(name, unit, False) for name, unit in _BLOCK_CHANNELS]


# Exit codes of `harpoon-bench run` (docs/sequences.md).
EXIT_OK = 0
EXIT_FAILED_CRITERIA = 1
EXIT_BAD_INPUT = 2
EXIT_TRIPPED = 3
EXIT_ABORTED = 4
EXIT_FAULT = 5
EXIT_ERROR = 6


@dataclass(frozen=True, slots=True)
class StopRequest:
    """Why the run must stop, and whether now or after the current engagement."""

    state: RunState
    reason: str
    immediate: bool
    exit_code: int
    action: str = ""  # the operator's action ("ctrl-c", "sigterm"), "" for the bench's own


@dataclass(slots=True)
class SafeReport:
    """When the safe state was entered and completed (bench ns), and what went wrong."""

    started_ns: int = -1
    entered_ns: int = -1  # valve sensed released and the motor commanded to zero
    complete_ns: int = -1  # motor at standstill (or ramp timeout) and disabled
    problems: list[str] = field(default_factory=list)


@dataclass(slots=True)
class Outcome:
    """How a run ended."""

    status: RunStatus
    exit_code: int
    rows: list[ResultRow]
    done: list[int]  # condition indices whose engagement was completed
    safe: SafeReport
    bench_s: float
    wall_s: float
    deadline_misses: int
    worst: dict[str, float] = field(default_factory=dict)  # largest |value| per limit
    # The longest loop iteration the watchdog saw (wall time, in its 50 ms polls; not
    # recorded, it would make a simulated run's recording depend on the host) and the
    # threshold in force (recorded in the start event's detail).
    longest_stall_s: float = 0.0
    watchdog_s: float = 0.0


def row_fields(cond: Condition, det: Detection | None) -> tuple[dict[str, float], dict[str, str]]:
    """The values and units of one engagement's result row.

    The brake setting only when the sequence states it: what a simulated plant's brake
    had otherwise is the plant's hidden parameter, not a condition of the test.
    """
    nan = math.nan
    values = {
        "condition": float(cond.index),
        "repeat": float(cond.repeat),
        "motor_rpm": cond.motor_rpm,
        "dspeed_rpm": cond.signed_dspeed_rpm,
        "dspeed_at_fire_rpm": det.dspeed_at_fire_rpm if det else nan,
        "torque_peak_nm": det.torque_peak_nm if det else nan,
        "engaging_time_s": det.engaging_time_s if det else nan,
        "valve_response_s": det.valve_response_s if det else nan,
        "engaged": 1.0 if det is not None and det.engaged else 0.0,
    }
    units = {
        "condition": "",
        "repeat": "",
        "motor_rpm": "rpm",
        "dspeed_rpm": "rpm",
        "dspeed_at_fire_rpm": "rpm",
        "torque_peak_nm": "Nm",
        "engaging_time_s": "s",
        "valve_response_s": "s",
        "engaged": "",
    }
    if cond.brake_field_current_a is not None:
        values["brake_field_current_a"] = cond.brake_field_current_a
        units["brake_field_current_a"] = "A"
    return values, units


class Sequencer:
    """Run a sequence's conditions on a rig; every exit reaches the safe state."""

    def __init__(
        self,
        rig: Rig,
        sequence: Sequence,
        *,
        conditions: list[Condition] | None = None,
        emit: Callable[[Sample], None] | None = None,
        on_row: Callable[[ResultRow], None] | None = None,
        on_tick: Callable[[Sequencer], None] | None = None,
        watchdog_s: float | None = None,
        notify: Callable[[str], None] | None = None,
    ) -> None:
        self.rig = rig
        self.seq = sequence
        self.steps = sequence.spec.steps
        self.criteria = sequence.spec.criteria
        self.conditions = sequence.conditions() if conditions is None else conditions
        self._emit_fn = emit
        self._on_row = on_row
        self._on_tick = on_tick
        self._notify = notify  # a line for the operator now (the recording has it as well)
        self.clock = rig.clock
        if watchdog_s is None:  # the rig file's, else by the clock
            watchdog_s = rig.config.rig.loop_watchdog_s
        self.watchdog_s = default_watchdog_s(rig.clock) if watchdog_s is None else watchdog_s
        self.longest_stall_s = 0.0  # the longest loop iteration the watchdog saw (50 ms steps)
        self.limits = LimitMonitor(sequence.spec.limits)
        self.step = Step.SPIN_UP
        self.cond_i = 0
        self.rows: list[ResultRow] = []
        self.done: list[int] = []
        self.t_ns = self.clock.now_ns()
        self._run_t0 = self.t_ns
        self._torque_last_ns = self.t_ns
        self._step_t0 = self.t_ns
        self._since: int | None = None
        self._detector: EngagementDetector | None = None
        self._recovering = False
        self._last_row_ok = True
        # Two slots, each written once: a signal handler that lands inside another's
        # request_stop (CPython nests them) cannot overwrite a "stop now" with a "finish
        # the engagement", whichever of them got there first.
        self._stop_now: StopRequest | None = None
        self._stop_later: StopRequest | None = None
        self._motor_expected_on = False  # the run enabled the drive; it must stay enabled
        self._stop_noted: StopRequest | None = None
        # Reentrant: a signal handler runs on the loop's thread, and may interrupt the
        # loop's own request_stop (a trip) while it holds the lock.
        self._stop_lock = threading.RLock()
        self._in_safe = False
        self._safe_stops: list[StopRequest] = []  # asked for while the safe state ran
        self._beat = time.monotonic()
        self._watchdog_armed = False
        self._last_stage = -1
        self._n_aligned = 0  # starting angles the simulated plant has drawn and we recorded
        self.safe = SafeReport()
        # Latest readings.
        self.motor_rpm = 0.0
        self.output_rpm = math.nan
        # The speed difference (output - motor) over the last dspeed_window_s, recorded at
        # firing (bench.dspeed).
        self._dspeed_mean = WindowMean(self.steps.dspeed_window_s)
        self.torque_t = np.zeros(0, dtype=np.int64)
        self.torque_nm = np.zeros(0)
        self._torque_max = math.nan  # largest |torque_nm| of this tick, NaN ignored
        self.valve_sensed: ValveState | None = None
        self._motor_status = rig.motor.read()
        hw = rig.hardware
        sim = hw is not None
        # A simulated plant's own brake setting, for the conditions that state none.
        self._plant_brake = 0.0 if hw is None else hw.plant.params.rig.brake_field_current_a
        self._buf = ChannelBuffer(
            _TICK_CHANNELS + (_PLANT_CHANNELS if sim else []),
            _BLOCK_CHANNELS,
            self._emit,
            flush_ticks=max(1, round(0.1 * NS / self.clock.tick_ns)),
        )

    # -- outside world -------------------------------------------------------------------

    def request_stop(
        self, state: RunState, reason: str, *, immediate: bool, exit_code: int, action: str = ""
    ) -> None:
        """Ask the loop to stop (thread and signal safe); the first immediate request wins.

        ``action`` names the operator's action that asked (``ctrl-c``, ``sigterm``): the
        loop records it as an operator event when it sees the request.
        """
        with self._stop_lock:
            req = StopRequest(state, reason, immediate, exit_code, action)
            if self._in_safe:
                # The safe state is already running and cannot be hurried or skipped: the
                # request is noted (an operator event at the end), the ending stays as it was.
                self._safe_stops.append(req)
                return
            if immediate:
                if self._stop_now is None:
                    self._stop_now = req
            elif self._stop_later is None:
                self._stop_later = req

    @property
    def _stop(self) -> StopRequest | None:
        """The stop in force: the first immediate request, else the first other one."""
        return self._stop_now or self._stop_later

    @property
    def in_safe_state(self) -> bool:
        """True while the run is ending (the safe state, and the moment before it)."""
        return self._in_safe

    @property
    def stop_requested(self) -> StopRequest | None:
        """The pending stop request, if any."""
        return self._stop

    # -- the loop -----------------------------------------------------------------------

    def run(self) -> Outcome:
        """Run every condition (or until stopped), then the safe state."""
        wall0 = time.monotonic()
        t_start = self.clock.now_ns()
        watchdog = threading.Thread(target=self._watchdog, name="harpoon-watchdog", daemon=True)
        self._watchdog_stop = threading.Event()
        watchdog.start()
        try:
            n, wd = len(self.conditions), self.watchdog_s
            self._event(
                EventKind.info, "start", f"{n} conditions", detail=f"loop watchdog {wd:g} s"
            )
            if not self.conditions:
                self._set_step(Step.DONE)
            else:
                self._enter(Step.SPIN_UP)
            clock = self.clock
            next_t = clock.now_ns()
            tick_ns, wait_until = clock.tick_ns, clock.wait_until
            tick, on_tick, monotonic, done = self._tick, self._on_tick, time.monotonic, Step.DONE
            while self.step is not done:
                self._beat = monotonic()
                tick()
                stop = self._stop
                if stop is not None:
                    self._note_stop(stop)
                    if stop.immediate or self._at_boundary():
                        break
                if on_tick is not None:
                    on_tick(self)
                self._watchdog_armed = True
                next_t += tick_ns
                wait_until(next_t)
        except BaseException as exc:  # every exception still reaches the safe state
            pending = self._stop
            if pending is not None and pending.immediate:
                # An immediate stop was already asked for (the watchdog on a call that then
                # raised): keep its reason, and say what the exception was.
                self.safe.problems.append(
                    f"after the stop was asked for: {type(exc).__name__}: {exc}"
                )
            if isinstance(exc, KeyboardInterrupt):
                self.request_stop(
                    RunState.aborted,
                    "operator: interrupt",
                    immediate=True,
                    exit_code=EXIT_ABORTED,
                    action="interrupt",
                )
            elif isinstance(exc, DeviceError):  # a lost link, a refused command: the rig's
                self.request_stop(
                    RunState.tripped,
                    f"device fault: {type(exc).__name__}: {exc}",
                    immediate=True,
                    exit_code=EXIT_FAULT,
                )
            else:
                self.request_stop(
                    RunState.aborted,
                    f"exception: {type(exc).__name__}: {exc}",
                    immediate=True,
                    exit_code=EXIT_ERROR,
                )
        finally:
            self._watchdog_armed = False
            # From here a stop request changes nothing: the run is ending either way, and a
            # request that lands before the safe state starts must not turn "completed"
            # into "aborted" (it is noted, as during the safe state).
            self._in_safe = True
            if self._stop is not None:
                try:
                    self._note_stop(self._stop)
                except Exception as exc:  # a failed recording must not keep the rig from safety
                    self.safe.problems.append(f"recording the stop failed: {exc}")
            self._safe_state()
            self._watchdog_stop.set()
            watchdog.join(timeout=1.0)
            self._flush_quietly()
        stop = self._stop
        if stop is None:
            failed = any(r.passed is False for r in self.rows)
            status = RunStatus(RunState.completed, "", self.t_ns)
            code = EXIT_FAILED_CRITERIA if failed else EXIT_OK
        else:
            status = RunStatus(stop.state, stop.reason, self.t_ns)
            code = stop.exit_code
        if self.safe.problems:
            status = RunStatus(
                status.state,
                (status.reason + "; " if status.reason else "") + "; ".join(self.safe.problems),
                status.t_ns,
            )
        misses = self.clock.deadline_misses
        paced = getattr(self.clock, "pace", True)  # a wall clock always is
        timing = (
            f"{misses} deadline misses" if paced else "unpaced (as fast as the plant goes)"
        ) + (
            f"; bench {(self.t_ns - t_start) / NS:.3f} s in {time.monotonic() - wall0:.3f} s "
            f"wall; longest loop stall {self.longest_stall_s:.3f} s"
        )
        try:
            # How the loop kept time, for a later look at a --realtime or hardware run.
            self._event(
                EventKind.info,
                "loop timing",
                "paced" if paced else "unpaced",
                float(misses),
                detail=timing,
            )
        except Exception as exc:  # the listener's own failure is the caller's to report
            self.safe.problems.append(f"recording the loop timing failed: {exc}")
        try:
            self._event(EventKind.info, "end", status.state.value, detail=status.reason)
        except Exception as exc:  # the listener's own failure is the caller's to report
            self.safe.problems.append(f"recording the end failed: {exc}")
        self._flush_quietly()
        return Outcome(
            status=status,
            exit_code=code,
            rows=self.rows,
            done=self.done,
            safe=self.safe,
            bench_s=(self.t_ns - t_start) / NS,
            wall_s=time.monotonic() - wall0,
            deadline_misses=self.clock.deadline_misses,
            worst=self.limits.largest(),
            longest_stall_s=self.longest_stall_s,
            watchdog_s=self.watchdog_s,
        )

    def _flush_quietly(self) -> None:
        """Hand on the last readings; a failing listener (a full disk) is a problem noted."""
        try:
            self._buf.flush()
        except Exception as exc:
            text = f"recording the last readings failed: {exc}"
            if text not in self.safe.problems:
                self.safe.problems.append(text)

    def _note_stop(self, stop: StopRequest) -> None:
        """Record an operator's stop request as an event, once, from the loop's thread.

        Not from the signal handler that asks: it may run in the middle of a listener.
        """
        if stop.action and stop is not self._stop_noted:
            self._stop_noted = stop
            self._event(EventKind.operator, stop.action, stop.state.value, detail=stop.reason)

    def _at_boundary(self) -> bool:
        """Between engagements: where a 'finish the current one' stop takes effect."""
        return self.step in (Step.SPIN_UP, Step.WAIT_STABLE, Step.COOL_DOWN, Step.DONE)

    def _watchdog(self) -> None:
        while not self._watchdog_stop.wait(0.05):
            if self._watchdog_armed and not self._in_safe:
                stalled = time.monotonic() - self._beat
                self.longest_stall_s = max(self.longest_stall_s, stalled)
                if stalled > self.watchdog_s:
                    self.request_stop(
                        RunState.tripped,
                        f"watchdog: the control loop stalled for more than {self.watchdog_s:g} s",
                        immediate=True,
                        exit_code=EXIT_FAULT,
                    )

    # -- one tick -----------------------------------------------------------------------

    def _tick(self) -> None:
        self.t_ns = self.clock.now_ns()
        self.rig.service()
        self._read()
        self._watch()
        if self._stop_now is not None:  # an immediate stop: no step advances
            return
        self._advance()

    def _read(self) -> None:
        rig, t = self.rig, self.t_ns
        motor = rig.motor
        st = motor.read()
        self.motor_rpm = st.speed_rpm
        counts = rig.encoder.read()
        self.output_rpm = output_rpm = rig.encoder.speed_rpm
        tq = rig.torque_sensor.read()
        voltage = tq.voltage
        self.torque_t, self.torque_nm = voltage.t_ns, tq.torque_nm
        valve = rig.valve
        self.valve_sensed = sensed = valve.sensed()
        self._motor_status = st
        vals = [
            motor.setpoint_rpm,
            st.speed_rpm,
            st.torque_nm,
            output_rpm,
            _VALVE_CODE[valve.commanded],
            _VALVE_CODE.get(sensed, math.nan),
        ]
        hw = rig.hardware
        if hw is not None:
            out = hw.out
            stage = out.stage
            vals += [
                out.sleeve_travel_m,
                float(stage),
                out.sleeve_rad_s * 30.0 / _PI,
                out.dog_rad_s * 30.0 / _PI,
                out.ring_rad_s * 30.0 / _PI,
                out.sensor_torque_nm,
            ]
            if stage != self._last_stage:
                self._last_stage = stage
                self._record_alignments(hw.plant)  # drawn as the sleeve left neutral
                self._event(EventKind.stage, "stage", str(stage), float(stage))
        buf = self._buf
        buf.add(t, vals)
        buf.add_block("encoder_counts", counts.t_ns, counts.values)
        buf.add_block("torque_v", voltage.t_ns, voltage.values)
        buf.add_block("torque_nm", voltage.t_ns, tq.torque_nm)

    def _watch(self) -> None:
        """Limits and device health: trips and faults become stop requests."""
        st = self._motor_status
        if st.fault:
            self._event(EventKind.fault, "motor", f"0x{st.fault_code:04x}")
            self.request_stop(
                RunState.tripped,
                f"device fault: motor drive fault 0x{st.fault_code:04x}",
                immediate=True,
                exit_code=EXIT_FAULT,
            )
        elif self._motor_expected_on and not st.enabled:
            # The drive switched itself off (a quick stop on a lost host heartbeat, its own
            # protection): the run must not go on, nor its next setpoint re-enable it.
            self._event(EventKind.fault, "motor", "disabled by the drive")
            self.request_stop(
                RunState.tripped,
                "device fault: the motor drive left 'operation enabled' by itself "
                "(a quick stop: lost host heartbeat, or its own protection)",
                immediate=True,
                exit_code=EXIT_FAULT,
            )
        check = self.limits.check
        for c in check("motor_speed_rpm", st.speed_rpm):
            self._crossing(c)
        torque_t, torque_nm = self.torque_t, self.torque_nm
        if torque_nm.shape[0]:
            # The largest magnitude, NaN (out-of-range samples, flagged by the sensor's
            # health) ignored as fmax does. Without a NaN (the sum shows one) Python's max
            # gives the same number, cheaper for a tick's few samples.
            ts = torque_nm.tolist()
            total = sum(ts)
            peak = max(map(abs, ts)) if total == total else float(_FMAX(np.abs(torque_nm)))
            self._torque_max = peak
            for c in check("shaft_torque_nm", peak):
                self._crossing(c)
            # Staleness from the samples themselves (cheaper than a health record each tick).
            self._torque_last_ns = torque_t.item(torque_t.shape[0] - 1)
        stale_s = (self.t_ns - self._torque_last_ns) / NS
        for c in check("telemetry_stale_s", max(stale_s, 0.0)):
            self._crossing(c, stale=True)
        if self.step is _DETECT and self._detector is not None:
            det = self._detector
            if det.valve_response_ns is None:
                self._check("valve_response_s", (self.t_ns - det.t_fire_ns) / NS)

    def _check(self, quantity: str, value: float, *, stale: bool = False) -> None:
        for c in self.limits.check(quantity, value):
            self._crossing(c, stale=stale)

    def _crossing(self, c: Crossing, *, stale: bool = False) -> None:
        kind = {"warning": EventKind.warning, "alarm": EventKind.alarm, "trip": EventKind.trip}
        self._event(kind[c.level], c.quantity, c.describe(), c.value)
        if c.level == "trip":
            reason = ("stale telemetry: " if stale else "limit trip: ") + c.describe()
            self.request_stop(
                RunState.tripped,
                reason,
                immediate=True,
                exit_code=EXIT_FAULT if stale else EXIT_TRIPPED,
            )

    # -- the state machine ----------------------------------------------------------------

    @property
    def condition(self) -> Condition:
        """The condition being run."""
        return self.conditions[min(self.cond_i, len(self.conditions) - 1)]

    def _elapsed(self) -> float:
        return (self.t_ns - self._step_t0) / NS

    def _set_step(self, step: Step) -> None:
        self.step = step
        self._step_t0 = self.t_ns
        self._since = None
        idx = list(Step).index(step)
        detail = "" if step in (Step.DONE, Step.SAFE) else _describe(self.condition)
        self._event(EventKind.step, step.value, "recover" if self._recovering else "", idx, detail)

    def _enter(self, step: Step) -> None:
        self._set_step(step)
        rig, s, c = self.rig, self.steps, self.condition
        if step is Step.SPIN_UP:
            if rig.hardware is not None:
                # A simulated plant's brake takes the condition's setting, else its own; on
                # a real rig the operator sets it (bench/run.py tells them).
                brake = c.brake_field_current_a
                rig.hardware.plant.set_brake_field_current_a(
                    self._plant_brake if brake is None else brake
                )
            if not self._motor_enabled():
                rig.motor.enable()
            self._motor_expected_on = True
            rig.motor.set_speed_rpm(c.motor_rpm)
        elif step is Step.RELEASE:
            rig.valve.release()
        elif step is Step.SET_DSPEED:
            self._dspeed_mean.clear()
        elif step is Step.FIRE:
            rig.valve.engage()
            # Hold the drive where it is: the last setpoint followed one tick's 10 ms encoder
            # speed, which may carry a count's flip (1.46 rpm) the motor has not taken up.
            rig.motor.set_speed_rpm(self.motor_rpm)
            dspeed = self._dspeed_mean.mean
            self._detector = EngagementDetector(
                self.t_ns,
                dspeed,
                lock_tolerance_rpm=s.lock_tolerance_rpm,
                confirm_s=s.lock_confirm_s,
            )
            self._set_step(Step.DETECT)

    def _motor_enabled(self) -> bool:
        return bool(self._motor_status.enabled)

    def _held(self, ok: bool, seconds: float) -> bool:
        """True once ok has held for seconds (reset when it breaks)."""
        if not ok:
            self._since = None
            return False
        if self._since is None:
            self._since = self.t_ns
        return (self.t_ns - self._since) / NS >= seconds

    def _advance(self) -> None:
        s, step = self.steps, self.step
        if step is _SPIN_UP:
            c = self.condition
            if abs(self.motor_rpm - c.motor_rpm) < s.stable_tolerance_rpm:
                self._enter(Step.WAIT_STABLE)
            elif self._elapsed() > s.spin_up_timeout_s:
                self._fail_run(
                    f"spin-up: {self.motor_rpm:.0f} of {c.motor_rpm:g} rpm after "
                    f"{s.spin_up_timeout_s:g} s"
                )
        elif step is _WAIT_STABLE:
            c = self.condition
            tol = s.stable_tolerance_rpm
            ok = (
                abs(self.motor_rpm - c.motor_rpm) < tol and abs(self.output_rpm - c.motor_rpm) < tol
            )
            if self._held(ok, s.stable_settle_s):
                self._enter(Step.RELEASE)
            elif self._elapsed() > s.stable_timeout_s:
                self._fail_run(
                    f"wait_stable: motor {self.motor_rpm:.1f} rpm, output "
                    f"{self.output_rpm:.1f} rpm not within {tol:g} rpm of {c.motor_rpm:g} rpm "
                    f"after {s.stable_timeout_s:g} s"
                )
        elif step is _RELEASE:
            if self._elapsed() >= s.release_s and self.valve_sensed is ValveState.RELEASE:
                self._enter(Step.SET_DSPEED)
            elif self._elapsed() > s.release_s + 1.0:
                self._fail_run("release: the valve's pressure switch never showed 'release'")
        elif step is _SET_DSPEED:
            target = self._track_dspeed()
            err = (self.output_rpm - self.motor_rpm) - target  # NaN breaks the hold
            if self._held(abs(err) < s.dspeed_tolerance_rpm, s.dspeed_settle_s):
                self._enter(Step.ARM)
            elif self._elapsed() > s.dspeed_timeout_s:
                self._finish_engagement(
                    None,
                    f"speed difference {target:+g} rpm not reached in {s.dspeed_timeout_s:g} s",
                )
        elif step is _ARM:
            self._track_dspeed()  # a NaN encoder speed: arm's check below stops the run
            if self._elapsed() >= s.arm_s:
                problem = self._arm_problem()
                if problem:
                    self._fail_run(f"arm: {problem}")
                else:
                    self._enter(Step.FIRE)
        elif step is _DETECT:
            det = self._detector
            assert det is not None
            self._detect(det, self.output_rpm - self.motor_rpm)
            if det.lock_ns is not None:
                self._set_step(Step.HOLD)
            elif self._elapsed() > s.detect_timeout_s:
                self._finish_engagement(
                    det.result(), f"not engaged within {s.detect_timeout_s:g} s of firing"
                )
        elif step is _HOLD:
            det = self._detector
            assert det is not None and det.lock_ns is not None
            window_ns = min(s.hold_s, 0.2) * NS
            if self.t_ns <= det.lock_ns + window_ns:
                self._detect(det, math.nan)
            if (self.t_ns - det.lock_ns) / NS >= s.hold_s:
                self._finish_engagement(det.result(), "")
        elif step is _COOL_DOWN:
            if self._elapsed() >= s.cool_down_s:
                self.cond_i += 1
                if self.cond_i >= len(self.conditions):
                    self._set_step(Step.DONE)
                else:
                    self._enter(Step.SPIN_UP)

    def _record_alignments(self, plant: Plant) -> None:
        """Record the starting angles the simulated plant has drawn since the last call
        (plant alignment "random": one per engagement, drawn as the sleeve leaves neutral,
        so the stage it starts follows)."""
        drawn = plant.alignments
        for _t, gear, angle in drawn[self._n_aligned :]:
            self._event(
                EventKind.info, "alignment", f"{angle:+.4f} rad", angle,
                f"gear {gear}: the prong's starting angle the simulated plant drew, "
                + _ALIGNMENT_FROM[plant.synchronizer],
            )  # fmt: skip
        self._n_aligned = len(drawn)

    def _check_lock_against_plant(self, det: Detection) -> None:
        """On a simulated rig, warn when a detected lock-up is one the plant does not have.

        Called as the bench takes an engagement as done (the end of HOLD, or a recovery's).
        The bench judges by what a real rig shows (speeds matched, then held); the simulated
        plant knows whether the sleeve really locked. A speed difference that dies away with
        the prong still on the teeth looks like a lock-up to the detector.
        """
        hw = self.rig.hardware
        if hw is None or hw.out.locked:
            return
        s = self.steps
        what = "a recovery" if self._recovering else f"condition {self.condition.index}"
        after_s = (self.t_ns - det.lock_ns) / NS if det.lock_ns is not None else math.nan
        detail = (
            f"{what}: the detector saw lock-up (speeds within {s.lock_tolerance_rpm:g} rpm "
            f"for {s.lock_confirm_s * 1e3:g} ms) but the simulated plant is not engaged "
            f"(stage {hw.out.stage}) {after_s:.2f} s after; the bench takes it as "
            "engaged, as it would on a real rig"
        )
        self._event(EventKind.warning, "lock detection", "not locked", math.nan, detail)
        if self._notify is not None:
            try:  # a line on a terminal that has gone must not stop the control loop
                self._notify(f"warning: {detail}")
            except Exception:
                pass

    def _detect(self, det: EngagementDetector, dspeed_rpm: float) -> None:
        """Feed the detector this tick's readings (the torque's largest |value| from _watch)."""
        torque = self.torque_nm
        mag = np.abs(torque) if torque.shape[0] else None
        det.update_abs(
            self.t_ns, dspeed_rpm, self.torque_t, mag, self._torque_max, self.valve_sensed
        )

    def _target_dspeed(self) -> float:
        if self._recovering:
            return self.steps.recover_dspeed_rpm
        return self.condition.signed_dspeed_rpm

    def _track_dspeed(self) -> float:
        """Command the drive the difference away from the output side and add the tick's
        reading of it to the mean recorded at firing; return the target difference.

        Without an encoder speed (NaN) the last command stays in force.
        """
        target = self._target_dspeed()
        if self.output_rpm == self.output_rpm:
            self.rig.motor.set_speed_rpm(self.output_rpm - target)
        self._dspeed_mean.update(self.t_ns, self.output_rpm - self.motor_rpm)
        return target

    def _arm_problem(self) -> str:
        h = self.rig.torque_sensor.health()
        if h.stale:
            return "torque telemetry is stale"
        if self.valve_sensed is not ValveState.RELEASE:
            return f"valve pressure switch shows {self.valve_sensed}, not 'release'"
        if not math.isfinite(self.output_rpm):
            return "no encoder speed"
        if not math.isfinite(self.motor_rpm):
            return "no motor speed"
        if self.rig.encoder.health().stale:
            # Its speed would be the last one it gave: the difference could be anything.
            return "encoder counts are stale"
        return ""

    def _finish_engagement(self, det: Detection | None, failure: str) -> None:
        if det is not None and det.engaged:
            self._check_lock_against_plant(det)
        if self._recovering:
            self._recovering = False
            if det is None or not det.engaged:
                self._fail_run(
                    f"could not re-engage after condition {self.condition.index}: {failure}"
                )
                return
            self._event(EventKind.info, "recovered", f"condition {self.condition.index}")
            self._set_step(Step.COOL_DOWN)
            return
        c = self.condition
        values, units = row_fields(c, det)
        reasons = [failure] if failure else []
        crit = self.criteria
        if det is not None and det.engaged:
            lo_hi = crit.torque_peak_nm
            if lo_hi is not None and not (lo_hi[0] <= det.torque_peak_nm <= lo_hi[1]):
                reasons.append(
                    f"torque peak {det.torque_peak_nm:.2f} Nm outside [{lo_hi[0]:g}, {lo_hi[1]:g}]"
                )
            t_max = crit.max_engaging_time_s
            if t_max is not None and det.engaging_time_s > t_max:
                reasons.append(
                    f"engaging time {det.engaging_time_s * 1e3:.0f} ms over {t_max * 1e3:.0f} ms"
                )
            self._check("engaging_time_s", det.engaging_time_s)
        elif not crit.must_engage:
            reasons = []
        passed = not reasons
        row = ResultRow(self.t_ns, c.index, values, units, passed, "; ".join(reasons))
        self.rows.append(row)
        self.done.append(c.index)
        self._emit(row)
        if self._on_row is not None:
            self._on_row(row)
        if det is not None and det.engaged:
            self._set_step(Step.COOL_DOWN)
        else:
            # The sleeve is not in the dog gear: get it back in before the next condition.
            self._recovering = True
            self._enter(Step.RELEASE)

    def _fail_run(self, reason: str) -> None:
        self.request_stop(RunState.tripped, reason, immediate=True, exit_code=EXIT_TRIPPED)

    # -- the safe state -------------------------------------------------------------------

    def _safe_state(self) -> None:
        """Valve released, motor ramped down and disabled; cannot be skipped, times out.

        Nothing in here may end it early: every device call is guarded (any exception,
        a KeyboardInterrupt or SystemExit included, is a recorded problem), the release
        and the zero command are repeated each tick until they go through, a failed read
        of the other devices still follows the motor down, and the drive is disabled at
        the end whatever happened before.
        """
        self._in_safe = True
        restore = self._hold_interrupts()
        try:
            try:
                self._safe_steps()
            except BaseException as exc:  # whatever it was, the drive goes off
                self.safe.problems.append(
                    f"safe state: cut short by {type(exc).__name__}: {exc}; drive disabled"
                )
                try:
                    self.rig.motor.disable()
                except BaseException as exc2:
                    self.safe.problems.append(f"safe state: motor disable failed: {exc2}")
        finally:
            restore()
            self._in_safe = False
        seen: set[str] = set()
        for req in self._safe_stops:  # each action once: a held key must not flood the log
            if req.action and req.action not in seen:
                seen.add(req.action)
                try:
                    self._event(
                        EventKind.operator,
                        req.action,
                        "ignored",
                        detail=f"{req.reason} (during the safe state, which ran to its end)",
                    )
                except Exception as exc:  # the run's own recording problem is reported
                    self.safe.problems.append(f"recording {req.action} failed: {exc}")
        self._safe_stops.clear()

    def _hold_interrupts(self) -> Callable[[], None]:
        """Turn Ctrl-C into a noted request while the safe state runs; return the undo.

        Python's own handler (library use, no operator handlers installed) raises
        KeyboardInterrupt wherever the loop is, which no guard around the device calls can
        fully cover. The operator handlers of bench.run already only ask for a stop, and
        are left as they are. Only the main thread can change a handler.
        """
        if threading.current_thread() is not threading.main_thread():
            return lambda: None
        if signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
            return lambda: None

        def noted(_sig: int, _frame: object) -> None:
            self._safe_stops.append(
                StopRequest(RunState.aborted, "Ctrl-C", True, EXIT_ABORTED, "ctrl-c")
            )

        old = signal.signal(signal.SIGINT, noted)

        def restore() -> None:
            signal.signal(signal.SIGINT, old)

        return restore

    def _safe_steps(self) -> None:
        rig, rep = self.rig, self.safe

        def problem(text: str) -> None:  # once each: a loop must not flood the reason
            if text not in rep.problems:
                rep.problems.append(text)

        def guarded(what: str, fn: Callable[[], object]) -> bool:
            try:
                fn()
                return True
            except BaseException as exc:
                problem(f"safe state: {what} failed: {type(exc).__name__}: {exc}")
                return False

        self.t_ns = self.clock.now_ns()
        rep.started_ns = self.t_ns
        self.step = Step.SAFE
        guarded(
            "recording the safe state",
            lambda: self._event(
                EventKind.step, "safe", self._stop.reason if self._stop else "done"
            ),
        )
        released_cmd = guarded("valve release", rig.valve.release)
        zero_cmd = guarded("motor to zero", lambda: rig.motor.set_speed_rpm(0.0))
        deadline = self.t_ns + round(self.steps.stop_ramp_timeout_s * NS)
        valve_deadline = self.t_ns + round(_VALVE_SAFE_TIMEOUT_S * NS)
        next_t = self.t_ns
        clock_failures = 0
        while True:
            # Retried until they go through: one lost frame must not leave the valve
            # engaged or the drive holding its last setpoint.
            if not released_cmd:
                released_cmd = guarded("valve release", rig.valve.release)
            if not zero_cmd:
                zero_cmd = guarded("motor to zero", lambda: rig.motor.set_speed_rpm(0.0))
            try:
                self.t_ns = self.clock.now_ns()
                rig.service()
                self._read()
            except BaseException as exc:
                problem(f"safe state: reading the devices failed: {type(exc).__name__}: {exc}")
                try:  # the drive alone, if its link still works
                    st = rig.motor.read()
                    self._motor_status, self.motor_rpm = st, st.speed_rpm
                except BaseException as exc2:
                    problem(f"safe state: reading the drive failed: {type(exc2).__name__}: {exc2}")
                    self.motor_rpm = math.nan
            if rep.entered_ns < 0 and released_cmd and self.valve_sensed is ValveState.RELEASE:
                rep.entered_ns = self.t_ns
                guarded(
                    "recording the safe state",
                    lambda: self._event(
                        EventKind.info, "safe state entered", "valve released, motor to 0"
                    ),
                )
            # A faulted or disabled drive (the I/O unit's watchdog disables an analog one)
            # cannot ramp: the motor coasts, and waiting for standstill would only time out.
            st = self._motor_status
            stopped = abs(self.motor_rpm) < _STANDSTILL_RPM or st.fault or not st.enabled
            released = rep.entered_ns >= 0 or self.t_ns >= valve_deadline
            # A drive that is off needs no zero command (and may refuse one).
            commanded = zero_cmd or st.fault or not st.enabled
            if (stopped and released and commanded) or self.t_ns >= deadline:
                if not stopped:
                    speed = "unknown" if math.isnan(self.motor_rpm) else f"{self.motor_rpm:.0f}"
                    problem(
                        f"safe state: motor still at {speed} rpm after "
                        f"{self.steps.stop_ramp_timeout_s:g} s; disabled anyway"
                    )
                break
            if st.fault or not st.enabled:
                # A faulted or disabled drive cannot ramp: make sure it stays off.
                guarded("motor disable", rig.motor.disable)
            next_t += self.clock.tick_ns
            try:
                self.clock.wait_until(next_t)
                clock_failures = 0
            except BaseException as exc:  # go on: the deadline bounds the loop
                problem(f"safe state: clock failed: {type(exc).__name__}: {exc}")
                clock_failures += 1
                if clock_failures >= 50:  # a clock that never advances again: stop waiting
                    break
        disabled = guarded("motor disable", rig.motor.disable) or guarded(
            "motor disable (again)", rig.motor.disable
        )
        if rep.entered_ns < 0:
            problem("safe state: the valve's pressure switch never showed 'release'")
        rep.complete_ns = self.t_ns
        guarded(
            "recording the safe state",
            lambda: self._event(
                EventKind.info,
                "safe state complete",
                "motor disabled" if disabled else "motor NOT disabled",
                (rep.complete_ns - rep.started_ns) / NS,
            ),
        )

    # -- output ---------------------------------------------------------------------------

    def _emit(self, sample: Sample) -> None:
        if self._emit_fn is None:
            return
        if not self._in_safe:
            self._emit_fn(sample)
            return
        try:  # in the safe state a failed listener (a full disk) must not stop the cleanup
            self._emit_fn(sample)
        except Exception as exc:
            text = f"safe state: recording failed: {exc}"
            if text not in self.safe.problems:
                self.safe.problems.append(text)

    def _event(
        self,
        kind: EventKind,
        name: str,
        value: str = "",
        number: float = math.nan,
        detail: str = "",
    ) -> None:
        self._emit(Event(self.t_ns, kind, name, value, number, detail))


def _describe(c: Condition) -> str:
    return f"condition {c.index}: {c.motor_rpm:g} rpm, {c.signed_dspeed_rpm:+g} rpm" + (
        f", repeat {c.repeat}" if c.repeat else ""
    )
