"""The sweep on Dask (a LocalCluster, or a running scheduler) gives the local run's table.

One LocalCluster of one worker is shared by the tests that use a running scheduler
(its start-up is a few seconds). It gives up on a task the first time its worker dies
(allowed-failures 0) and sends each worker one task at a time (worker-saturation 1.0),
so that the crash test knows which point was running when the worker died.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

import bench.sweep_dask as sweep_dask
from bench.cli import app
from bench.study import Study, parse
from bench.sweep import run_sweep, worker_stats

from . import sweep_hooks
from .test_sweep_run import FAILING, TINY, read

distributed = pytest.importorskip("distributed", reason="the dask extra is not installed")
dask = pytest.importorskip("dask")

runner = CliRunner()


class KillOnPoint(distributed.WorkerPlugin):
    """The worker that runs point ``index`` of study ``key`` dies (tests/bench/sweep_hooks)."""

    def __init__(self, index: int, key: str) -> None:
        self.index = index
        self.key = key

    def setup(self, worker: Any) -> None:
        sweep_hooks.install(self.index, self.key)

    def teardown(self, worker: Any) -> None:
        sweep_hooks.uninstall()


@pytest.fixture(scope="module")
def cluster() -> Iterator[Any]:
    config = {
        "distributed.scheduler.allowed-failures": 0,
        "distributed.scheduler.worker-saturation": 1.0,
    }
    with (
        dask.config.set(config),
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
        ) as c,
    ):
        yield c


@pytest.fixture(scope="module")
def client(cluster: Any) -> Iterator[Any]:
    with distributed.Client(cluster) as c:
        yield c


def tiny(rpm: int, channels: bool = False, steps: int = 3) -> Study:
    """TINY at another motor speed (a study no other test has put on the cluster), with
    2 x ``steps`` points."""
    text = TINY.replace("motor_rpm = 1500", f"motor_rpm = {rpm}").replace(
        "steps = 3", f"steps = {steps}"
    )
    return parse(text if channels else text.replace('channels = ["t_halfshaft"]', ""), "t.toml")


def stats(client: Any) -> dict[str, dict]:
    return client.run(worker_stats)


def test_cli_dask_local_cluster_gives_the_local_table(tmp_path: Path) -> None:
    path = tmp_path / "tiny.toml"
    path.write_text(TINY, encoding="utf-8")
    local = run_sweep(parse(TINY, str(path)), tmp_path / "local", workers=1, plots=False)
    out = tmp_path / "dask"
    args = ["sweep", str(path), "--out", str(out), "--dask", "--workers", "2", "--no-plots"]
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert "6 points run (Dask LocalCluster, 2 workers)" in res.output
    assert (out / "results.csv").read_text() == local.results.read_text()
    name = "channels/point-000005.npz"
    with np.load(tmp_path / "local" / name) as a, np.load(out / name) as b:
        assert np.array_equal(a["t_halfshaft"], b["t_halfshaft"])


def test_cli_sweep_on_a_running_scheduler(tmp_path: Path, cluster: Any, client: Any) -> None:
    study = tiny(1600)
    path = tmp_path / "tiny.toml"
    path.write_text(study.text, encoding="utf-8")
    local = run_sweep(study, tmp_path / "local", workers=1, plots=False)
    before = stats(client)
    out = tmp_path / "dask"
    args = ["sweep", str(path), "--out", str(out), "--scheduler", cluster.scheduler_address]
    res = runner.invoke(app, [*args, "--no-plots", "--batch", "4"])
    assert res.exit_code == 0, res.output
    assert f"(Dask {cluster.scheduler_address}, 1 workers, 2 tasks of up to 4 points)" in (
        res.output
    )
    assert (out / "results.csv").read_text() == local.results.read_text()
    # The worker parsed the study once and ran every point; its kernel was loaded once.
    after = stats(client)
    for w, s in after.items():
        assert study.fingerprint() in s["studies"] and s["warmed"] == 1
        assert s["prepared"] - before[w]["prepared"] == 1
    assert sum(s["points"] - before[w]["points"] for w, s in after.items()) == 6
    assert sum(s["tasks"] - before[w]["tasks"] for w, s in after.items()) == 2


def test_workers_that_cannot_load_the_study_stop_the_sweep_as_an_engine_failure(
    tmp_path: Path, cluster: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    # What a worker of another version (or without harpoon-bench) does at registration.
    import distributed

    def refuse(self: Any, plugin: Any, name: str | None = None, **kw: Any) -> None:
        raise RuntimeError("No module named 'bench'")

    monkeypatch.setattr(distributed.Client, "register_plugin", refuse)
    path = tmp_path / "tiny.toml"
    path.write_text(tiny(1600).text, encoding="utf-8")
    args = ["sweep", str(path), "--out", str(tmp_path / "out"), "--no-plots"]
    res = runner.invoke(app, [*args, "--scheduler", cluster.scheduler_address])
    assert res.exit_code == 3, res.output
    assert "could not load the study" in " ".join(res.output.split())


def test_two_studies_at_once_on_one_cluster_keep_their_own_points(
    tmp_path: Path, cluster: Any
) -> None:
    a, b = tiny(1700), tiny(2500)
    local = {s.name + k: run_sweep(s, tmp_path / k, workers=1, plots=False) for k, s in
             (("a", a), ("b", b))}  # fmt: skip
    # Both sweeps register their study before either runs a point.
    both_ready = threading.Barrier(2, timeout=60)
    tables: dict[str, str] = {}
    errors: list[BaseException] = []

    def sweep(key: str, study: Study) -> None:
        try:
            res = run_sweep(
                study,
                tmp_path / f"dask-{key}",
                scheduler=cluster.scheduler_address,
                plots=False,
                on_start=lambda *_: both_ready.wait(),
            )
            tables[key] = res.results.read_text()
        except BaseException as exc:
            errors.append(exc)
            both_ready.abort()

    threads = [threading.Thread(target=sweep, args=ks) for ks in (("a", a), ("b", b))]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors
    assert tables["a"] == local["tinya"].results.read_text()
    assert tables["b"] == local["tinyb"].results.read_text()
    assert tables["a"] != tables["b"]


def test_workers_joining_mid_sweep_get_points(
    tmp_path: Path, cluster: Any, client: Any, monkeypatch: pytest.MonkeyPatch
) -> None:
    text = TINY.replace('channels = ["t_halfshaft"]', "").replace(
        "range = [1500, 3500]\nsteps = 3", "range = [1500, 3500]\nsteps = 60"
    )
    study = parse(text.replace("motor_rpm = 1500", "motor_rpm = 1800"), "many.toml")
    local = run_sweep(study, tmp_path / "local", workers=1, plots=False)
    monkeypatch.setattr(sweep_dask.DaskEngine, "RECOUNT_S", 0.0)
    counts: list[int] = []
    window = sweep_dask.DaskEngine.window

    def counted(self: Any) -> int:
        w = window(self)
        counts.append(self.workers)
        return w

    monkeypatch.setattr(sweep_dask.DaskEngine, "window", counted)

    def scale_up_once(done: int, todo: int, errors: int) -> None:
        if done == 1:
            cluster.scale(2)
            client.wait_for_workers(2, timeout=60)

    before = set(stats(client))
    try:
        res = run_sweep(
            study,
            tmp_path / "dask",
            scheduler=cluster.scheduler_address,
            plots=False,
            on_progress=scale_up_once,
            batch=1,  # one point a task: the in-flight ones do not drain the study during the join
        )
        new = {w: s for w, s in stats(client).items() if w not in before}
    finally:
        cluster.scale(1)
        client.wait_for_workers(1)
    assert res.results.read_text() == local.results.read_text()
    assert counts[0] == 1 and counts[-1] == 2
    # The worker that joined was prepared when it joined, and ran points of this sweep.
    assert len(new) == 1
    (joined,) = new.values()
    assert joined["studies"] == [study.fingerprint()] and joined["points"] > 0


# One point a task (6 points: all sent before a task has come back), and a batch: tasks
# 0-2 and 3-5, the second lost and its points run again one a task.
@pytest.mark.parametrize(("crash", "batch", "tasks"), [(3, None, 6), (4, 3, 2)])
def test_a_point_that_kills_its_dask_worker_gets_an_error_row(
    tmp_path: Path, cluster: Any, client: Any, crash: int, batch: int | None, tasks: int
) -> None:
    study = tiny(1900 + crash)
    local = run_sweep(study, tmp_path / "local", workers=1, plots=False)
    client.register_plugin(KillOnPoint(crash, study.fingerprint()), name="kill-on-point")
    try:
        res = run_sweep(
            study, tmp_path / "dask", scheduler=cluster.scheduler_address, plots=False, batch=batch
        )
    finally:
        client.unregister_worker_plugin("kill-on-point")
        client.wait_for_workers(1)
    rows, want = read(res.results), read(local.results)
    assert (res.ran, res.errors, res.tasks) == (6, 1, tasks)
    assert rows[crash]["status"] == "error" and rows[crash]["engaging_time_s"] == ""
    assert rows[crash]["reason"].startswith("worker crashed: its process died running this point")
    assert "KilledWorker" in rows[crash]["reason"]
    assert rows[:crash] + rows[crash + 1 :] == want[:crash] + want[crash + 1 :]


def test_batched_tasks_give_the_local_table(tmp_path: Path, cluster: Any, client: Any) -> None:
    study = tiny(2200, channels=True, steps=20)
    local = run_sweep(study, tmp_path / "local", workers=1, plots=False)
    before = stats(client)
    res = run_sweep(study, tmp_path / "dask", scheduler=cluster.scheduler_address, plots=False)
    # Sized from the work measured: one point a task until the first came back, then more.
    assert res.batch_max > 1 and res.tasks < res.ran == 40
    tasks = sum(s["tasks"] - before.get(w, {"tasks": 0})["tasks"] for w, s in stats(client).items())
    assert tasks == res.tasks
    assert res.results.read_text() == local.results.read_text()
    for i in range(40):
        name = f"channels/point-{i:06d}.npz"
        with np.load(tmp_path / "local" / name) as a, np.load(tmp_path / "dask" / name) as b:
            assert np.array_equal(a["t_halfshaft"], b["t_halfshaft"]), name


def test_a_point_that_raises_inside_a_batch_gets_its_row_and_the_batch_the_rest(
    tmp_path: Path, cluster: Any
) -> None:
    study = parse(FAILING, "failing.toml")
    local = run_sweep(study, tmp_path / "local", workers=1, plots=False)
    res = run_sweep(
        study, tmp_path / "dask", scheduler=cluster.scheduler_address, plots=False, batch=4
    )
    assert (res.ran, res.errors, res.tasks) == (4, 1, 1)
    assert res.results.read_text() == local.results.read_text()
    rows = read(res.results)
    assert rows[3]["status"] == "error" and rows[3]["reason"].startswith("ParameterError:")
    assert [r["status"] for r in rows[:3]] == ["ok", "not engaged", "ok"]


def test_the_progress_callback_counts_every_point_once_its_row_is_written(
    tmp_path: Path, cluster: Any
) -> None:
    study = tiny(2300, steps=6)  # 12 points: tasks of 5, 5 and 2
    out = tmp_path / "dask"
    calls: list[tuple[int, int, int, int]] = []  # done, to run, errors, rows in the file

    def progressed(done: int, todo: int, errors: int) -> None:
        calls.append((done, todo, errors, len(read(out / "results.csv"))))

    res = run_sweep(
        study,
        out,
        scheduler=cluster.scheduler_address,
        plots=False,
        batch=5,
        on_progress=progressed,
    )
    assert res.tasks == 3
    assert [c[:3] for c in calls] == [(k, 12, 0) for k in range(1, 13)]
    # A task's rows are in the table (flushed) before its points are counted.
    assert [c[3] for c in calls] == [5] * 5 + [10] * 5 + [12] * 2
