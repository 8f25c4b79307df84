"""The sweep's points on a Dask distributed cluster (an optional extra).

``--scheduler ADDRESS`` connects to a running scheduler; ``--dask`` starts a LocalCluster
of ``--workers`` processes (one thread each: the kernel holds the GIL). A worker plugin
parses the study and loads the compiled kernel once per worker, when the worker joins,
not once per point; each task is then a batch of points by index (sized by the sweep to
about 0.25 s of work: a Dask task costs the client and scheduler milliseconds), under the
study's fingerprint.
Each sweep registers a plugin of its own and a worker keeps every study by fingerprint,
so concurrent sweeps of different studies share a cluster without mixing their points.
The client writes the rows, so the table is the same as a local run's.
"""

from __future__ import annotations

import concurrent.futures as cf
import time
import uuid
from typing import Any

from bench.study import Point, Study
from bench.sweep import EngineError, SweepError, in_flight, init_worker, run_batch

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

    def __init__(self, text: str, source: str, key: str) -> None:
        self.text = text
        self.source = source
        self.key = key

    def setup(self, worker: Any) -> None:
        """Parse the study (kept under its fingerprint) and warm the kernel, once."""
        init_worker(self.text, self.source, self.key)

    def teardown(self, worker: Any) -> None:
        """Nothing to release: the worker keeps the study (another sweep may run it)."""


class DaskEngine:
    """Points as Dask tasks, on a given scheduler or a LocalCluster started here."""

    # A lost worker is Dask's to attribute: it retries a task whose worker died on others
    # and gives up (KilledWorker) only on the task that kept killing them; a lost batch's
    # points run again one a task, to find the one.
    shared_fate = False
    batching = True
    # How often to ask the scheduler how many workers it has (for the in-flight window).
    RECOUNT_S = 0.5
    # How long a LocalCluster's workers may take to start (a cold kernel cache compiles).
    START_S = 600.0

    def __init__(self, study: Study, scheduler: str | None, workers: int) -> None:
        distributed = _distributed()
        self._killed = distributed.KilledWorker
        self.study = study
        self.key = study.fingerprint()
        self._cluster: Any = None
        self._n = max(1, workers)
        if scheduler is None:
            self._cluster = distributed.LocalCluster(
                n_workers=self._n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            )
            address = self._cluster
        else:
            address = scheduler
        try:
            self._client = distributed.Client(address, timeout="30s")
        except (OSError, ValueError, TypeError) as exc:  # unreachable, or no address at all
            self._close_cluster()
            raise SweepError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        # One plugin per sweep: closing this sweep must not unregister another's.
        self._plugin = f"{PLUGIN_NAME}-{self.key}-{uuid.uuid4().hex[:8]}"
        try:
            self._client.register_plugin(
                StudyPlugin(study.text, study.source, self.key), name=self._plugin
            )
        except Exception as exc:  # the workers failed, not the input: exit 3, as mid-sweep
            self.close()
            raise EngineError(
                f"the Dask workers could not load the study ({type(exc).__name__}: {exc}); "
                "is the same harpoon-bench installed on every worker?"
            ) from None
        info = self._client.scheduler_info()
        self.workers = max(1, sum(w.get("nthreads", 1) for w in info["workers"].values()))
        self._counted = time.monotonic()
        self._executor = self._client.get_executor(pure=False)
        where = "LocalCluster" if scheduler is None else scheduler
        self.description = f"Dask {where}, {len(info['workers'])} workers"

    def wait_ready(self) -> None:
        """Return once the LocalCluster's workers are up (each prepared as it joined)."""
        if self._cluster is None:
            return
        try:
            self._client.wait_for_workers(self._n, timeout=self.START_S)
        except TimeoutError:
            have = len(self._client.scheduler_info()["workers"])
            raise EngineError(
                f"the LocalCluster has {have} of {self._n} workers after {self.START_S:.0f} s"
            ) from None

    def window(self) -> int:
        """Tasks to keep in flight, for the workers the scheduler has now."""
        now = time.monotonic()
        if now - self._counted >= self.RECOUNT_S:
            self._counted = now
            try:
                self.workers = max(1, sum(self._client.nthreads().values()))
            except Exception:  # keep the last count; a lost scheduler shows in the points
                pass
        return in_flight(self.workers)

    def submit(self, batch: list[Point]) -> cf.Future:
        """Start a task of these points on the cluster; its result is run_batch's."""
        return self._executor.submit(run_batch, self.key, [(p.index, p.values) for p in batch])

    def lost(self, exc: BaseException | None) -> bool:
        """Whether a task's failure is Dask giving up on it: it killed its workers."""
        return isinstance(exc, self._killed)

    def restart(self) -> None:
        """Nothing to restart: the nannies restart dead workers, prepared as they rejoin."""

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
                    client.unregister_worker_plugin(self._plugin)
                except Exception:  # the scheduler may be gone already
                    pass
            client.close()
            self._client = None
        self._close_cluster()
