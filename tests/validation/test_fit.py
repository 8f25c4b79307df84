"""The documented fit reproduces: the per-gear prong alignments in force are the scan's best.

Slow (about 70 s here): run with ``pytest -m slow``.
"""

from __future__ import annotations

import pytest

from sim import Params
from tests.validation.fit_unstated import scan_phases


@pytest.mark.slow
def test_alignment_in_force_is_the_scans_best() -> None:
    in_force = Params().synchronizer.ring_phase_rad
    assert scan_phases() == pytest.approx(list(in_force), abs=1e-4)
