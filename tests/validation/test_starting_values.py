"""The finding behind the fit: model-notes' starting geometry never engages.

With k_rg = 2500 Nm/rad, the kinetic energy of a 10 rpm speed difference deflects the
torque springs by a few mrad, far less than a 1.5 mm chamfer needs (docs/model.md).
"""

from __future__ import annotations

import pytest

from sim import Params, Scenario, simulate

STARTING = {
    "chamfer_axial_m": 1.5e-3,
    "precompression_rad": 0.05,
    "ring_tooth_rad": 0.25,
    "tip_offset_rad": 0.005,
    "preload_ramp_rad": 0.01,
    "ring_gap_rad": 0.015,
}


@pytest.mark.parametrize("gears", [(2, 1), (1, 2), (2, 3)])
def test_model_notes_starting_geometry_stays_on_the_dog_tooth(gears: tuple[int, int]) -> None:
    params = Params().replace(synchronizer=STARTING)
    r = simulate(
        Scenario(gears=gears, motor_rpm=1500.0, restore=False, params=params, max_duration_s=3.0)
    )
    assert not r.shifts[0].engaged
    assert r.stage_sequence()[-1] == 4  # the prong never gets past the dog-gear tooth
