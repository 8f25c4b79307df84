"""Run a study's points in parallel and keep one result row per point.

The points go to a pool of worker processes on this machine (``ProcessPoolExecutor``)
or to a Dask cluster (``bench.sweep_dask``); either way each worker parses the study
once and loads the compiled kernel once, then runs points by index, several a task (a
batch sized from the measured work per point, about 0.25 s of work: BatchSizer). Each
task names its study by fingerprint, and a worker keeps every study it was prepared for
under that key, so sweeps of different studies can share one cluster. Rows are appended
to ``results.csv`` as each task comes back, so a killed sweep keeps what it finished,
and the file is rewritten sorted by point index at the end: a local run and a Dask run
of the same study give the same file. A point whose simulation raises, or whose worker
process dies, gets a row with status ``error`` and the reason; the sweep goes on (the
points of a task whose worker died run again one a task, to find the one that killed it).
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
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NoReturn

import numpy as np

from bench.study import Point, Study, StudyFileError, parse

# What a point gives back: its row, and the channels kept (None if none).
Outcome = tuple[dict[str, str], dict | None]
# What a task gives back: its points' outcomes in order, and the seconds its worker took.
BatchOutcome = tuple[list[Outcome], float]

RESULTS = "results.csv"
MANIFEST = "sweep.json"
STATUS_OK, STATUS_NOT_ENGAGED, STATUS_ERROR = "ok", "not engaged", "error"


class SweepError(RuntimeError):
    """The sweep cannot start or continue (output folder, resume mismatch, missing extra)."""


class EngineError(RuntimeError):
    """The workers failed, not a point (a worker without the study, a lost scheduler).

    The sweep stops; the rows done are in the table and ``--resume`` continues.
    """


# The studies this process was prepared for, by fingerprint (init_worker), and what it
# did: studies parsed, kernel warm-ups, points and tasks run (worker_stats).
_STUDIES: dict[str, Study] = {}
_STATS = {"prepared": 0, "warmed": 0, "points": 0, "tasks": 0}
READY_PAUSE_S = 0.01

# Batches: a task aims at this much work; the sizes leave at least BATCHES_PER_WORKER
# batches per worker of the points not yet sent, and never exceed MAX_BATCH points.
TASK_TARGET_S = 0.25
BATCHES_PER_WORKER = 4
MAX_BATCH = 1000


def warm_kernel() -> None:
    """Load (or compile) the simulation kernel in this process, once."""
    from sim import Plant, Scenario, simulate

    simulate(Scenario(gears=(1, 2), max_duration_s=1e-3))
    Plant(gear=1, motor_rpm=500.0, topology="rig", synchronizer="unilateral").step(1e-3)


def init_worker(text: str, source: str, key: str | None = None) -> str:
    """Prepare this process for points of the study: parse it, warm the kernel once.

    The study is kept under its fingerprint (returned) beside any other this process
    holds. ``key``: the fingerprint the client computed; a worker whose parse differs
    (another harpoon-bench version) refuses.
    """
    if key is None or key not in _STUDIES:
        study = parse(text, source)
        mine = study.fingerprint()
        if key is not None and mine != key:
            raise EngineError(
                f"{source}: fingerprint {mine} on this worker, {key} on the client; "
                "is the same harpoon-bench version installed on every worker?"
            )
        key = mine
        if key not in _STUDIES:
            _STUDIES[key] = study
            _STATS["prepared"] += 1
    if not _STATS["warmed"]:
        warm_kernel()
        _STATS["warmed"] += 1
    return key


def _prepared(key: str) -> Study:
    study = _STUDIES.get(key)
    if study is None:
        raise EngineError(
            f"worker process {os.getpid()} was not prepared for study {key} (it holds "
            f"{', '.join(sorted(_STUDIES)) or 'none'}); no point runs under an unknown study"
        )
    return study


def run_batch(key: str, points: list[tuple[int, tuple[Any, ...]]]) -> BatchOutcome:
    """Run points (index, values) of the study with fingerprint ``key`` (init_worker).

    Each point's outcome is run_point's (a point whose simulation raises gets its error
    row; the others run); also the seconds the points took here, for the batch sizes.
    """
    study = _prepared(key)
    _STATS["tasks"] += 1
    t0 = time.perf_counter()
    outcomes = []
    for index, values in points:
        _STATS["points"] += 1
        outcomes.append(run_point(study, Point(index, values)))
    return outcomes, time.perf_counter() - t0


def worker_ready(key: str) -> int:
    """A worker's answer that it holds the study: its process id (after a short pause)."""
    _prepared(key)
    time.sleep(READY_PAUSE_S)  # so that one fast worker does not answer for all
    return os.getpid()


def worker_stats() -> dict[str, Any]:
    """This process's studies (fingerprints) and counts: prepared, warmed, points, tasks."""
    return {"pid": os.getpid(), "studies": sorted(_STUDIES), **_STATS}


def in_flight(workers: int) -> int:
    """Tasks kept in flight for this many workers (a million-point study queues few)."""
    return max(8, 4 * workers)


class BatchSizer:
    """How many points the next task runs.

    ``fixed`` (--batch): that many. Otherwise one point a task until a task has come
    back, then as many as take TASK_TARGET_S of work at the work per point measured on
    the workers (a running mean, half weight to the latest task), capped so that the
    points not yet sent still make BATCHES_PER_WORKER batches per worker (the last
    tasks get smaller, so the workers finish together) and at MAX_BATCH.
    """

    def __init__(self, fixed: int | None = None, target_s: float = TASK_TARGET_S) -> None:
        self.fixed = fixed
        self.target_s = target_s
        self.per_point_s: float | None = None
        self.tasks = 0
        self.largest = 0

    def measured(self, points: int, work_s: float) -> None:
        """A task came back: its points took work_s on its worker."""
        if points > 0:
            x = max(work_s, 0.0) / points
            self.per_point_s = x if self.per_point_s is None else 0.5 * (self.per_point_s + x)

    def size(self, remaining: int, workers: int) -> int:
        """The next task's points, with ``remaining`` not yet sent (counted as sent)."""
        if self.fixed is not None:
            n = self.fixed
        elif self.per_point_s is None:
            n = 1
        else:
            want = round(self.target_s / max(self.per_point_s, 1e-9))
            n = min(want, remaining // (BATCHES_PER_WORKER * max(1, workers)), MAX_BATCH)
        n = max(1, min(n, remaining))
        self.tasks += 1
        self.largest = max(self.largest, n)
        return n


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


def _row_head(study: Study, point: Point) -> dict[str, str]:
    row = {"point": str(point.index), "seed": str(study.seed)}
    row.update({n: format_value(v) for n, v in zip(study.factor_names, point.values, strict=True)})
    return row


def error_row(study: Study, point: Point, reason: str) -> dict[str, str]:
    """The row of a point that has no result: status error, metrics empty, the reason."""
    row = _row_head(study, point)
    row.update(dict.fromkeys(study.spec.outputs.metrics, ""))
    row.update(status=STATUS_ERROR, reason=reason)
    return row


def run_point(study: Study, point: Point) -> tuple[dict[str, str], dict[str, np.ndarray] | None]:
    """Simulate one point: its row, and the channels the study keeps (None if none)."""
    from sim import simulate

    metrics = study.spec.outputs.metrics
    keep = study.spec.outputs.channels
    try:
        result = simulate(study.scenario(point.values))
    except Exception as exc:  # any failure of one point is that point's result
        return error_row(study, point, f"{type(exc).__name__}: {exc}"), None
    row = _row_head(study, point)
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

    # What each pool process runs first (a test wraps it; the workers must import it).
    initializer: Callable[..., Any] = staticmethod(init_worker)
    # A dead pool process fails every point in flight: _run_all finds the one that killed it.
    shared_fate = True
    # Several points a task (on the pool; this process runs one at a time).
    batching = True

    def __init__(self, study: Study, workers: int, in_process: bool | None = None) -> None:
        self.study = study
        self.key = study.fingerprint()
        self.workers = max(1, workers)
        self._in_process = self.workers == 1 if in_process is None else in_process
        self.batching = not self._in_process
        self._pool: cf.ProcessPoolExecutor | None = None
        if self._in_process:
            type(self).initializer(study.text, study.source)
        else:
            self._start()

    def _start(self) -> None:
        # spawn, not fork: the parent may already run threads (the progress bar).
        self._pool = cf.ProcessPoolExecutor(
            self.workers,
            mp_context=multiprocessing.get_context("spawn"),
            initializer=type(self).initializer,
            initargs=(self.study.text, self.study.source),
        )

    @property
    def description(self) -> str:
        """What runs the points, for the console."""
        return "this process" if self._in_process else f"{self.workers} local processes"

    def wait_ready(self) -> None:
        """Return once every worker process has started and holds the study (start-up)."""
        if self._in_process:
            return
        if self._pool is None:
            self._start()
        assert self._pool is not None
        seen: set[int] = set()
        try:
            while len(seen) < self.workers:
                futs = [self._pool.submit(worker_ready, self.key) for _ in range(self.workers)]
                seen.update(f.result() for f in futs)
        except BrokenProcessPool as exc:
            raise EngineError(
                f"the local worker processes died while starting ({exc}); see the log above"
            ) from None

    def window(self) -> int:
        """Tasks to keep in flight."""
        return in_flight(self.workers)

    def submit(self, batch: list[Point]) -> cf.Future:
        """Start a task of these points; the future's result is run_batch's."""
        fut: cf.Future
        args = (self.key, [(p.index, p.values) for p in batch])
        if not self._in_process:
            if self._pool is None:  # after a crash (restart), started when next needed
                self.wait_ready()
            assert self._pool is not None
            try:
                return self._pool.submit(run_batch, *args)
            except BrokenProcessPool as exc:  # broke since the last result: as a lost task
                fut = cf.Future()
                fut.set_exception(exc)
                return fut
        fut = cf.Future()
        fut.set_result(run_batch(*args))
        return fut

    def lost(self, exc: BaseException | None) -> bool:
        """Whether a point's failure is its worker process dying."""
        return isinstance(exc, BrokenProcessPool)

    def restart(self) -> None:
        """Drop a broken pool; a new one starts with the next point."""
        self.close()

    def close(self) -> None:
        """Stop the workers."""
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None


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
    startup_s: float = 0.0  # starting and preparing the workers, before the first point
    run_s: float = 0.0  # from the first point submitted to the last result
    tasks: int = 0  # tasks sent (batches; not counting the reruns after a crash)
    batch_max: int = 0  # the most points in one task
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
    if out.exists() and not out.is_dir():
        raise SweepError(f"--out {out}: is a file, not a folder")
    try:
        out.mkdir(parents=True, exist_ok=True)
        (out / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
        (out / "study.toml").write_text(study.text, encoding="utf-8")
        write_rows(results, cols, done)  # drops a torn last line; header for a new sweep
    except OSError as exc:
        raise SweepError(f"--out {out}: cannot write there: {exc.strerror or exc}") from None
    return done


def _discard_new_out(out: Path, existed: bool) -> None:
    """Remove what _prepare_out wrote for a new sweep that never ran a point."""
    for name in (RESULTS, MANIFEST, "study.toml"):
        (out / name).unlink(missing_ok=True)
    if not existed:
        try:
            out.rmdir()
        except OSError:
            pass  # not empty: someone else's files, left alone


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
    batch: int | None = None,
) -> SweepResult:
    """Run every point of the study not yet in the table, then sort, plot, analyse.

    on_start(total, to_run, engine) once; on_progress(done, to_run, errors) per point,
    once its row is written (a task's rows are written together when it comes back).
    batch: points per task (default: BatchSizer's); this process runs one at a time.
    """
    out = out or default_out(study)
    points = sweep_points(study, sensitivity)
    if sensitivity:
        from bench.sweep_sensitivity import require_salib

        require_salib()
    existed = out.exists()
    done = _prepare_out(out, study, points, sensitivity, resume)
    todo = [p for p in points if p.index not in done]
    n_workers = workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    engine: Any
    try:
        if scheduler is not None or dask:
            from bench.sweep_dask import DaskEngine

            engine = DaskEngine(study, scheduler=scheduler, workers=n_workers)
        else:
            engine = LocalEngine(study, min(n_workers, max(1, len(todo))))
    except BaseException:
        if not done:  # a new sweep that could not start leaves nothing to --resume
            _discard_new_out(out, existed)
        raise
    cols = columns(study)
    results = out / RESULTS
    rows = dict(done)
    sizer = BatchSizer(batch if engine.batching else 1)
    k = errors = 0
    t1 = t2 = time.perf_counter()
    try:
        engine.wait_ready()
        t1 = t2 = time.perf_counter()
        if on_start is not None:
            on_start(len(points), len(todo), engine.description)
        with results.open("a", newline="", encoding="utf-8") as f:
            for outcomes in _run_all(engine, todo, sizer):
                for row, channels in outcomes:
                    f.write(_line(cols, row))
                    idx = int(row["point"])
                    rows[idx] = row
                    if channels is not None:
                        (out / "channels").mkdir(exist_ok=True)
                        np.savez_compressed(out / "channels" / f"point-{idx:06d}.npz", **channels)
                f.flush()
                for row, _ in outcomes:
                    k += 1
                    errors += row["status"] == STATUS_ERROR
                    if on_progress is not None:
                        on_progress(k, len(todo), errors)
        t2 = time.perf_counter()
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
        startup_s=t1 - t0,
        run_s=t2 - t1,
        tasks=sizer.tasks,
        batch_max=sizer.largest,
        engine=engine.description,
    )
    if plots:
        from bench.sweep_plots import plot_summary

        res.plots = plot_summary(study, [rows[i] for i in sorted(rows)], out / "plots")
    if sensitivity:
        from bench.sweep_sensitivity import analyze_to_file

        res.sensitivity = analyze_to_file(study, rows, out / "sensitivity.csv")
    return res


def _failure(fut: cf.Future) -> BaseException | None:
    if fut.cancelled():
        return cf.CancelledError("the engine cancelled the point")
    return fut.exception()


def _stop(exc: BaseException) -> NoReturn:
    if isinstance(exc, EngineError):
        raise exc
    raise EngineError(f"the workers failed: {type(exc).__name__}: {exc}") from exc


def crash_reason(exc: BaseException) -> str:
    """A lost worker's row reason: what died, and the engine's first sentence on it."""
    first = str(exc).split(". ")[0].rstrip(".")
    return f"worker crashed: its process died running this point ({type(exc).__name__}: {first})"


def _run_all(engine: Any, todo: list[Point], sizer: BatchSizer) -> Iterator[list[Outcome]]:
    """Each task's outcomes as it completes, with a bounded number of tasks in flight.

    The bound follows the engine's worker count, asked again as results come in (workers
    may join a cluster mid-sweep); the sizer sizes each task from the work measured so
    far. A task whose worker died is a lost batch: its points run again one a task (on a
    fresh pool, one at a time), so that only the point that kills its worker gets the
    error row. When one dead pool process fails every task in flight
    (``engine.shared_fate``), all of their points run again that way. Any other failure
    of the engine stops the sweep (EngineError).
    """
    sent = 0
    pending: dict[cf.Future, list[Point]] = {}
    while True:
        window = engine.window()
        while len(pending) < window and sent < len(todo):
            n = sizer.size(len(todo) - sent, engine.workers)
            batch = todo[sent : sent + n]
            sent += n
            pending[engine.submit(batch)] = batch
        if not pending:
            return
        finished, _ = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
        if engine.shared_fate and any(engine.lost(_failure(f)) for f in finished):
            cf.wait(pending)  # the others fail with it, or finished just before
            finished = set(pending)
        suspects: list[Point] = []
        for fut in sorted(finished, key=lambda f: pending[f][0].index):
            batch = pending.pop(fut)
            exc = _failure(fut)
            if exc is None:
                outcomes, work_s = fut.result()
                sizer.measured(len(batch), work_s)
                yield outcomes
            elif not engine.lost(exc):
                _stop(exc)
            elif engine.shared_fate or len(batch) > 1:
                suspects.extend(batch)
            else:
                yield [(error_row(engine.study, batch[0], crash_reason(exc)), None)]
        if suspects:
            yield from _isolate(engine, suspects)


def _isolate(engine: Any, suspects: list[Point]) -> Iterator[list[Outcome]]:
    """Run each point alone (a fresh pool); one that kills its worker gets an error row."""
    engine.restart()
    for point in suspects:
        fut = engine.submit([point])
        cf.wait([fut])
        exc = _failure(fut)
        if exc is None:
            yield fut.result()[0]
        elif engine.lost(exc):
            yield [(error_row(engine.study, point, crash_reason(exc)), None)]
            engine.restart()
        else:
            _stop(exc)


__all__ = [
    "BatchSizer",
    "EngineError",
    "StudyFileError",
    "SweepError",
    "SweepResult",
    "columns",
    "init_worker",
    "run_point",
    "run_sweep",
]
