"""harpoon-bench sweep on local cores: rows, failures, resume, the CLI, the process pool."""

from __future__ import annotations

import concurrent.futures as cf
import csv
import functools
import json
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

import bench.sweep as sweep
import bench.sweep_cmd as sweep_cmd
from bench.cli import app
from bench.study import SHIPPED, Point, Study, load, parse
from bench.sweep import EngineError, LocalEngine, SweepError, columns, run_sweep

from . import sweep_hooks

runner = CliRunner()

# Six short engagements: 2 -> 1 at two thresholds and three springs (about 10 ms each).
TINY = """
[study]
name = "tiny"

[scenario]
gears = [2, 1]
motor_rpm = 1500
restore = false

[[factor]]
name = "control.dspeed_rpm"
values = [10, 20]

[[factor]]
name = "synchronizer.k_rg"
range = [1500, 3500]
steps = 3

[outputs]
metrics = ["torque_peak_nm", "engaging_time_s", "engaged", "phases.IV.duration_s"]
channels = ["t_halfshaft"]
"""

# x_2 = 6 mm is fine alone and a 0.8 mm chamfer is fine alone; together the chamfers no
# longer fit between x_1 and x_2: that point's Scenario raises, the others run.
FAILING = """
[study]
name = "failing"

[scenario]
gears = [2, 1]
restore = false

[[factor]]
name = "synchronizer.x_2"
values = [0.010, 0.006]

[[factor]]
name = "synchronizer.chamfer_axial_m"
values = [1.06e-5, 8e-4]
"""


def load_text(text: str, tmp_path: Path) -> Study:
    path = tmp_path / "study.toml"
    path.write_text(text, encoding="utf-8")
    return load(path)


def read(path: Path) -> list[dict[str, str]]:
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def test_sweep_writes_one_row_per_point_sorted(tmp_path: Path) -> None:
    study = parse(TINY, "tiny.toml")
    res = run_sweep(study, tmp_path / "out", workers=1)
    assert (res.total, res.ran, res.errors) == (6, 6, 0)
    rows = read(res.results)
    assert list(rows[0]) == columns(study)
    assert [r["point"] for r in rows] == [str(i) for i in range(6)]
    assert [r["control.dspeed_rpm"] for r in rows] == ["10.0"] * 3 + ["20.0"] * 3
    assert {r["status"] for r in rows} == {"ok"} and {r["engaged"] for r in rows} == {"true"}
    assert all(
        float(r["torque_peak_nm"]) > 0 and float(r["phases.IV.duration_s"]) > 0 for r in rows
    )
    assert {r["seed"] for r in rows} == {"0"}
    # The larger threshold engages sooner (docs/validation.md; thesis ch. 6.5.2).
    assert float(rows[3]["engaging_time_s"]) < float(rows[0]["engaging_time_s"])
    with np.load(tmp_path / "out" / "channels" / "point-000004.npz") as npz:
        assert set(npz.files) == {"t", "t_halfshaft"} and npz["t"].size > 100
    assert {p.name for p in res.plots} == {
        "torque_peak_nm.png", "engaging_time_s.png", "engaged.png", "phases_IV_duration_s.png"
    }  # fmt: skip
    manifest = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert manifest["fingerprint"] == study.fingerprint() and manifest["points"] == 6


def test_a_failing_point_gets_its_row_and_the_sweep_goes_on(tmp_path: Path) -> None:
    study = load_text(FAILING, tmp_path)  # each value passes the load-time check alone
    res = run_sweep(study, tmp_path / "out", workers=1, plots=False)
    rows = read(res.results)
    assert len(rows) == 4 and res.errors == 1
    bad = rows[3]
    assert bad["status"] == "error"
    assert bad["reason"].startswith("ParameterError:") and "chamfer_axial_m" in bad["reason"]
    assert bad["torque_peak_nm"] == ""
    assert rows[0]["status"] == "ok"
    # A 0.8 mm chamfer blocks the prong (docs/model.md): it runs, and says why it did not lock.
    assert rows[1]["status"] == "not engaged" and "did not lock up" in rows[1]["reason"]


def test_resume_runs_only_the_missing_points(tmp_path: Path) -> None:
    study = parse(TINY, "tiny.toml")
    out = tmp_path / "out"
    full = run_sweep(study, out, workers=1, plots=False)
    reference = full.results.read_text()
    # As a crash leaves it: rows in completion order, the last one torn mid-line.
    lines = reference.splitlines(keepends=True)
    full.results.write_text(lines[0] + lines[4] + lines[2] + lines[5][:9])
    with pytest.raises(SweepError, match="--resume"):
        run_sweep(study, out, workers=1, plots=False)
    again = run_sweep(study, out, workers=1, plots=False, resume=True)
    assert (again.skipped, again.ran) == (2, 4)
    assert again.results.read_text() == reference
    nothing = run_sweep(study, out, workers=1, plots=False, resume=True)
    assert (nothing.skipped, nothing.ran) == (6, 0)
    other = parse(TINY.replace("values = [10, 20]", "values = [10, 30]"), "other.toml")
    with pytest.raises(SweepError, match="different sweep"):
        run_sweep(other, out, workers=1, plots=False, resume=True)


def test_two_processes_give_the_same_table_as_one(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    study = parse(TINY, "tiny.toml")
    one = run_sweep(study, tmp_path / "one", workers=1, plots=False)
    log = tmp_path / "workers.log"
    monkeypatch.setenv(sweep_hooks.LOG_ENV, str(log))
    monkeypatch.setattr(LocalEngine, "initializer", staticmethod(sweep_hooks.pool_initializer))
    two = run_sweep(study, tmp_path / "two", workers=2, plots=False)
    assert two.engine == "2 local processes"
    assert two.results.read_text() == one.results.read_text()
    # Each process was prepared, and loaded the kernel, once; not once per point.
    lines = sweep_hooks.read_log(log)
    pids = {what: sorted(ln[1] for ln in lines if ln[0] == what) for what in ("init", "warm")}
    assert len(pids["init"]) == 2 and len(set(pids["init"])) == 2
    assert pids["warm"] == pids["init"]
    points = [ln for ln in lines if ln[0] == "point"]
    assert sorted(int(ln[2]) for ln in points) == list(range(6))
    assert {ln[1] for ln in points} <= set(pids["init"])


def test_a_study_is_prepared_once_per_process_and_kept_by_fingerprint(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setattr(sweep, "_STUDIES", {})
    monkeypatch.setattr(sweep, "_STATS", {"prepared": 0, "warmed": 0, "points": 0, "tasks": 0})
    warmed: list[int] = []
    monkeypatch.setattr(sweep, "warm_kernel", lambda: warmed.append(1))
    a, b = parse(TINY, "a.toml"), parse(TINY.replace("motor_rpm = 1500", "motor_rpm = 2000"), "b")
    assert sweep.init_worker(a.text, a.source) == a.fingerprint()
    assert sweep.init_worker(a.text, a.source, a.fingerprint()) == a.fingerprint()
    assert sweep.init_worker(b.text, b.source, b.fingerprint()) == b.fingerprint()
    assert sweep.worker_stats()["studies"] == sorted([a.fingerprint(), b.fingerprint()])
    assert (sweep.worker_stats()["prepared"], len(warmed)) == (2, 1)
    # Each point runs under its own study, whichever was prepared last.
    [(row_a, _)], _ = sweep.run_batch(a.fingerprint(), [(0, a.points()[0].values)])
    [(row_b, _)], _ = sweep.run_batch(b.fingerprint(), [(0, b.points()[0].values)])
    assert row_a["engaging_time_s"] != row_b["engaging_time_s"]
    with pytest.raises(EngineError, match="not prepared for study 0123"):
        sweep.run_batch("0123", [(0, a.points()[0].values)])
    with pytest.raises(EngineError, match="same harpoon-bench version"):
        sweep.init_worker(a.text, a.source, "0123456789abcdef")


@pytest.mark.parametrize("batch", [1, 3])
def test_a_point_that_kills_its_pool_worker_gets_an_error_row(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, batch: int
) -> None:
    study = parse(TINY.replace('channels = ["t_halfshaft"]', ""), "tiny.toml")
    local = read(run_sweep(study, tmp_path / "local", workers=1, plots=False).results)
    monkeypatch.setenv(sweep_hooks.CRASH_ENV, "2")
    monkeypatch.setattr(LocalEngine, "initializer", staticmethod(sweep_hooks.pool_initializer))
    # A pool of one process: the crash fails every point in flight with it.
    monkeypatch.setattr(sweep, "LocalEngine", functools.partial(LocalEngine, in_process=False))
    res = run_sweep(study, tmp_path / "pool", workers=1, plots=False, batch=batch)
    rows = read(res.results)
    assert (res.ran, res.errors, res.tasks) == (6, 1, 6 // batch)
    assert rows[2]["status"] == "error" and rows[2]["torque_peak_nm"] == ""
    assert rows[2]["reason"].startswith("worker crashed: its process died running this point")
    assert "BrokenProcessPool" in rows[2]["reason"]
    # The points in flight with it (its batch's and the others') ran again, alone, and
    # the sweep went on.
    assert rows[:2] + rows[3:] == local[:2] + local[3:]


class _Instant:
    """An engine whose tasks finish at once, each point reporting ``work_s`` of work on
    the worker; its window grows as workers 'join'."""

    shared_fate = False
    batching = True

    def __init__(self, windows: list[int], workers: int = 1, work_s: float = 0.0) -> None:
        self.windows = windows
        self.workers = workers
        self.work_s = work_s
        self.current = 0
        self.in_flight = 0
        self.seen: list[tuple[int, int]] = []  # (window, tasks in flight) at each submit
        self.sizes: list[tuple[int, int]] = []  # (points, points not yet sent) at each submit
        self.sent = 0
        self.todo = 0

    def window(self) -> int:
        self.current = self.windows.pop(0) if len(self.windows) > 1 else self.windows[0]
        return self.current

    def submit(self, batch: list[Point]) -> cf.Future:
        self.in_flight += 1
        self.seen.append((self.current, self.in_flight))
        self.sizes.append((len(batch), self.todo - self.sent))
        self.sent += len(batch)
        fut: cf.Future = cf.Future()
        fut.set_result(([({"point": str(p.index)}, None) for p in batch], self.work_s * len(batch)))
        return fut

    def lost(self, exc: BaseException | None) -> bool:
        return False

    def run(self, n: int, sizer: sweep.BatchSizer) -> list[int]:
        """Points 0..n-1 through _run_all: the point indices in the order they came back."""
        self.todo = n
        done = []
        for outcomes in sweep._run_all(self, [Point(i, ()) for i in range(n)], sizer):
            done.extend(int(row["point"]) for row, _ in outcomes)
            self.in_flight -= 1
        return done


def test_the_in_flight_window_follows_the_worker_count() -> None:
    engine = _Instant([2, 2, 5])
    assert sorted(engine.run(20, sweep.BatchSizer(1))) == list(range(20))
    # Asked again as results come in: 2 tasks in flight while it said 2, then 5.
    peak = {w: max(n for ww, n in engine.seen if ww == w) for w, _ in engine.seen}
    assert peak == {2: 2, 5: 5}


def test_batch_sizes_follow_the_measured_work_and_leave_work_for_every_worker() -> None:
    engine = _Instant([8], workers=2, work_s=0.005)  # 5 ms a point
    sizer = sweep.BatchSizer()
    assert engine.run(2000, sizer) == list(range(2000))  # every point once, in order
    sizes = engine.sizes
    assert sizes[:8] == [(1, 2000 - i) for i in range(8)]  # nothing measured yet
    for n, remaining in sizes[8:]:
        cap = max(1, remaining // (sweep.BATCHES_PER_WORKER * 2))
        assert n <= cap, (n, remaining)  # a few batches per worker of what is left
        assert 0.1 <= n * 0.005 <= 0.5 or n == cap, (n, remaining)
    assert max(n for n, _ in sizes) == round(sweep.TASK_TARGET_S / 0.005) == sizer.largest
    assert sizes[-1][0] == 1 and sizer.tasks == len(sizes)  # the last tasks get small
    # Slow points: one a task; very fast ones: at most MAX_BATCH; --batch: as asked.
    slow = _Instant([8], work_s=2.0)
    slow.run(50, sweep.BatchSizer())
    assert {n for n, _ in slow.sizes} == {1}
    fast = _Instant([8], work_s=1e-7)
    fast.run(100_000, sweep.BatchSizer())
    assert max(n for n, _ in fast.sizes) == sweep.MAX_BATCH
    fixed = _Instant([8], workers=2, work_s=0.005)
    fixed.run(100, sweep.BatchSizer(7))
    assert [n for n, _ in fixed.sizes] == [7] * 14 + [2]


@pytest.mark.parametrize("name", SHIPPED)
def test_each_shipped_study_runs(name: str) -> None:
    study = load(name)
    points = study.points()
    for point in {points[0].index: points[0], points[-1].index: points[-1]}.values():
        row, _ = sweep.run_point(study, point)
        assert list(row) and set(row) == set(columns(study)), name
        assert row["status"] in ("ok", "not engaged"), (name, point, row["reason"])
        if row["status"] == "ok":
            assert all(row[m] != "" for m in study.spec.outputs.metrics), (name, row)


def test_cli_sweep_runs_and_reports(tmp_path: Path) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    out = tmp_path / "out"
    res = runner.invoke(app, ["sweep", str(path), "--out", str(out), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "6 points run" in res.output and len(read(out / "results.csv")) == 6
    res = runner.invoke(app, ["sweep", str(path), "--out", str(out), "--workers", "1"])
    assert res.exit_code == 2 and "--resume" in res.output
    res = runner.invoke(app, ["sweep", str(path), "--dry-run"])
    assert res.exit_code == 0 and "6 points" in res.output
    res = runner.invoke(
        app, ["sweep", str(path), "--dry-run", "--out", str(out)], env={"COLUMNS": "300"}
    )
    assert res.exit_code == 0 and "exists: the run needs --resume" in res.output, res.output


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["no-such-study"], "shipped studies: spring-bilateral"),
        (["spring-bilateral", "--dask", "--scheduler", "tcp://x:1"], "pick one"),
        (["spring-bilateral", "--sensitivity"], "needs a 'range' on every factor"),
    ],
)
def test_cli_sweep_bad_input(args: list[str], needle: str) -> None:
    res = runner.invoke(app, ["sweep", *args])
    assert res.exit_code == 2 and needle in res.output, res.output


def test_cli_sweep_refuses_an_out_it_cannot_use(tmp_path: Path) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    a_file = tmp_path / "a.csv"
    a_file.write_text("mine\n")
    res = runner.invoke(app, ["sweep", str(path), "--out", str(a_file)], env={"COLUMNS": "300"})
    assert res.exit_code == 2 and "is a file, not a folder" in res.output, res.output
    assert a_file.read_text() == "mine\n"
    res = runner.invoke(app, ["sweep", str(path), "--out", str(a_file / "sub")])
    assert res.exit_code == 2 and "Traceback" not in res.output, res.output


def test_a_sweep_whose_engine_cannot_start_leaves_nothing_to_resume(tmp_path: Path) -> None:
    pytest.importorskip("distributed", reason="the dask extra is not installed")
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    out = tmp_path / "out"
    res = runner.invoke(app, ["sweep", str(path), "--out", str(out), "--scheduler", "garbage"])
    assert res.exit_code == 2 and "cannot connect" in res.output, res.output
    assert not out.exists()  # a fresh run is not told to --resume a sweep that never ran
    res = runner.invoke(app, ["sweep", str(path), "--out", str(out), "--workers", "1"])
    assert res.exit_code == 0, res.output


def test_without_dask_the_message_says_what_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "distributed", None)
    # Import bench.sweep_dask afresh without distributed, and drop that copy afterwards
    # (monkeypatch puts back a copy imported before this test, if there was one).
    monkeypatch.delitem(sys.modules, "bench.sweep_dask", raising=False)
    try:
        with pytest.raises(SweepError, match=r"harpoon-bench\[dask\]"):
            run_sweep(parse(TINY, "tiny.toml"), tmp_path / "out", dask=True, plots=False)
    finally:
        sys.modules.pop("bench.sweep_dask", None)


def test_cli_sweep_interrupted_exits_130_and_resumes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    reference = run_sweep(parse(TINY, str(path)), tmp_path / "ref", workers=1, plots=False)

    def ctrl_c_after_two(*args, on_progress, **kw):  # type: ignore[no-untyped-def]
        def progressed(done: int, todo: int, errors: int) -> None:
            on_progress(done, todo, errors)
            if done == 2:
                raise KeyboardInterrupt

        return run_sweep(*args, on_progress=progressed, **kw)

    out = tmp_path / "out"
    args = ["sweep", str(path), "--out", str(out), "--workers", "1", "--no-plots"]
    with monkeypatch.context() as m:
        m.setattr(sweep_cmd, "run_sweep", ctrl_c_after_two)
        res = runner.invoke(app, args)
    assert res.exit_code == 130 and "--resume" in res.output, res.output
    assert [r["point"] for r in read(out / "results.csv")] == ["0", "1"]
    res = runner.invoke(app, [*args, "--resume"])
    assert res.exit_code == 0 and "2 already done" in res.output, res.output
    assert (out / "results.csv").read_text() == reference.results.read_text()


def test_cli_sweep_stops_with_exit_3_when_a_worker_lacks_the_study(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    monkeypatch.setattr(sweep, "_STUDIES", {})
    monkeypatch.setattr(LocalEngine, "initializer", staticmethod(lambda text, source: None))
    res = runner.invoke(app, ["sweep", str(path), "--out", str(tmp_path / "o"), "--workers", "1"])
    assert res.exit_code == 3, res.output
    assert "not prepared for study" in res.output and "--resume" in res.output


def test_cli_sweep_help_shows_the_defaults() -> None:
    res = runner.invoke(app, ["sweep", "--help"], env={"COLUMNS": "200"})
    assert res.exit_code == 0
    assert "Output folder [default: ./sweeps/<study name>/]." in res.output
    assert "[default: all local cores]" in res.output
    assert "3 the workers failed" in " ".join(res.output.split())


def test_plot_axes_carry_the_metrics_unit() -> None:
    from bench.sweep_plots import _with_unit

    assert _with_unit("torque_peak_nm") == "torque_peak_nm [Nm]"
    assert _with_unit("engaging_time_s") == "engaging_time_s [s]"
    assert _with_unit("max_jerk_mps3") == "max_jerk_mps3 [m/s³]"
    assert _with_unit("engaged") == "engaged"


def test_plots_label_the_factors_unit_and_skip_a_metric_that_is_never_a_number(
    tmp_path: Path,
) -> None:
    from matplotlib import pyplot as plt

    from bench import sweep_plots
    from sim.params import parameter_unit

    assert parameter_unit("synchronizer.k_rg") == "Nm/rad"
    assert parameter_unit("powertrain.j_m") == "kg m2"
    assert parameter_unit("scenario.motor_rpm") == "" and parameter_unit("no.such") == ""
    study = parse(TINY, "tiny.toml")
    rows = [
        {
            "control.dspeed_rpm": str(dv),
            "synchronizer.k_rg": str(k),
            "torque_peak_nm": str(10.0 + k / 1000),
            "engaging_time_s": "",  # as on a rig: never a number
            "engaged": "true",
            "phases.IV.duration_s": "0.1",
            "status": "ok",
        }
        for dv in (10.0, 20.0)
        for k in (1500.0, 3500.0)
    ]
    labels: list[str] = []
    real_savefig = plt.Figure.savefig

    def savefig(fig: plt.Figure, *args: object, **kwargs: object) -> None:
        labels.extend(ax.get_xlabel() for ax in fig.axes if ax.get_visible())
        real_savefig(fig, *args, **kwargs)

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(plt.Figure, "savefig", savefig)
        written = sweep_plots.plot_summary(study, rows, tmp_path)
    assert sorted(p.name for p in written) == [
        "engaged.png",
        "phases_IV_duration_s.png",
        "torque_peak_nm.png",
    ]
    assert "synchronizer.k_rg [Nm/rad]" in labels and "control.dspeed_rpm [rpm]" in labels
