"""Run a study's points in parallel and keep one result row per point.

The points go to a pool of worker processes on this machine (``ProcessPoolExecutor``)
or to a Dask cluster (``bench.sweep_dask``); either way each worker parses the study
and loads the compiled kernel once, then runs points by index. Rows are appended to
``results.csv`` as they come back, so a killed sweep keeps what it finished, and the file
is rewritten sorted by point index at the end: a local run and a Dask run of the same
study give the same file. A point whose simulation raises gets a row with status
``error`` and the reason; the sweep goes on.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import io
import json
import math
import multiprocessing
import os
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from bench.study import Point, Study, StudyFileError, parse

RESULTS = "results.csv"
MANIFEST = "sweep.json"
STATUS_OK, STATUS_NOT_ENGAGED, STATUS_ERROR = "ok", "not engaged", "error"


class SweepError(RuntimeError):
    """The sweep cannot start or continue (output folder, resume mismatch, missing extra)."""


# One study per worker process, set by init_worker (pool initializer or Dask plugin).
_WORKER: dict[str, Any] = {}


def warm_kernel() -> None:
    """Load (or compile) the simulation kernel in this process, once."""
    from sim import Plant, Scenario, simulate

    simulate(Scenario(gears=(1, 2), max_duration_s=1e-3))
    Plant(gear=1, motor_rpm=500.0, topology="rig", synchronizer="unilateral").step(1e-3)


def init_worker(text: str, source: str) -> None:
    """Prepare this process for points of the study: parse it and warm the kernel."""
    if _WORKER.get("key") == (text, source):
        return
    _WORKER["study"] = parse(text, source)
    _WORKER["key"] = (text, source)
    warm_kernel()


def run_indexed(index: int, values: tuple[Any, ...]) -> tuple[dict[str, str], dict | None]:
    """Run one point of the study this worker was prepared for (see init_worker)."""
    return run_point(_WORKER["study"], Point(index, values))


def columns(study: Study) -> list[str]:
    """The columns of the results table, in order."""
    return [
        "point",
        *study.factor_names,
        *study.spec.outputs.metrics,
        "seed",
        "status",
        "reason",
    ]


def format_value(v: Any) -> str:
    """A factor or metric value as the table writes it (floats round-trip exactly)."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, tuple):
        return "-".join(str(int(g)) for g in v)
    if isinstance(v, float):
        return "" if not math.isfinite(v) else repr(v)
    return str(v)


def _metric(summary: dict[str, Any], name: str) -> Any:
    if name.startswith("phases."):
        _, ph, key = name.split(".")
        return summary.get("phases", {}).get(ph, {}).get(key)
    return summary.get(name)


def run_point(study: Study, point: Point) -> tuple[dict[str, str], dict[str, np.ndarray] | None]:
    """Simulate one point: its row, and the channels the study keeps (None if none)."""
    from sim import simulate

    row = {"point": str(point.index), "seed": str(study.seed)}
    row.update({n: format_value(v) for n, v in zip(study.factor_names, point.values, strict=True)})
    metrics = study.spec.outputs.metrics
    keep = study.spec.outputs.channels
    try:
        result = simulate(study.scenario(point.values))
    except Exception as exc:  # any failure of one point is that point's result
        row.update(dict.fromkeys(metrics, ""))
        row.update(status=STATUS_ERROR, reason=f"{type(exc).__name__}: {exc}")
        return row, None
    summary = result.summary()
    row.update({m: format_value(_metric(summary, m)) for m in metrics})
    failures = [s.failure for s in result.shifts if s.failure]
    engaged = bool(summary.get("engaged"))
    row["status"] = STATUS_OK if engaged else STATUS_NOT_ENGAGED
    row["reason"] = "; ".join(failures) if failures else ("" if engaged else "no shift")
    channels = None
    if keep:
        channels = {c: result.channels[c] for c in ("t", *keep) if c in result.channels}
    return row, channels


# -- the results table ---------------------------------------------------------------------


def read_rows(path: Path, cols: list[str]) -> dict[int, dict[str, str]]:
    """Rows of a results table by point index; a torn last line (a crash) is dropped."""
    rows: dict[int, dict[str, str]] = {}
    with path.open(newline="", encoding="utf-8") as f:
        reader = csv.reader(f)
        header = next(reader, None)
        if header != cols:
            raise SweepError(
                f"{path}: its columns are not this study's; use another --out or start afresh"
            )
        for rec in reader:
            if len(rec) != len(cols):
                continue
            row = dict(zip(cols, rec, strict=True))
            try:
                rows[int(row["point"])] = row
            except ValueError:
                continue
    return rows


def write_rows(path: Path, cols: list[str], rows: dict[int, dict[str, str]]) -> None:
    """Write the table sorted by point index (atomically: a new file, then a rename)."""
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(cols)
        for i in sorted(rows):
            w.writerow([rows[i][c] for c in cols])
    os.replace(tmp, path)


def _line(cols: list[str], row: dict[str, str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow([row[c] for c in cols])
    return buf.getvalue()


# -- engines -------------------------------------------------------------------------------


class LocalEngine:
    """Worker processes on this machine; with one worker, this process itself."""

    def __init__(self, study: Study, workers: int) -> None:
        self.workers = max(1, workers)
        self._pool: cf.ProcessPoolExecutor | None = None
        if self.workers == 1:
            init_worker(study.text, study.source)
        else:
            # spawn, not fork: the parent may already run threads (the progress bar).
            self._pool = cf.ProcessPoolExecutor(
                self.workers,
                mp_context=multiprocessing.get_context("spawn"),
                initializer=init_worker,
                initargs=(study.text, study.source),
            )

    @property
    def description(self) -> str:
        """What runs the points, for the console."""
        return "this process" if self._pool is None else f"{self.workers} local processes"

    def submit(self, point: Point) -> cf.Future:
        """Start one point; the future's result is run_point's."""
        if self._pool is not None:
            return self._pool.submit(run_indexed, point.index, point.values)
        fut: cf.Future = cf.Future()
        fut.set_result(run_indexed(point.index, point.values))
        return fut

    def close(self) -> None:
        """Stop the workers."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


@dataclass(slots=True)
class SweepResult:
    """Where the sweep wrote, and what it did."""

    out_dir: Path
    results: Path
    total: int
    ran: int
    skipped: int
    errors: int
    not_engaged: int
    elapsed_s: float
    plots: list[Path] = field(default_factory=list)
    sensitivity: Path | None = None
    engine: str = ""


def default_out(study: Study) -> Path:
    """./sweeps/<study name>/."""
    return Path("sweeps") / study.name


def _prepare_out(
    out: Path, study: Study, points: list[Point], sensitivity: bool, resume: bool
) -> dict[int, dict[str, str]]:
    cols = columns(study)
    manifest = {
        "study": study.name,
        "source": study.source,
        "fingerprint": study.fingerprint(),
        "sensitivity": sensitivity,
        "points": len(points),
        "columns": cols,
    }
    results = out / RESULTS
    if results.exists() and not resume:
        raise SweepError(
            f"{results} exists: pass --resume to continue that sweep, or choose another --out"
        )
    done: dict[int, dict[str, str]] = {}
    if resume and results.exists():
        try:
            old = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise SweepError(f"{out / MANIFEST}: missing or unreadable; cannot resume") from None
        for key in ("fingerprint", "sensitivity", "points"):
            if old.get(key) != manifest[key]:
                raise SweepError(
                    f"--resume: {out} holds a different sweep ({key} differs: "
                    f"{old.get(key)!r} there, {manifest[key]!r} now); use another --out"
                )
        done = read_rows(results, cols)
        for i, row in done.items():
            want = points[i] if 0 <= i < len(points) else None
            fv = [row[n] for n in study.factor_names]
            if want is None or fv != [format_value(v) for v in want.values]:
                raise SweepError(f"--resume: {results} point {i} is not this study's point {i}")
    out.mkdir(parents=True, exist_ok=True)
    (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    (out / "study.toml").write_text(study.text, encoding="utf-8")
    write_rows(results, cols, done)  # drops a torn last line; header for a new sweep
    return done


def sweep_points(study: Study, sensitivity: bool) -> list[Point]:
    """The points to run: the study's sampling, or Saltelli's for Sobol indices."""
    if sensitivity:
        from bench.sweep_sensitivity import saltelli_points

        return saltelli_points(study)
    return study.points()


def run_sweep(
    study: Study,
    out: Path | None = None,
    workers: int | None = None,
    scheduler: str | None = None,
    dask: bool = False,
    resume: bool = False,
    sensitivity: bool = False,
    plots: bool = True,
    on_progress: Callable[[int, int, int], None] | None = None,
    on_start: Callable[[int, int, str], None] | None = None,
) -> SweepResult:
    """Run every point of the study not yet in the table, then sort, plot, analyse.

    on_start(total, to_run, engine) once; on_progress(done, to_run, errors) per point.
    """
    out = out or default_out(study)
    points = sweep_points(study, sensitivity)
    if sensitivity:
        from bench.sweep_sensitivity import require_salib

        require_salib()
    done = _prepare_out(out, study, points, sensitivity, resume)
    todo = [p for p in points if p.index not in done]
    n_workers = workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    engine: Any
    if scheduler is not None or dask:
        from bench.sweep_dask import DaskEngine

        engine = DaskEngine(study, scheduler=scheduler, workers=n_workers)
    else:
        engine = LocalEngine(study, min(n_workers, max(1, len(todo))))
    if on_start is not None:
        on_start(len(points), len(todo), engine.description)
    cols = columns(study)
    results = out / RESULTS
    rows = dict(done)
    errors = 0
    try:
        with results.open("a", newline="", encoding="utf-8") as f:
            for k, (row, channels) in enumerate(_run_all(engine, todo), start=1):
                f.write(_line(cols, row))
                f.flush()
                idx = int(row["point"])
                rows[idx] = row
                if channels is not None:
                    (out / "channels").mkdir(exist_ok=True)
                    np.savez_compressed(out / "channels" / f"point-{idx:06d}.npz", **channels)
                errors += row["status"] == STATUS_ERROR
                if on_progress is not None:
                    on_progress(k, len(todo), errors)
    finally:
        engine.close()
        write_rows(results, cols, rows)
    elapsed = time.perf_counter() - t0
    res = SweepResult(
        out_dir=out,
        results=results,
        total=len(points),
        ran=len(todo),
        skipped=len(done),
        errors=sum(r["status"] == STATUS_ERROR for r in rows.values()),
        not_engaged=sum(r["status"] == STATUS_NOT_ENGAGED for r in rows.values()),
        elapsed_s=elapsed,
        engine=engine.description,
    )
    if plots:
        from bench.sweep_plots import plot_summary

        res.plots = plot_summary(study, [rows[i] for i in sorted(rows)], out / "plots")
    if sensitivity:
        from bench.sweep_sensitivity import analyze_to_file

        res.sensitivity = analyze_to_file(study, rows, out / "sensitivity.csv")
    return res


def _run_all(engine: Any, todo: list[Point]) -> Iterator[tuple[dict[str, str], dict | None]]:
    """Results as they complete, with a bounded number of points in flight."""
    window = max(8, 4 * getattr(engine, "workers", 1))
    it = iter(todo)
    pending: set[cf.Future] = set()
    for p in it:
        pending.add(engine.submit(p))
        if len(pending) >= window:
            break
    while pending:
        finished, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
        for fut in sorted(finished, key=id):
            yield fut.result()
        for p in it:
            pending.add(engine.submit(p))
            if len(pending) >= window:
                break


__all__ = [
    "StudyFileError",
    "SweepError",
    "SweepResult",
    "columns",
    "init_worker",
    "run_point",
    "run_sweep",
]
