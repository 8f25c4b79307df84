"""The sweep on Dask (a LocalCluster, or a running scheduler) gives the local run's table."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.study import parse
from bench.sweep import run_sweep

from .test_sweep_run import TINY

distributed = pytest.importorskip("distributed", reason="the dask extra is not installed")


def test_dask_local_cluster_gives_the_local_table(tmp_path: Path) -> None:
    study = parse(TINY, "tiny.toml")
    local = run_sweep(study, tmp_path / "local", workers=1, plots=False)
    dask = run_sweep(study, tmp_path / "dask", workers=2, dask=True, plots=False)
    assert dask.engine == "Dask LocalCluster, 2 workers"
    assert (dask.ran, dask.errors) == (6, 0)
    assert dask.results.read_text() == local.results.read_text()
    name = "channels/point-000005.npz"
    with np.load(tmp_path / "local" / name) as a, np.load(tmp_path / "dask" / name) as b:
        assert np.array_equal(a["t_halfshaft"], b["t_halfshaft"])


def test_sweep_on_a_running_scheduler(tmp_path: Path) -> None:
    study = parse(TINY.replace('channels = ["t_halfshaft"]', ""), "tiny.toml")
    local = run_sweep(study, tmp_path / "local", workers=1, plots=False)
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None
    ) as cluster:
        res = run_sweep(study, tmp_path / "dask", scheduler=cluster.scheduler_address, plots=False)
        assert res.engine.startswith(f"Dask {cluster.scheduler_address}, 1 workers")
    assert res.results.read_text() == local.results.read_text()
