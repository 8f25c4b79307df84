"""Benchmark `harpoon-bench run`: the default sequence on the `sim` rig, bench time vs wall time.

    python benchmarks/run.py

Measured in one process, after a warm-up run (numba cache loaded):
1. the default sequence (thesis-rig, 12 engagements) with recording on, as `harpoon-bench
   run` does it: bench seconds per wall second (target: at least 20x real time);
2. the same run without the recording;
3. the baseline: the bare Plant stepped tick by tick for the same bench time, the floor
   under any bench loop on this machine.

The last line printed is one JSON object with the figures.
"""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


def main() -> None:
    from bench.run import run_sequence
    from sim.simulate import Plant

    with tempfile.TemporaryDirectory() as tmp:
        run_sequence(None, "sim", record=False)  # warm-up
        t0 = time.perf_counter()
        rec = run_sequence(None, "sim", out=Path(tmp) / "bench.mcap")
        wall_rec = time.perf_counter() - t0
        size = (Path(tmp) / "bench.mcap").stat().st_size
    t0 = time.perf_counter()
    run_sequence(None, "sim", record=False)
    wall_norec = time.perf_counter() - t0
    bench_s = rec.outcome.bench_s
    plant = Plant(topology="rig", synchronizer="unilateral", motor_rpm=500.0)
    n = round(bench_s / 1e-3)
    t0 = time.perf_counter()
    for _ in range(n):
        plant.step(1e-3)
    wall_plant = time.perf_counter() - t0

    py = platform.python_version()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {py}")
    print(
        f"default sequence on the sim rig, recording on: {bench_s:.2f} s bench in "
        f"{wall_rec:.2f} s wall = {bench_s / wall_rec:.1f}x real time "
        f"({len(rec.outcome.rows)} engagements, {size / 1e6:.1f} MB recorded)"
    )
    print(
        f"the same without recording: {wall_norec:.2f} s wall = "
        f"{bench_s / wall_norec:.1f}x real time"
    )
    print(
        f"baseline, the bare Plant at 1 kHz for {bench_s:.2f} s: {wall_plant:.2f} s wall = "
        f"{bench_s / wall_plant:.1f}x real time; the run costs {wall_rec / wall_plant:.1f}x it"
    )
    print(
        json.dumps(
            {
                "bench_s": bench_s,
                "wall_s_recording": wall_rec,
                "realtime_factor_recording": bench_s / wall_rec,
                "wall_s_no_recording": wall_norec,
                "realtime_factor_no_recording": bench_s / wall_norec,
                "wall_s_plant_baseline": wall_plant,
                "realtime_factor_plant_baseline": bench_s / wall_plant,
                "run_over_plant": wall_rec / wall_plant,
                "recording_bytes": size,
                "target_realtime_factor": 20.0,
            }
        )
    )


if __name__ == "__main__":
    main()
