"""Shared test settings."""

from __future__ import annotations

import threading
from collections.abc import Iterator

import pytest
from hypothesis import settings

# The first call of a numba kernel compiles (or loads) it; no per-example deadline.
settings.register_profile("project", deadline=None)
settings.load_profile("project")


@pytest.fixture(autouse=True)
def _no_exit_timer_left() -> Iterator[None]:
    """bench.main.main() ends the process 30 s after its command (bench.main.EXIT_GRACE_S):
    a test that ran it in-process would have the test run cut off, maybe with exit 0."""
    yield
    left = [t for t in threading.enumerate() if t.name == "harpoon-bench exit grace"]
    assert not left, "bench.main.main() ran in the test process: run it in a subprocess"
