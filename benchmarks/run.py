"""Benchmark `harpoon-bench run`: the default sequence on the `sim` rig, bench time vs wall time.

    python benchmarks/run.py

Measured in one process, after a warm-up run (numba cache loaded), as the median of
REPEATS interleaved runs of each:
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
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))


REPEATS = 5  # this machine's speed wanders by +-20 % from run to run: report medians


def main() -> None:
    from bench.run import run_sequence
    from sim.simulate import Plant

    run_sequence(None, "sim", record=False)  # warm-up
    walls_rec: list[float] = []
    walls_norec: list[float] = []
    walls_plant: list[float] = []
    size = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(REPEATS):  # interleaved, so a slow spell hits all three alike
            out = Path(tmp) / f"bench{i}.mcap"
            t0 = time.perf_counter()
            rec = run_sequence(None, "sim", out=out)
            walls_rec.append(time.perf_counter() - t0)
            size = out.stat().st_size
            t0 = time.perf_counter()
            run_sequence(None, "sim", record=False)
            walls_norec.append(time.perf_counter() - t0)
            bench_s = rec.outcome.bench_s
            plant = Plant(topology="rig", synchronizer="unilateral", motor_rpm=500.0)
            n = round(bench_s / 1e-3)
            t0 = time.perf_counter()
            for _ in range(n):
                plant.step(1e-3)
            walls_plant.append(time.perf_counter() - t0)
    wall_rec = statistics.median(walls_rec)
    wall_norec = statistics.median(walls_norec)
    wall_plant = statistics.median(walls_plant)

    def spread(walls: list[float]) -> str:
        return f"{bench_s / max(walls):.1f}-{bench_s / min(walls):.1f}x"

    py = platform.python_version()
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, python {py}")
    print(f"medians of {REPEATS} interleaved runs each (range of the factor in brackets)")
    print(
        f"default sequence on the sim rig, recording on: {bench_s:.2f} s bench in "
        f"{wall_rec:.2f} s wall = {bench_s / wall_rec:.1f}x real time [{spread(walls_rec)}] "
        f"({len(rec.outcome.rows)} engagements, {size / 1e6:.1f} MB recorded)"
    )
    print(
        f"the same without recording: {wall_norec:.2f} s wall = "
        f"{bench_s / wall_norec:.1f}x real time [{spread(walls_norec)}]; the recording costs "
        f"{wall_rec - wall_norec:.2f} s"
    )
    print(
        f"baseline, the bare Plant at 1 kHz for {bench_s:.2f} s: {wall_plant:.2f} s wall = "
        f"{bench_s / wall_plant:.1f}x real time; the run costs {wall_rec / wall_plant:.1f}x it"
    )
    print(
        json.dumps(
            {
                "bench_s": bench_s,
                "repeats": REPEATS,
                "wall_s_recording": wall_rec,
                "realtime_factor_recording": bench_s / wall_rec,
                "realtime_factor_recording_range": [
                    bench_s / max(walls_rec),
                    bench_s / min(walls_rec),
                ],
                "wall_s_no_recording": wall_norec,
                "realtime_factor_no_recording": bench_s / wall_norec,
                "realtime_factor_no_recording_range": [
                    bench_s / max(walls_norec),
                    bench_s / min(walls_norec),
                ],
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
