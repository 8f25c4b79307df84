"""One engagement on the test rig of ch. 7.2, done the bench's way, on the Plant.

Engaged at a speed, released, the motor moved by the speed difference under its own
speed controller, the valve fired, and the engagement watched until lock-up. This drives
the same Plant (and so the same compiled kernel) the bench steps; only the sequence is
scripted here, in ticks of a few milliseconds (event times come from the kernel's own
step-exact events, not from the tick).
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np

from sim import layout as L
from sim.result import (
    Event,
    Result,
    ShiftMetrics,
    dspeed_at,
    engagement_facts,
    failure_reason,
    phases_reached,
)
from sim.scenario import RIG_RELEASE_TIMEOUT_S, RIG_SPEED_TIMEOUT_S, Scenario
from sim.simulate import Plant, SimulationError, record_buffer, recorded_channels

_TICK_S = 5e-3
# The drive holds the speed difference when within this of it (rpm).
_SPEED_TOL_RPM = 0.5


def simulate_rig(
    scenario: Scenario, progress: Callable[[float, float], None] | None = None
) -> Result:
    """Run one rig engagement; the torque reported is the torque-sensor shaft's."""
    prm = scenario.params
    plant = Plant(
        prm,
        gear=1,
        motor_rpm=scenario.motor_rpm,
        topology="rig",
        synchronizer=scenario.synchronizer,
    )
    p = plant._p
    dt = p[L.DT]
    every = plant._every
    tick = max(every, round(_TICK_S / dt / every) * every)  # whole sample periods
    t_max = scenario.duration_s
    rec = record_buffer(int(t_max / (dt * every)) + 2)
    k = 0
    steps: list[Event] = []

    def run_for(
        seconds: float,
        until: Callable[[], bool] | None = None,
        each: Callable[[], None] | None = None,
    ) -> bool:
        """Tick for seconds, or until until() holds (then return True); each() every tick."""
        nonlocal k
        n_ticks = max(1, round(seconds / (tick * dt)))
        for _ in range(n_ticks):
            if plant.t_s + tick * dt > t_max + 1e-12:
                return False
            if each is not None:
                each()
            k = plant.advance(tick, rec, k)
            if progress is not None:
                progress(plant.t_s, t_max)
            if until is not None and until():
                return True
        return until is None

    def run_n(n_steps: int) -> None:
        nonlocal k
        k = plant.advance(n_steps, rec, k)

    def mark(value: str) -> None:
        steps.append(Event(plant.t_s, "step", value))

    run_for(scenario.lead_s)
    mark("release")
    t_release = plant.t_s
    plant.command(shift_force=-1.0)
    if not run_for(RIG_RELEASE_TIMEOUT_S, lambda: plant._d[L.D_MODE] == L.M_NEUTRAL):
        raise SimulationError(
            f"the sleeve did not reach neutral within {RIG_RELEASE_TIMEOUT_S} s of the release"
        )
    plant.command(shift_force=0.0)
    # Set the speed difference against the output side: the drive follows the coasting
    # brake shaft (its true speed, which the bench's encoder readings average to), offset
    # by the difference, until the valve fires.
    # dw: output side minus motor side, > 0 with the sleeve faster.
    sign = 1.0 if scenario.direction == "sleeve-faster" else -1.0
    dw = sign * prm.control.dspeed_rpm * math.pi / 30.0
    mark(f"speed difference {sign * prm.control.dspeed_rpm:+g} rpm")

    tol = _SPEED_TOL_RPM * math.pi / 30.0

    def follow() -> None:
        plant.command(motor_speed_rpm=(plant._y[L.W_H] - dw) * 30.0 / math.pi)

    # Settled as the bench's set_dspeed step takes it (bench/sequencer.py): within the
    # tolerance without a break for settle_s, not at the first pass of the speed loop's
    # overshoot.
    since = math.nan  # when the difference last came within the tolerance

    def settled() -> bool:
        nonlocal since
        if abs(plant._y[L.W_H] - plant._y[L.W_M] - dw) >= tol:
            since = math.nan
            return False
        if math.isnan(since):
            since = plant.t_s
        return plant.t_s - since >= scenario.settle_s - 1e-12

    wait_s = RIG_SPEED_TIMEOUT_S + scenario.settle_s
    if run_for(wait_s, settled, follow):
        mark("fire")
        t_fire = plant.t_s
        locked = _fire(plant, scenario, every, run_n)
        if not locked:
            left = scenario.engage_timeout_s - (plant.t_s - t_fire)
            locked = left > 0 and run_for(left, lambda: plant._d[L.D_LOCK] > 0.0)
        t_lock = (
            next(e.t_s for e in plant.events() if e.kind == "lock" and e.t_s >= t_fire)
            if locked
            else float("nan")
        )
        if locked:
            run_for(scenario.tail_s)
        mark("end")
        slots = recorded_channels(rec, k)
        metrics = _metrics(slots, t_release, t_fire, t_lock, plant.t_s, p, scenario, locked)
    else:
        # Not fired, as the bench's set_dspeed step gives up (bench/sequencer.py): the
        # engagement is not done, and the result says why.
        mark("end")
        slots = recorded_channels(rec, k)
        capped = plant.t_s + tick * dt > t_max + 1e-12
        why = (
            "the run ended (max_duration_s) before the valve fired"
            if capped
            else f"speed difference {sign * prm.control.dspeed_rpm:+g} rpm not held within "
            f"{_SPEED_TOL_RPM} rpm for {scenario.settle_s:g} s in {wait_s:g} s: the valve was "
            "not fired (the drive's speed loop, rig.motor_kp and rig.motor_ki)"
        )
        nan = float("nan")
        metrics = _engagement(t_release, nan, nan, plant.t_s, False, nan, nan, why)
    # What the rig has, under the rig's names (sim.layout.RIG_CHANNELS): the torque-sensor
    # shaft carries the output-shaft slot, the brake the hub slot (sim.layout.pack).
    channels = {name: slots[slot] for name, slot, _ in L.RIG_CHANNELS}
    units = {name: unit for name, _, unit in L.RIG_CHANNELS}
    events = sorted(plant.events() + steps, key=lambda e: e.t_s)
    res = Result(channels=channels, units=units, events=events)
    res.shifts = [metrics]
    return res


def _fire(plant: Plant, scenario: Scenario, every: int, advance: Callable[[int], None]) -> bool:
    """Fire the valve: after valve_delay_s the force rises to F_a with valve_rise_s.

    Stepped one sample period at a time while the force changes (a 5 ms tick would be
    coarser than the rise); returns whether the sleeve locked up meanwhile.
    """
    delay, rise = scenario.valve_delay_s, scenario.valve_rise_s
    if delay <= 0.0 and rise <= 0.0:
        plant.command(shift_force=1.0)
        return False
    t0 = plant.t_s
    while True:
        age = plant.t_s - t0
        if age < delay:
            force = 0.0
        elif rise > 0.0:
            force = 1.0 - math.exp(-(age - delay) / rise)
        else:
            force = 1.0
        if force > 0.999:
            plant.command(shift_force=1.0)
            return False
        plant.command(shift_force=force)
        advance(every)
        if plant._d[L.D_LOCK] > 0.0:
            return True
        if age > scenario.engage_timeout_s:
            return False


def _metrics(
    ch: dict[str, np.ndarray],
    t_release: float,
    t_fire: float,
    t_lock: float,
    t_end: float,
    p: np.ndarray,
    scenario: Scenario,
    locked: bool,
) -> ShiftMetrics:
    """The rig's engagement metrics: torque-sensor peak, engaging time, speed difference."""
    t = ch["t"]
    post = scenario.params.numerics.post_lock_window_s
    stop = min(t_lock + post, t_end) if locked else t_end
    window = (t >= t_fire) & (t <= stop)
    peak = float(np.max(np.abs(ch["t_outshaft"][window]))) if window.any() else float("nan")
    dspeed, travel = engagement_facts(ch, 1, t_fire, stop)
    failure = (
        ""
        if locked
        else failure_reason(
            p[L.VARIANT] == L.VAR_UNILATERAL,
            dspeed,
            travel,
            t_end - t_fire,
            *phases_reached(ch, t_fire, stop),
            dspeed_at(ch, 1, stop),
        )
    )
    return _engagement(t_release, t_fire, t_lock, t_end, locked, peak, dspeed, failure)


def _engagement(
    t_release: float,
    t_fire: float,
    t_lock: float,
    t_end: float,
    engaged: bool,
    peak: float,
    dspeed: float,
    failure: str,
) -> ShiftMetrics:
    """A rig engagement's metrics: from neutral into its one gear, the sensor's torque."""
    return ShiftMetrics(
        from_gear=0,
        to_gear=1,
        engaged=engaged,
        start_s=t_release,
        engage_start_s=t_fire,
        lock_s=t_lock,
        end_s=t_end,
        torque_peak_nm=peak,
        max_jerk_mps3=float("nan"),  # no vehicle on the rig
        phases=(),
        dspeed_rpm=dspeed,
        failure=failure,
        torque_channel="t_sensor",
    )
