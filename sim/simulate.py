"""simulate(scenario) -> Result, and the Plant the bench steps tick by tick.

Both drive the same compiled loop, ``sim.kernel.run``: simulate() with the shift
controller of ch. 9.4 inside the loop, the Plant with commands from outside it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from sim import layout as L
from sim.kernel import run
from sim.params import Params
from sim.result import Event, Result, decode_events, shift_metrics
from sim.scenario import Scenario, engaged_state, packed_params, rigid_halfshaft_gain
from sim.synchronizer import begin_engagement, release

_EVENT_CAPACITY = 20000
_CHUNK_S = 0.05
# Where the prong meets the ring teeth when an engagement starts: the parameters'
# ring_phase_rad every time, or drawn afresh over one tooth pitch, as on a real rig.
ALIGNMENTS = ("fixed", "random")


class SimulationError(RuntimeError):
    """The simulation cannot go on: a non-finite state, or a rig step that never completed."""


def check_finite(y: np.ndarray, t: float, dt: float) -> None:
    """Raise SimulationError if the state has become non-finite."""
    if not math.isfinite(y.sum()):  # any inf or nan makes the sum non-finite
        # Semi-implicit Euler is stable for omega dt < 2 on every spring-inertia pair (and
        # c dt / J < 2 on every damper): a very stiff spring or a very light inertia needs
        # a smaller step.
        raise SimulationError(
            f"the state became non-finite by t = {t:.4f} s with numerics.dt_s = {dt:g} s: "
            "the step is too large for the stiffest spring or the lightest inertia; set a "
            "smaller [numerics] dt_s, or soften that element"
        )


def kernel_params(p: np.ndarray) -> tuple[float, ...]:
    """The parameter vector as the kernel takes it: a tuple.

    A tuple cannot alias the state arrays the loop writes, so the compiler keeps the
    parameters in registers instead of reloading them after every store (about 1.5x
    faster than passing the array).
    """
    return tuple(float(v) for v in p)


def _entry_point(args: tuple[Any, ...]) -> Callable[..., tuple[float, int]]:
    """run() compiled for these arguments' types, called without numba's dispatcher.

    The dispatcher matches the types of every argument on every call (the 113 parameters
    included), about a microsecond that the bench's 1 kHz loop pays each tick for arguments
    whose types never change. Falls back to run() itself when numba offers no such entry
    (the JIT disabled, another numba).
    """
    try:
        sig = tuple(run.typeof_pyval(a) for a in args)
        return run.overloads[sig].entry_point  # type: ignore[attr-defined]
    except (AttributeError, KeyError, TypeError, ValueError):
        return run


# run()'s entry point for a Plant's arguments, by the length of the parameter tuple: every
# Plant passes the same types (its own arrays, a record buffer, a tuple of that length), so
# one lookup serves them all (it takes about a millisecond: numba types 113 floats).
_ENTRY_POINTS: dict[int, Callable[..., tuple[float, int]]] = {}


def _plant_entry_point(args: tuple[Any, ...]) -> Callable[..., tuple[float, int]]:
    key = len(args[2])
    fn = _ENTRY_POINTS.get(key)
    if fn is None:
        fn = _ENTRY_POINTS[key] = _entry_point(args)
    return fn


def record_buffer(n_samples: int) -> np.ndarray:
    """Room for n_samples recorded samples: one row per channel (layout.CHANNELS)."""
    return np.empty((L.NCH, n_samples))


def _like_record_buffer(rec: np.ndarray) -> bool:
    """rec, which Plant.advance has checked is a writable 2-D float64 buffer, also has
    record_buffer's memory layout (C order, aligned), and so its numba type."""
    f = rec.flags
    return bool(f.c_contiguous and f.aligned)


def recorded_channels(rec: np.ndarray, k: int) -> dict[str, np.ndarray]:
    """The first k samples of every channel of a record buffer, by name.

    One copy of the used part (a buffer sized for the longest run would otherwise stay alive
    with the result); the channels are contiguous rows of it.
    """
    used = np.ascontiguousarray(rec[:, :k])
    return {name: used[i] for i, (name, _) in enumerate(L.CHANNELS)}


def _record_every(p: np.ndarray, sample_period_s: float) -> int:
    return max(1, round(sample_period_s / p[L.DT]))


def simulate(scenario: Scenario, progress: Callable[[float, float], None] | None = None) -> Result:
    """Run a shift scenario to the end of its last shift (plus a short tail)."""
    if scenario.topology == "rig":
        from sim.rig import simulate_rig  # the rig drives this module's Plant

        return simulate_rig(scenario, progress)
    p = packed_params(scenario)
    gear0 = scenario.gears[0] - 1
    y, d = engaged_state(
        p, gear0, scenario.motor_rpm * math.pi / 30.0, scenario.params.control.demand_torque_nm
    )
    shift_to, shift_t = scenario.shift_arrays()
    dt = p[L.DT]
    every = _record_every(p, scenario.params.numerics.sample_period_s)
    t_max = scenario.duration_s
    n_rows = int(t_max / (dt * every)) + 2
    rec = record_buffer(n_rows)
    ev = np.empty((_EVENT_CAPACITY, 3))  # only rows [:cnt] are read
    cnt = np.zeros(1, dtype=np.int64)
    t = 0.0
    k = 0
    chunk = max(every, round(_CHUNK_S / dt / every) * every)
    n_total = round(t_max / dt)
    done = 0
    pk = kernel_params(p)
    while done < n_total:
        n = min(chunk, n_total - done)
        t, k = run(y, d, pk, t, n, every, rec, k, ev, cnt, shift_to, shift_t)
        check_finite(y, t, dt)
        done += n
        if progress is not None:
            progress(t, t_max)
        if int(d[L.D_SHIFT_K]) >= scenario.n_shifts and t >= d[L.D_T_V_END] + scenario.tail_s:
            break
    channels = recorded_channels(rec, k)
    units = dict(L.CHANNELS)
    events = decode_events(ev, int(cnt[0]))
    res = Result(
        channels=channels,
        units=units,
        events=events,
        events_dropped=max(0, int(cnt[0]) - _EVENT_CAPACITY),
    )
    gains = (rigid_halfshaft_gain(p, 0), rigid_halfshaft_gain(p, 1), rigid_halfshaft_gain(p, 2))
    res.shifts = shift_metrics(
        channels,
        events,
        scenario.gears,
        scenario.params.numerics.post_lock_window_s,
        gains,
        unilateral=p[L.VARIANT] == L.VAR_UNILATERAL,
    )
    return res


class PlantOutputs(NamedTuple):
    """What the plant's sensors and the bench can read after a step.

    An immutable NamedTuple, not a frozen dataclass: the bench makes one every tick, and
    a frozen dataclass's __init__ costs several times as much (docs/decisions.md).
    """

    t_s: float
    motor_rad_s: float
    sleeve_rad_s: float
    dog_rad_s: float
    ring_rad_s: float  # the target gear's guide ring
    halfshaft_torque_nm: float
    output_torque_nm: float
    sleeve_travel_m: float
    stage: int
    substate: int
    locked: bool
    motor_torque_nm: float  # the torque the motor applies (its speed loop's output in speed mode)
    sensor_torque_nm: float  # where the torque sensor sits: the output shaft
    encoder_angle_rad: float  # the shaft the encoder sits on
    encoder_rad_s: float
    shift_force: float  # fraction of F_a pushing (+) or pulling (-) the sleeve


class Plant:
    """The powertrain and synchronizer, stepped by the bench with external commands.

    Same kernel as simulate(): the shift controller is bypassed, the motor torque and the
    shift force come from the caller. Commands hold until changed.
    """

    def __init__(
        self,
        params: Params | None = None,
        gear: int = 1,
        motor_rpm: float = 1500.0,
        motor_torque_nm: float = 0.0,
        sample_period_s: float | None = None,
        *,
        topology: str = "vehicle",
        synchronizer: str = "bilateral",
        alignment: str = "fixed",
        alignment_seed: int = 0,
    ) -> None:
        """Start engaged in ``gear`` at ``motor_rpm``.

        Vehicle: the motor in torque mode at ``motor_torque_nm``. Rig: the drive's speed
        loop holding ``motor_rpm`` against the brake.

        alignment: where the prong starts against the target ring's teeth when an
        engagement leaves neutral. "fixed": ring_phase_rad of the parameters, every time
        (reproducible, the fitted model). "random": drawn uniformly over one tooth pitch
        for each engagement from a generator seeded with ``alignment_seed``, as on a real
        rig, where nothing sets the teeth's angles at firing; the angles drawn are in
        ``alignments`` and in ``events()``.
        """
        if alignment not in ALIGNMENTS:
            raise ValueError(
                f"alignment = {alignment!r}: must be 'fixed' (the parameters' ring_phase_rad "
                "at every engagement) or 'random' (drawn over one tooth pitch each time)"
            )
        self.alignment = alignment
        self._align_rng = np.random.default_rng(alignment_seed) if alignment == "random" else None
        # (time, gear 1-3, angle in rad) of each engagement's drawn starting angle.
        self.alignments: list[tuple[float, int, float]] = []
        self.topology = topology
        self.synchronizer = synchronizer
        self.params = params or Params()
        self._p = L.pack(self.params, topology, synchronizer)
        self._pk = kernel_params(self._p)
        if gear not in (1, 2, 3) or (topology == "rig" and gear != 1):
            raise ValueError(
                f"gear = {gear!r}: the rig topology has gear 1 only"
                if topology == "rig"
                else f"gear = {gear!r}: gears are 1, 2, 3"
            )
        self._y, self._d = engaged_state(
            self._p, gear - 1, motor_rpm * math.pi / 30.0, motor_torque_nm
        )
        self._d[L.D_EXT] = L.EXT_TORQUE
        self._d[L.D_TM_EXT] = motor_torque_nm
        self._d[L.D_FEXT] = 1.0
        self._d[L.D_TLIM_EXT] = self._p[L.TLIM]
        if topology == "rig":
            # On the rig the drive's speed loop holds the speed, as at the start of a test.
            self._d[L.D_EXT] = L.EXT_SPEED
            self._d[L.D_WCMD] = motor_rpm * math.pi / 30.0
            self._d[L.D_INTEG] = self._d[L.D_TM] / self._p[L.KI] if self._p[L.KI] > 0 else 0.0
        self._t = 0.0
        self._every = _record_every(
            self._p, sample_period_s or self.params.numerics.sample_period_s
        )
        self._ev = np.zeros((_EVENT_CAPACITY, 3))
        self._cnt = np.zeros(1, dtype=np.int64)
        self._none = np.zeros(0)
        self._rec = record_buffer(0)
        # What outputs() needs of the parameters, as Python floats (they never change).
        p = self._p
        self._k2, self._c2, self._k3, self._c3, self._gd = (
            float(p[i]) for i in (L.K2, L.C2, L.K3, L.C3, L.GD)
        )
        self._gammas = (float(p[L.G1]), float(p[L.G2]), float(p[L.G3]))
        self._on_rig = bool(p[L.TOPO] == L.TOPO_RIG)
        self._fixed_run: Callable[..., tuple[float, int]] | None = None

    def set_brake_field_current_a(self, current_a: float) -> None:
        """Set the rig's eddy-current brake to this field current from the next step on.

        What the operator does on the rig between engagements. Not for every tick: the
        parameter vector is packed anew.
        """
        if current_a == self.params.rig.brake_field_current_a:
            return
        self.params = self.params.replace(rig={"brake_field_current_a": current_a})
        self._p = L.pack(self.params, self.topology, self.synchronizer)
        self._pk = kernel_params(self._p)

    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_fixed_run"] = None  # a compiled entry point does not pickle; found anew
        return state

    @property
    def t_s(self) -> float:
        """Plant time."""
        return self._t

    def command(
        self,
        motor_torque_nm: float | None = None,
        motor_speed_rpm: float | None = None,
        shift_force: float | None = None,
        target_gear: int | None = None,
        torque_limit_nm: float | None = None,
    ) -> None:
        """Set what the bench drives; every command holds until the next one.

        motor_torque_nm: torque mode. motor_speed_rpm: speed mode, the motor's PI speed loop
        (Fig. 5.2 gains) tracks it within the torque limit. shift_force: +1 engage, 0 off,
        -1 release, or a fraction of F_a in between while a valve opens. target_gear: the gear
        the next engagement goes into (sleeve in neutral). torque_limit_nm: the limit of the
        speed loop and of torque commands, at most the motor's (control.torque_limit_nm).
        """
        if motor_torque_nm is not None and motor_speed_rpm is not None:
            raise ValueError("give motor_torque_nm or motor_speed_rpm, not both")
        if torque_limit_nm is not None:
            top = self._p[L.TLIM]
            if not (math.isfinite(torque_limit_nm) and 0.0 <= torque_limit_nm <= top):
                raise ValueError(
                    f"torque_limit_nm = {torque_limit_nm!r}: must be in [0, {top:g}] Nm"
                )
            self._d[L.D_TLIM_EXT] = float(torque_limit_nm)
        if motor_torque_nm is not None:
            lim = self._d[L.D_TLIM_EXT]
            self._d[L.D_TM_EXT] = max(-lim, min(lim, float(motor_torque_nm)))
            self._d[L.D_EXT] = L.EXT_TORQUE
        if motor_speed_rpm is not None:
            if self._d[L.D_EXT] != L.EXT_SPEED:
                self._d[L.D_INTEG] = 0.0
            self._d[L.D_WCMD] = float(motor_speed_rpm) * math.pi / 30.0
            self._d[L.D_EXT] = L.EXT_SPEED
        if target_gear is not None:
            if target_gear not in (1, 2, 3):
                raise ValueError(f"target_gear = {target_gear!r}: gears are 1, 2, 3")
            if self._d[L.D_MODE] != L.M_NEUTRAL:
                raise ValueError("target gear can only change with the sleeve in neutral")
            self._d[L.D_GEAR] = target_gear - 1
        if shift_force is not None:
            if not (math.isfinite(shift_force) and -1.0 <= shift_force <= 1.0):
                raise ValueError(f"shift_force = {shift_force!r}: must be in [-1, +1]")
            if shift_force < 0 and self._d[L.D_LOCK] > 0.0:
                release(self._d)  # the same start of disengagement as simulate()'s phase II
            if shift_force > 0 and self._d[L.D_MODE] == L.M_NEUTRAL:
                self._begin_engagement()
            self._d[L.D_FEXT] = float(shift_force)

    def _begin_engagement(self) -> None:
        """The same start of engagement as simulate()'s phase IV, the prong placed as
        ``alignment`` says."""
        g = int(self._d[L.D_GEAR])
        p = self._p
        if self._align_rng is not None:
            pitch = float(p[L.PITCH])
            if p[L.VARIANT] > 0.0:  # unilateral: from the ring tooth's leading flank
                angle = float(self._align_rng.uniform(0.0, pitch))
            else:  # bilateral: from the groove centre, either side
                angle = float(self._align_rng.uniform(-0.5 * pitch, 0.5 * pitch))
            p = p.copy()
            p[L.RING_PHASE + g] = angle
            self.alignments.append((self._t, g + 1, angle))
        begin_engagement(self._y, self._d, p, g)

    def step(self, dt_s: float, rec: np.ndarray | None = None) -> PlantOutputs:
        """Advance by dt_s, a whole number of integrator steps; optionally record samples
        into rec (record_buffer's layout: one row per channel of layout.CHANNELS)."""
        dt = self._p[L.DT]
        n = round(dt_s / dt)
        if n < 1 or abs(n * dt - dt_s) > 1e-9 * max(dt_s, dt):
            raise ValueError(
                f"dt_s = {dt_s!r}: must be a positive whole number of integrator steps ({dt:g} s)"
            )
        buf = rec if rec is not None else self._rec
        self.advance(n, buf, 0)
        return self.outputs()

    def advance(self, n_steps: int, rec: np.ndarray, k_rec: int) -> int:
        """Advance by n_steps integrator steps, recording into rec from sample k_rec.

        rec has record_buffer's layout (one row per channel, one column per sample). Return
        the next free column. Samples are written every sample period of the plant's clock,
        as simulate() writes them; samples past the end of rec are not written.
        """
        if rec.ndim != 2 or rec.shape[0] != L.NCH:
            # The kernel writes without bounds checks: a buffer of another layout would be
            # written out of bounds or scrambled.
            raise ValueError(
                f"rec of shape {rec.shape}: need ({L.NCH}, samples), see record_buffer()"
            )
        if rec.dtype != np.float64 or not rec.flags.writeable:
            raise ValueError(
                f"rec of dtype {rec.dtype}{'' if rec.flags.writeable else ', read-only'}: "
                "need a writable float64 buffer, see record_buffer()"
            )
        for name, v in (("n_steps", n_steps), ("k_rec", k_rec)):
            # The compiled entry point takes whole numbers as they come (1.5 as 1), so
            # check here what numba's dispatcher would have refused.
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{name} = {v!r}: must be a whole number >= 0")
        k = self._run(int(n_steps), rec, int(k_rec))
        if not math.isfinite(sum(self._y.tolist())):  # cheaper than numpy on 20 values
            check_finite(self._y, self._t, self._p[L.DT])
        return k

    def advance_outputs(self, n_steps: int) -> PlantOutputs:
        """advance(n_steps) without recording, then outputs(): the bench's every tick.

        One copy of the state serves both the finiteness check and the outputs.
        """
        self._run(n_steps, self._rec, 0)
        y = self._y.tolist()
        if not math.isfinite(sum(y)):
            check_finite(self._y, self._t, self._p[L.DT])
        return self._outputs(y)

    def _run(self, n_steps: int, rec: np.ndarray, k_rec: int) -> int:
        args = self._args(n_steps, rec, k_rec)
        fixed = self._fixed_run
        # Every call: a caller's buffer can change its flags; the plant's own cannot.
        plain = rec is self._rec or _like_record_buffer(rec)
        if fixed is not None and plain:
            # The entry point found for the first buffer serves every buffer of the same
            # numba type; another type goes through the dispatcher.
            self._t, k = fixed(*args)
        else:
            self._t, k = run(*args)  # compiled (or loaded) for these types by now
            if plain and fixed is None:
                self._fixed_run = _plant_entry_point(args)
        return int(k)

    def _args(self, n_steps: int, rec: np.ndarray, k_rec: int) -> tuple[Any, ...]:
        """run()'s arguments: the plant's arrays, no shift schedule."""
        return (
            self._y,
            self._d,
            self._pk,
            self._t,
            n_steps,
            self._every,
            rec,
            k_rec,
            self._ev,
            self._cnt,
            self._none,
            self._none,
        )

    def events(self) -> list[Event]:
        """Stage, lock and nudge events since the plant was made, and the starting angles
        drawn with alignment "random" (kind "alignment")."""
        events = decode_events(self._ev, int(self._cnt[0]))
        if not self.alignments:
            return events
        drawn = [Event(t, "alignment", f"{a:+.4f} rad (gear {g})") for t, g, a in self.alignments]
        return sorted(events + drawn, key=lambda e: e.t_s)

    def outputs(self) -> PlantOutputs:
        """Read the plant's outputs now.

        Plain Python on one list of the state: the bench reads this every tick, and calling
        the compiled torque functions from Python would cost more than the arithmetic.
        """
        return self._outputs(self._y.tolist())

    def _outputs(self, y: list[float]) -> PlantOutputs:
        d = self._d.tolist()
        g = int(d[L.D_GEAR])
        gam = self._gammas[g] if g >= 0 else 1.0
        gd = self._gd
        # eq. 9.5 (output shaft / torque-sensor shaft) and the k_3 half-shaft twist.
        t_out = self._k2 * (y[L.TH_S] - gd * y[L.TH_DOUT]) + self._c2 * (
            y[L.W_S] - gd * y[L.W_DOUT]
        )
        t_half = self._k3 * (y[L.TH_DOUT] - y[L.TH_H]) + self._c3 * (y[L.W_DOUT] - y[L.W_H])
        rig = self._on_rig
        # Positional, in field order: the every-tick call, and keywords cost more.
        return PlantOutputs(
            self._t,  # t_s
            y[L.W_M],  # motor_rad_s
            y[L.W_S],  # sleeve_rad_s
            y[L.W_GIN] / gam,  # dog_rad_s
            y[L.W_R + max(g, 0)],  # ring_rad_s
            t_half,  # halfshaft_torque_nm
            t_out,  # output_torque_nm
            y[L.X_S],  # sleeve_travel_m
            int(d[L.D_STAGE]),  # stage
            int(d[L.D_SUB]),  # substate
            d[L.D_LOCK] > 0.0,  # locked
            d[L.D_TM],  # motor_torque_nm
            t_out,  # sensor_torque_nm
            # Vehicle: on the output shaft. Rig: on the brake shaft (ch. 7.2).
            y[L.TH_H] if rig else y[L.TH_S],  # encoder_angle_rad
            y[L.W_H] if rig else y[L.W_S],  # encoder_rad_s
            d[L.D_FDIR],  # shift_force
        )


def is_cached() -> bool:
    """Whether numba's cache holds a compiled kernel run() that this install will load.

    numba keeps one cache per source path (a folder named after the path's hash, below
    the folder of these sources' hash, sim.jit) and an index whose stamp must match the
    source file's: another install's kernel, or one of a touched file, is compiled again.
    So the index numba itself will read is asked, not the cache folder searched.
    """
    try:
        index = run._cache._cache_file  # type: ignore[attr-defined]
        return bool(index._load_index())  # {} when missing or stale
    except Exception:  # numba's internals moved: an index in this install's folder, at least
        from numba.core.caching import _CacheLocator

        import sim.kernel
        from sim.jit import cache_dir

        sub = _CacheLocator.get_suitable_cache_subpath(sim.kernel.__file__)
        return any((cache_dir() / sub).glob("kernel.run-*.nbi"))


def warm_up() -> None:
    """Compile (or load from numba's cache) every compiled function the Plant calls.

    The first call of a compiled function compiles it; on a fresh install that takes from
    seconds to a minute. A bench loop must not stall on that in mid-run (its watchdog
    would trip), so the bench calls this before it starts.
    """
    from sim.powertrain import brake_torque

    for topology, synchronizer in (("vehicle", "bilateral"), ("rig", "unilateral")):
        plant = Plant(motor_rpm=300.0, topology=topology, synchronizer=synchronizer)
        plant.step(plant.params.numerics.dt_s)
        y, d, p = plant._y.copy(), plant._d.copy(), plant._p
        begin_engagement(y, d, p, 0)
        release(d)
        brake_torque(0.0, p)
