"""The sweep's points on a Dask distributed cluster (an optional extra).

``--scheduler ADDRESS`` connects to a running scheduler; ``--dask`` starts a LocalCluster
of ``--workers`` processes (one thread each: the kernel holds the GIL). A worker plugin
parses the study and loads the compiled kernel once per worker, when the worker joins,
not once per point; each task is then one point by index. The client writes the rows,
so the table is the same as a local run's.
"""

from __future__ import annotations

import concurrent.futures as cf
from typing import Any

from bench.study import Point, Study
from bench.sweep import SweepError, init_worker, run_indexed

INSTALL_HINT = 'pip install "harpoon-bench[dask]"'
PLUGIN_NAME = "harpoon-bench-sweep"

try:  # the plugin must be a WorkerPlugin; without the extra, DaskEngine says what to install
    from distributed import WorkerPlugin as _PluginBase
except ImportError:  # pragma: no cover - exercised only without the extra
    _PluginBase = object  # type: ignore[assignment,misc]


def _distributed() -> Any:
    try:
        import distributed
    except ImportError:
        raise SweepError(
            f"--scheduler/--dask need Dask distributed, an optional extra: {INSTALL_HINT}"
        ) from None
    return distributed


class StudyPlugin(_PluginBase):
    """Worker plugin: prepare each worker (study and kernel) when it starts or joins."""

    name = PLUGIN_NAME

    def __init__(self, text: str, source: str) -> None:
        self.text = text
        self.source = source

    def setup(self, worker: Any) -> None:
        """Parse the study and warm the kernel in the worker's process."""
        init_worker(self.text, self.source)

    def teardown(self, worker: Any) -> None:
        """Nothing to release."""


class DaskEngine:
    """Points as Dask tasks, on a given scheduler or a LocalCluster started here."""

    def __init__(self, study: Study, scheduler: str | None, workers: int) -> None:
        distributed = _distributed()
        self._cluster: Any = None
        if scheduler is None:
            self._cluster = distributed.LocalCluster(
                n_workers=max(1, workers),
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            address = self._cluster
        else:
            address = scheduler
        try:
            self._client = distributed.Client(address, timeout="30s")
        except OSError as exc:
            self._close_cluster()
            raise SweepError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        try:
            self._client.register_plugin(StudyPlugin(study.text, study.source), name=PLUGIN_NAME)
        except Exception as exc:
            self.close()
            raise SweepError(
                f"the Dask workers could not load the study ({type(exc).__name__}: {exc}); "
                "is harpoon-bench installed on every worker?"
            ) from None
        info = self._client.scheduler_info()
        self.workers = max(1, sum(w.get("nthreads", 1) for w in info["workers"].values()))
        self._executor = self._client.get_executor(pure=False)
        where = "LocalCluster" if scheduler is None else scheduler
        self.description = f"Dask {where}, {len(info['workers'])} workers"

    def submit(self, point: Point) -> cf.Future:
        """Start one point on the cluster."""
        return self._executor.submit(run_indexed, point.index, point.values)

    def _close_cluster(self) -> None:
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def close(self) -> None:
        """Disconnect, and stop the LocalCluster if this engine started it."""
        client = getattr(self, "_client", None)
        if client is not None:
            if self._cluster is None:
                # A shared cluster: workers that join later need not load this study.
                try:
                    client.unregister_worker_plugin(PLUGIN_NAME)
                except Exception:  # the scheduler may be gone already
                    pass
            client.close()
            self._client = None
        self._close_cluster()
