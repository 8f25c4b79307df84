"""Shared test settings."""

from __future__ import annotations

from hypothesis import settings

# The first call of a numba kernel compiles (or loads) it; no per-example deadline.
settings.register_profile("project", deadline=None)
settings.load_profile("project")
