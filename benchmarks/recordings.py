"""Benchmark recording: write, read and Rerun conversion rates for bench-rate data.

Writes N seconds of 8 channels at 10 kHz (as the bench delivers them: one block of 10
samples per channel per 1 ms tick) through the Recorder, and reports
- the CPU time the recording costs, as a share of one core at real time (target < 10 %),
  against a baseline in the same process: np.save of the same arrays at the end of the run;
- read rate of the file into numpy arrays, and MCAP -> .rrd conversion rate, in samples
  per second (target >= 5 million): the conversion is file to file, as `harpoon-bench view
  --save` does it (reading included); also the .rrd writing alone from a loaded recording.
  Each rate is the median of --repeats runs, with the slowest and fastest beside it (the
  first conversion of a process, which starts Rerun's runtime, is reported apart);
- file size per sample.
The last line printed is one JSON object.

    python benchmarks/recordings.py [--seconds 20] [--channels 8] [--rate-hz 10000]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

_HERE = str(Path(__file__).resolve().parent)
# This file's name would shadow the recordings package when run as a script.
sys.path[:] = [q for q in sys.path if str(Path(q or ".").resolve()) != _HERE]
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np  # noqa: E402

from recordings import Event, EventKind, Metadata, Recorder, SignalBlock, read  # noqa: E402


def _blocks(seconds: float, channels: int, rate_hz: int) -> list[list[SignalBlock]]:
    """Return per tick the blocks of every channel (made before timing starts)."""
    per_tick = rate_hz // 1000
    rng = np.random.default_rng(0)
    ticks = []
    for k in range(round(seconds * 1000)):
        t = k * 1_000_000 + np.arange(per_tick, dtype=np.int64) * (1_000_000 // per_tick)
        # noisy sensor-like values: a slow signal plus noise, as compressible as real data
        ticks.append(
            [
                SignalBlock(
                    f"ch{c}",
                    "V",
                    t,
                    2.0 + np.sin(t * 1e-9 * (c + 1)) + rng.normal(0, 1e-3, per_tick),
                )
                for c in range(channels)
            ]
        )
    return ticks


def bench_write(path: Path, ticks: list[list[SignalBlock]]) -> tuple[float, float]:
    """Record the ticks; return (cpu s, wall s) of the whole process, writer thread included."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    with Recorder(path, Metadata.for_this_process(backend="benchmark")) as rec:
        for k, blocks in enumerate(ticks):
            for b in blocks:
                rec(b)
            if k % 100 == 0:
                rec(Event(k * 1_000_000, EventKind.info, "tick"))
    return time.process_time() - cpu0, time.perf_counter() - wall0


def bench_baseline(path: Path, ticks: list[list[SignalBlock]]) -> float:
    """Concatenate the same arrays per channel and np.save them; return cpu s."""
    cpu0 = time.process_time()
    n = len(ticks[0])
    with open(path, "wb") as f:
        for c in range(n):
            np.save(f, np.concatenate([tk[c].t_ns for tk in ticks]))
            np.save(f, np.concatenate([tk[c].values for tk in ticks]))
    return time.process_time() - cpu0


def _timed(n: int, fn: Callable[[], object]) -> list[float]:
    out = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        out.append(time.perf_counter() - t)
    return out


def _median(xs: list[float]) -> float:
    return float(np.median(xs))


def _rates(samples: int, secs: list[float]) -> str:
    """Median rate in M samples/s, with the slowest and fastest run."""
    return (
        f"{samples / _median(secs) / 1e6:.2f} (runs {samples / max(secs) / 1e6:.2f} to "
        f"{samples / min(secs) / 1e6:.2f})"
    )


def main() -> None:
    """Run the benchmark and print the results."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--channels", type=int, default=8)
    ap.add_argument("--rate-hz", type=int, default=10_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    ticks = _blocks(args.seconds, args.channels, args.rate_hz)
    samples = sum(len(b) for tk in ticks for b in tk)
    with tempfile.TemporaryDirectory() as d:
        run = Path(d) / "run.mcap"
        write_cpu, write_wall = bench_write(run, ticks)
        base_cpu = bench_baseline(Path(d) / "baseline.npy", ticks)
        size = run.stat().st_size
        read_s = _timed(args.repeats, lambda: read(run))
        rec = read(run)
        assert sum(len(c) for c in rec.channels()) == samples
        try:
            from recordings.rerun_export import convert, export_rrd

            t = time.perf_counter()
            convert(run, Path(d) / "cold.rrd")  # the first call also starts Rerun's runtime
            rrd_cold_s: float | None = time.perf_counter() - t
            rrd_s: list[float] | None = _timed(
                args.repeats, lambda: convert(run, Path(d) / "run.rrd")
            )
            write_rrd_s: list[float] | None = _timed(
                args.repeats, lambda: export_rrd(rec, Path(d) / "loaded.rrd")
            )
        except ImportError:
            rrd_s = write_rrd_s = rrd_cold_s = None
    result = {
        "seconds_of_data": args.seconds,
        "channels": args.channels,
        "rate_hz": args.rate_hz,
        "samples": samples,
        "write_cpu_share_of_one_core": write_cpu / args.seconds,
        "write_samples_per_s": samples / write_wall,
        "baseline_np_save_cpu_s": base_cpu,
        "write_cpu_s": write_cpu,
        "write_vs_np_save_cpu_ratio": write_cpu / base_cpu,
        "read_samples_per_s": samples / _median(read_s),
        "read_samples_per_s_range": [samples / max(read_s), samples / min(read_s)],
        "rrd_samples_per_s": None if rrd_s is None else samples / _median(rrd_s),
        "rrd_samples_per_s_range": None
        if rrd_s is None
        else [samples / max(rrd_s), samples / min(rrd_s)],
        "rrd_write_only_samples_per_s": None
        if write_rrd_s is None
        else samples / _median(write_rrd_s),
        "rrd_first_call_samples_per_s": None if rrd_cold_s is None else samples / rrd_cold_s,
        "rrd_first_call_s": rrd_cold_s,
        "rrd_startup_s": None
        if rrd_cold_s is None or rrd_s is None
        else rrd_cold_s - _median(rrd_s),
        "repeats": args.repeats,
        "bytes_per_sample": size / samples,
    }
    print(f"{samples} samples ({args.channels} x {args.rate_hz} Hz x {args.seconds:g} s)")
    print(
        f"write: {write_cpu:.2f} s CPU = {100 * write_cpu / args.seconds:.1f} % of one core at "
        f"real time (target < 10 %); {samples / write_wall / 1e6:.2f} M samples/s; "
        f"np.save of the same arrays {base_cpu:.3f} s CPU ({write_cpu / base_cpu:.0f}x)"
    )
    print(f"read: {_rates(samples, read_s)} M samples/s (target >= 5)")
    if rrd_s is not None and write_rrd_s is not None and rrd_cold_s is not None:
        print(
            f"mcap -> rrd, file to file: {_rates(samples, rrd_s)} M samples/s (target >= 5); "
            f"the first call of the process, starting Rerun's runtime: "
            f"{samples / rrd_cold_s / 1e6:.2f} ({rrd_cold_s:.2f} s, of which about "
            f"{rrd_cold_s - _median(rrd_s):.2f} s is the fixed start-up: import and first send)"
        )
        print(f"rrd writing alone, from the loaded recording: {_rates(samples, write_rrd_s)}")
    print(f"file: {size / samples:.2f} bytes per sample (16 raw)")
    print(json.dumps(result))


if __name__ == "__main__":
    main()
