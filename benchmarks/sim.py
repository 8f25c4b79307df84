"""Benchmark the compiled integrator against scipy's solve_ivp on the same right-hand side.

    python benchmarks/sim.py [--quick]

1. One 1->2 upshift (Fig. 9.5 conditions, >= 1 s simulated) through sim.simulate with the
   compiled kernel, after warm-up: best of N runs, in ms per simulated second.
2. The same scenario with scipy.integrate.solve_ivp (RK45, max_step 2e-5) on the same
   right-hand side run as plain Python (a child process with NUMBA_DISABLE_JIT=1); the
   discrete logic (shift control, axial mode) runs between solver segments of one 20 us
   step, as in the kernel, so both integrate the same hybrid model.
3. The first simulate() call in a fresh process with the numba cache warm.
4. The unilateral variant (1->2 upshift) and the rig topology (one unilateral engagement
   done the bench's way, stepped through the Plant in 5 ms ticks), in ms per simulated
   second and as a ratio to the bilateral vehicle upshift of 1.

The last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

# This file is called sim.py, as the issue names it; keep it from shadowing the sim package.
_HERE = str(Path(__file__).resolve().parent)
sys.path[:] = [q for q in sys.path if str(Path(q or ".").resolve()) != _HERE]
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

SCENARIO = "Scenario(gears=(1, 2), motor_rpm=1800.0, tail_s=0.4)"

BASELINE = r"""
import json, math, time
import numpy as np
from scipy.integrate import solve_ivp
from sim import layout as L
from sim.kernel import rhs
from sim.control import shift_control
from sim.synchronizer import update_axial
from sim.scenario import Scenario, engaged_state, packed_params

sc = SCENARIO_EXPR
t_end = float(__import__("sys").argv[1])
p = packed_params(sc)
y, d = engaged_state(p, 0, sc.motor_rpm * math.pi / 30, sc.params.control.demand_torque_nm)
to, ts = sc.shift_arrays()
ev = np.zeros((20000, 3)); cnt = np.zeros(1, dtype=np.int64)
a = np.zeros(L.NX)

def f(_t, yy):
    rhs(yy, d, p, d[L.D_TM], a)
    return a.copy()

seg = p[L.DT]  # the discrete logic at every 20 us step boundary, as in the kernel
nfev = 0
n_seg = round(t_end / seg)
t0 = time.perf_counter()
for i in range(n_seg):
    t = i * seg
    shift_control(y, d, p, t, to, ts, ev, cnt)
    sol = solve_ivp(f, (t, t + seg), y, method="RK45", max_step=2e-5, rtol=1e-6, atol=1e-9)
    nfev += sol.nfev
    y[:] = sol.y[:, -1]
    t = (i + 1) * seg
    update_axial(y, d, p, t, ev, cnt)
wall = time.perf_counter() - t0
logged = ev[: int(cnt[0])]
stages = sorted({int(round(v)) // 10 for v in logged[logged[:, 1] == L.EV_STAGE, 2]})
print(json.dumps({"wall_s": wall, "sim_s": t, "nfev": nfev, "stages": stages}))
""".replace("SCENARIO_EXPR", SCENARIO)

FIRST_CALL = f"""
import time
t0 = time.perf_counter()
from sim import simulate, Scenario
r = simulate({SCENARIO})
print(time.perf_counter() - t0)
"""


def _child(code: str, *args: str, env: dict[str, str] | None = None) -> str:
    out = subprocess.run(
        [sys.executable, "-c", code, *args],
        check=True,
        capture_output=True,
        text=True,
        env={**os.environ, **(env or {})},
    )
    return out.stdout.strip().splitlines()[-1]


def _kernel_alone(scenario, reps: int) -> tuple[float, float]:  # type: ignore[no-untyped-def]
    """Best time of the bare kernel loop with the parameters as a tuple and as an array."""
    import math

    import numpy as np

    from sim import layout as L
    from sim.kernel import run
    from sim.scenario import engaged_state, packed_params
    from sim.simulate import kernel_params

    p = packed_params(scenario)
    to, ts = scenario.shift_arrays()
    n = round(1.3 / p[L.DT])
    best = {}
    for name, params in (("tuple", kernel_params(p)), ("array", p)):
        times = []
        for _ in range(reps + 1):  # the first run compiles or loads the cache
            y, d = engaged_state(p, 0, scenario.motor_rpm * math.pi / 30, 80.0)
            rec = np.empty((L.NCH, n // 5 + 1))
            ev = np.empty((20000, 3))
            cnt = np.zeros(1, dtype=np.int64)
            t0 = time.perf_counter()
            run(y, d, params, 0.0, n, 5, rec, 0, ev, cnt, to, ts)
            times.append(time.perf_counter() - t0)
        best[name] = min(times[1:])
    return best["tuple"], best["array"]


def main() -> None:
    quick = "--quick" in sys.argv
    from sim import Scenario, simulate

    scenario = eval(SCENARIO)
    simulate(scenario)  # warm-up: compile or load the cache
    times = []
    for _ in range(10 if quick else 30):
        t0 = time.perf_counter()
        res = simulate(scenario)
        times.append(time.perf_counter() - t0)
    sim_s = float(res.t[-1])
    best = min(times)
    ms_per_sim_s = 1e3 * best / sim_s
    print(
        f"machine: {platform.machine()} {os.cpu_count()} cores, python {platform.python_version()}"
    )
    print(f"compiled kernel: 1->2 upshift, {sim_s:.3f} s simulated at dt = 20 us")
    print(f"  best of {len(times)}: {best * 1e3:.2f} ms = {ms_per_sim_s:.2f} ms per simulated s")
    print(f"  real-time factor: {sim_s / best:.0f}x faster than real time")

    tuple_s, array_s = _kernel_alone(scenario, 10 if quick else 30)
    print(
        f"kernel alone, parameters as a tuple: {1e3 * tuple_s / sim_s:.2f} ms per simulated s; "
        f"as an array (they alias the state): {1e3 * array_s / sim_s:.2f}; "
        f"ratio {array_s / tuple_s:.2f}"
    )

    variants = {}
    for name, sc in (
        (
            "unilateral_vehicle",
            Scenario(gears=(1, 2), motor_rpm=1800.0, tail_s=0.4, synchronizer="unilateral"),
        ),
        (
            "rig_unilateral",
            Scenario(
                topology="rig",
                synchronizer="unilateral",
                motor_rpm=500.0,
                params=scenario.params.replace(control={"dspeed_rpm": 35.0}),
            ),
        ),
    ):
        r = simulate(sc)  # warm-up
        vt = []
        for _ in range(10 if quick else 30):
            t0 = time.perf_counter()
            r = simulate(sc)
            vt.append(time.perf_counter() - t0)
        v_sim_s = float(r.t[-1])
        v_ms = 1e3 * min(vt) / v_sim_s
        variants[name] = v_ms
        print(
            f"{name.replace('_', ' ')}: {v_sim_s:.3f} s simulated, best {1e3 * min(vt):.2f} ms "
            f"= {v_ms:.2f} ms per simulated s ({v_ms / ms_per_sim_s:.2f}x the bilateral upshift; "
            f"engaged: {r.shifts[0].engaged})"
        )

    first = float(_child(FIRST_CALL))
    print(f"first call in a fresh process (numba cache warm): {first:.2f} s")

    baseline_sim_s = 0.2 if quick else sim_s
    base = json.loads(_child(BASELINE, str(baseline_sim_s), env={"NUMBA_DISABLE_JIT": "1"}))
    base_ms_per_sim_s = 1e3 * base["wall_s"] / base["sim_s"]
    ratio = base_ms_per_sim_s / ms_per_sim_s
    print(
        f"solve_ivp RK45 (max_step 2e-5), plain-Python RHS: {base['wall_s']:.1f} s for "
        f"{base['sim_s']:.3f} s simulated ({base['nfev']} RHS calls, stages {base['stages']})"
    )
    print(
        f"  {base_ms_per_sim_s:.0f} ms per simulated second; compiled kernel is {ratio:.0f}x faster"
    )
    print(
        json.dumps(
            {
                "sim_s": sim_s,
                "kernel_best_s": best,
                "kernel_ms_per_sim_s": ms_per_sim_s,
                "first_call_s": first,
                "solve_ivp_sim_s": base["sim_s"],
                "solve_ivp_wall_s": base["wall_s"],
                "solve_ivp_ms_per_sim_s": base_ms_per_sim_s,
                "speedup_vs_solve_ivp": ratio,
                "kernel_alone_tuple_ms_per_sim_s": 1e3 * tuple_s / sim_s,
                "kernel_alone_array_ms_per_sim_s": 1e3 * array_s / sim_s,
                "unilateral_vehicle_ms_per_sim_s": variants["unilateral_vehicle"],
                "rig_unilateral_ms_per_sim_s": variants["rig_unilateral"],
                "unilateral_vs_bilateral": variants["unilateral_vehicle"] / ms_per_sim_s,
                "rig_vs_vehicle": variants["rig_unilateral"] / ms_per_sim_s,
                "target_ms_per_sim_s": 10.0,
                "target_speedup": 100.0,
                "target_first_call_s": 3.0,
            }
        )
    )


if __name__ == "__main__":
    main()
