"""Test-only hooks that sweep worker processes import: log what they do, die on one point.

The pool's workers run ``pool_initializer`` (LocalEngine.initializer, set by a test) and
read their orders from the environment; Dask workers call ``install`` from a worker
plugin (tests/bench/test_sweep_dask.py). Both wrap bench.sweep's functions in the worker
process only.
"""

from __future__ import annotations

import os
from typing import Any

import bench.sweep as sweep

LOG_ENV = "HARPOON_TEST_SWEEP_LOG"  # append "<what> <pid> [<point>]" lines here
CRASH_ENV = "HARPOON_TEST_SWEEP_CRASH"  # the point index whose worker dies
CRASH_EXIT = 70

_ORIGINAL = (sweep.warm_kernel, sweep.run_point)


def _log(*what: object) -> None:
    path = os.environ.get(LOG_ENV)
    if path:
        with open(path, "a", encoding="utf-8") as f:
            f.write(" ".join(str(w) for w in (what[0], os.getpid(), *what[1:])) + "\n")


def install(crash_index: int | None, key: str | None = None) -> None:
    """Log each kernel warm-up and point; os._exit on point ``crash_index`` (of study key)."""
    warm, run = _ORIGINAL

    def logged_warm() -> None:
        _log("warm")
        warm()

    def run_or_die(study: Any, point: Any) -> Any:
        if point.index == crash_index and key in (None, study.fingerprint()):
            os._exit(CRASH_EXIT)  # as a segfault would: no exception, no cleanup
        _log("point", point.index)
        return run(study, point)

    sweep.warm_kernel = logged_warm
    sweep.run_point = run_or_die


def uninstall() -> None:
    """Put bench.sweep's own functions back."""
    sweep.warm_kernel, sweep.run_point = _ORIGINAL


def pool_initializer(text: str, source: str) -> None:
    """LocalEngine's initializer under test: the hooks (from the environment), then init."""
    _log("init")
    crash = os.environ.get(CRASH_ENV)
    install(int(crash) if crash else None)
    sweep.init_worker(text, source)


def read_log(path: str | os.PathLike) -> list[list[str]]:
    """The log's lines, split: [what, pid, ...]."""
    with open(path, encoding="utf-8") as f:
        return [line.split() for line in f]
