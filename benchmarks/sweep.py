"""Sweep throughput: simulated shifts per second in this process, on a local process pool,
and on a Dask LocalCluster (if the dask extra is installed), with the speedup over one.

The study is Table 9.3's (bilateral, 1500 rpm, 10 rpm, no restore: each point a whole
shift, phases I-V, about 0.8 s simulated), with the spring on a finer grid so that the
pool's start-up (spawned workers importing and loading the kernel once) is amortised
over enough points. Wall times include that start-up; the pool's speedup is against
this process (no start-up), Dask's against a one-worker LocalCluster. Last line: one
JSON object.

    python benchmarks/sweep.py [--points-per-gear 40] [--workers N]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

# benchmarks/sim.py would shadow the sim package (this folder is first on the path).
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.study import parse, resolve
from bench.sweep import run_sweep


def study_text(per_gear: int) -> str:
    text, _ = resolve("spring-bilateral")
    return text.replace("steps = 5", f"steps = {per_gear}")


def timed(label: str, per_gear: int, pool: bool = False, **kw) -> dict:
    study = parse(study_text(per_gear), "<benchmark>")
    if pool:
        # A pool of one worker process (the sweep itself runs one worker in-process), so
        # that the pool's 1 -> N scaling is measured with the same start-up on both sides.
        import bench.sweep as sweep_mod

        orig = sweep_mod.LocalEngine.__init__

        def one_worker_pool(self, study, workers):  # type: ignore[no-untyped-def]
            orig(self, study, 2)
            self._pool._max_workers = 1  # type: ignore[union-attr]  # before any task
            self.workers = 1

        sweep_mod.LocalEngine.__init__ = one_worker_pool  # type: ignore[method-assign]
        try:
            return timed(label, per_gear, **kw)
        finally:
            sweep_mod.LocalEngine.__init__ = orig  # type: ignore[method-assign]
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = run_sweep(study, Path(tmp) / "out", plots=False, **kw)
        wall = time.perf_counter() - t0
        table = (Path(tmp) / "out" / "results.csv").read_text()
    rate = res.ran / wall
    print(f"{label:28s} {res.ran:5d} points {wall:7.2f} s {rate:8.1f} points/s  ({res.engine})")
    return {"points": res.ran, "wall_s": wall, "points_per_s": rate, "table": table}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points-per-gear", type=int, default=40)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1)
    args = ap.parse_args()
    n = args.workers
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, workers {n}")
    serial = timed("this process", args.points_per_gear, workers=1)
    pool1 = timed("process pool, 1 worker", args.points_per_gear, workers=1, pool=True)
    pooln = timed(f"process pool, {n} workers", args.points_per_gear, workers=n)
    out = {
        "benchmark": "sweep",
        "cores": os.cpu_count(),
        "workers": n,
        "points": serial["points"],
        "serial_points_per_s": round(serial["points_per_s"], 1),
        "pool_points_per_s": round(pooln["points_per_s"], 1),
        # Against this process, which has no start-up to pay: a conservative ratio.
        "pool_speedup": round(pooln["points_per_s"] / serial["points_per_s"], 2),
        "pool_1_points_per_s": round(pool1["points_per_s"], 1),
        "pool_scaling_1_to_n": round(pooln["points_per_s"] / pool1["points_per_s"], 2),
        "pool_table_identical": pooln["table"] == serial["table"],
    }
    # The issue states its target in Table 9.3-type engagements of about 0.3 s simulated;
    # a point here simulates the whole shift. Measure how long that is, and convert.
    from sim import Scenario, simulate

    per_point_s = float(simulate(Scenario(gears=(2, 1), motor_rpm=1500.0, restore=False)).t[-1])
    sim_rate = serial["points_per_s"] * per_point_s
    print(
        f"one point simulates {per_point_s:.2f} s: {sim_rate:.0f} simulated s per wall s on one "
        f"core = {sim_rate / 0.3:.0f} engagements of 0.3 s per second per core (target 100)"
    )
    out["simulated_s_per_point"] = round(per_point_s, 3)
    out["serial_simulated_s_per_s"] = round(sim_rate, 1)
    out["engagements_0_3s_per_s_per_core"] = round(sim_rate / 0.3, 1)
    try:
        import distributed  # noqa: F401
    except ImportError:
        out["dask"] = "not installed"
    else:
        d1 = timed("Dask LocalCluster, 1 worker", args.points_per_gear, workers=1, dask=True)
        dn = timed(f"Dask LocalCluster, {n} workers", args.points_per_gear, workers=n, dask=True)
        out["dask_points_per_s"] = round(dn["points_per_s"], 1)
        out["dask_speedup"] = round(dn["points_per_s"] / d1["points_per_s"], 2)
        out["dask_table_identical"] = dn["table"] == serial["table"]
    print(json.dumps(out))


if __name__ == "__main__":
    main()
