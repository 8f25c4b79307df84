"""Sweep throughput: Table 9.3-type engagements per second per core, in this process, on a
local process pool and on a Dask LocalCluster (if the dask extra is installed), with 1 and
2 workers, and the scaling from 1 to 2.

The target (issue 9): at least 100 engagements of Table 9.3's type, about 0.3 s simulated
each, per second per core. Each point here is one such engagement, measured directly:
Table 9.3's study (bilateral, 1500 rpm, 10 rpm threshold, no restore; k_rg over
1500-3500 Nm/rad into 1st, 2nd and 3rd) trimmed around the engagement with study-file keys
(docs/studies.md, "Shorter points"): no lead, a 10 ms torque phase from zero demand torque
(the run starts coasting, the state the 0.25 s torque ramp would leave), and the run ends
at the first 50 ms step after lock-up, capped at 0.35 s. The benchmark checks that every
point engaged, and that one point's run is about 0.3 s and locks up inside it.

Start-up (spawning the workers, importing, loading the kernel, parsing the study) is
timed apart from the points: the steady-state rate is points over the time from the
first point submitted to the last result (rows written as in any sweep). Per core is that
rate over the workers (this process counts as one). Ratios are against this process.
On the pool and Dask each task runs a batch of points, sized as in any sweep (about
0.25 s of work a task, from the work measured per point; `--batch N` fixes it): each
line gives the tasks and the largest batch.
Timings on a shared machine are depressed by the other load: read them as lower bounds.
Last line: one JSON object.

    python benchmarks/sweep.py [--steps 400] [--batch N]
"""

from __future__ import annotations

import argparse
import csv
import functools
import io
import json
import os
import platform
import sys
import tempfile
from pathlib import Path
from typing import Any

# benchmarks/sim.py would shadow the sim package (this folder is first on the path).
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import bench.sweep as sweep_mod
from bench.study import Study, parse, resolve
from bench.sweep import run_sweep

TARGET_PER_CORE = 100.0
MAX_DURATION_S = 0.35

# Table 9.3's study file, trimmed: each edit must apply.
TRIM = (
    ("restore = false\n", f"restore = false\nlead_s = 0.0\ntail_s = 0.0\n"
     f"max_duration_s = {MAX_DURATION_S}\n"),
    ("dspeed_rpm = 10\n", "dspeed_rpm = 10\ntorque_phase_s = 0.01\ndemand_torque_nm = 0.0\n"),
)  # fmt: skip


def study(steps: int) -> Study:
    text, _ = resolve("spring-bilateral")
    for old, new in (*TRIM, ("steps = 5", f"steps = {steps}")):
        assert old in text, f"spring-bilateral.toml no longer has {old!r}"
        text = text.replace(old, new)
    return parse(text, "<benchmark: spring-bilateral trimmed to the engagement>")


def one_engagement(st: Study) -> dict[str, float]:
    """Simulate the first and the last point alone: how long each runs, when it locks."""
    from sim import simulate

    durations, locks = [], []
    for p in (st.points()[0], st.points()[-1]):
        res = simulate(st.scenario(p.values))
        shift = res.shifts[0]
        assert shift.engaged, f"point {p.index} did not engage within {MAX_DURATION_S} s"
        durations.append(float(res.t[-1]))
        locks.append(float(shift.lock_s))
    assert max(durations) <= MAX_DURATION_S + 1e-9 and max(locks) < max(durations)
    return {"simulated_s": max(durations), "lock_s": max(locks)}


def timed(label: str, st: Study, workers: int, pool: bool = False, **kw: Any) -> dict:
    """One sweep; start-up and the points' steady state timed apart."""
    orig = sweep_mod.LocalEngine
    if pool:  # a pool even of one worker (run_sweep runs one worker in this process)
        sweep_mod.LocalEngine = functools.partial(orig, in_process=False)  # type: ignore[misc]
    try:
        with tempfile.TemporaryDirectory() as tmp:
            res = run_sweep(st, Path(tmp) / "out", workers=workers, plots=False, **kw)
            rows = (Path(tmp) / "out" / "results.csv").read_text()
    finally:
        sweep_mod.LocalEngine = orig  # type: ignore[misc]
    statuses = {r["status"] for r in csv.DictReader(io.StringIO(rows))}
    assert statuses == {"ok"}, f"{label}: not every point engaged: {statuses}"
    rate = res.ran / res.run_s
    per_core = rate / workers
    print(
        f"{label:28s} {res.ran:5d} points  start-up {res.startup_s:5.2f} s  "
        f"points {res.run_s:6.2f} s  {rate:7.1f} /s  {per_core:7.1f} /s/core  "
        f"{res.tasks:5d} tasks (up to {res.batch_max:3d} points)  ({res.engine})"
    )
    return {
        "workers": workers,
        "startup_s": round(res.startup_s, 2),
        "run_s": round(res.run_s, 2),
        "per_s": round(rate, 1),
        "per_s_per_core": round(per_core, 1),
        "tasks": res.tasks,
        "batch_max": res.batch_max,
        "table": rows,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=400, help="k_rg levels per gear (3 gears)")
    ap.add_argument("--batch", type=int, default=None, help="points per task (default: sized)")
    args = ap.parse_args()
    st = study(args.steps)
    print(
        f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores "
        f"(shared: timings may be depressed by other load)"
    )
    eng = one_engagement(st)
    print(
        f"one point: {eng['simulated_s']:.2f} s simulated, lock-up at {eng['lock_s']:.3f} s; "
        f"{len(st.points())} points per sweep; target {TARGET_PER_CORE:.0f} /s/core"
    )
    b = args.batch
    runs = {
        "in_process": timed("this process", st, 1),
        "pool_1": timed("process pool, 1 worker", st, 1, pool=True, batch=b),
        "pool_2": timed("process pool, 2 workers", st, 2, batch=b),
    }
    try:
        import distributed  # noqa: F401
    except ImportError:
        print("Dask: not installed")
    else:
        runs["dask_1"] = timed("Dask LocalCluster, 1 worker", st, 1, dask=True, batch=b)
        runs["dask_2"] = timed("Dask LocalCluster, 2 workers", st, 2, dask=True, batch=b)
    base = runs["in_process"]
    reference = base.pop("table")
    out: dict[str, Any] = {
        "benchmark": "sweep",
        "cores": os.cpu_count(),
        "machine_shared": True,
        "points": len(st.points()),
        "simulated_s_per_point": round(eng["simulated_s"], 3),
        "target_per_s_per_core": TARGET_PER_CORE,
        "batch": b if b is not None else "sized",
    }
    for name, r in runs.items():
        if name != "in_process":
            r["tables_identical"] = r.pop("table") == reference
            r["speedup"] = round(r["per_s"] / base["per_s"], 2)
            r["per_core_ratio"] = round(r["per_s_per_core"] / base["per_s_per_core"], 2)
            print(
                f"{name:12s} x{r['speedup']:.2f} the in-process rate, per core "
                f"x{r['per_core_ratio']:.2f}; table identical: {r['tables_identical']}"
            )
        r["meets_target"] = r["per_s_per_core"] >= TARGET_PER_CORE
        out[name] = r
    for kind in ("pool", "dask"):
        if f"{kind}_2" in runs:
            s = round(runs[f"{kind}_2"]["per_s"] / runs[f"{kind}_1"]["per_s"], 2)
            out[f"{kind}_scaling_1_to_2"] = s
            print(f"{kind}: 1 -> 2 workers x{s:.2f}")
    print(json.dumps(out))


if __name__ == "__main__":
    main()
