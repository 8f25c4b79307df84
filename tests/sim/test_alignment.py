"""Where the prong meets the ring teeth at each engagement: fixed, or drawn per engagement.

On a real rig nothing sets the teeth's angles when the valve fires, so the engaging time
scatters from shot to shot. The Plant's alignment "random" draws the starting angle over
one tooth pitch for every engagement; "fixed" uses ring_phase_rad every time.
"""

from __future__ import annotations

import math

import pytest

from sim import Params, Plant

RPM = math.pi / 30.0


def _shift(plant: Plant, to_gear: int, dspeed_rpm: float) -> float:
    """Release, bring the target dog gear dspeed_rpm below the sleeve, engage; the time
    from firing to lock-up (nan if none within 1 s)."""
    plant.command(motor_torque_nm=0.0, shift_force=-1)
    _to_neutral(plant)
    plant.command(target_gear=to_gear)
    gam = plant.params.powertrain.gear_ratios[to_gear - 1]
    for _ in range(400):
        w_goal = (plant.outputs().sleeve_rad_s / RPM - dspeed_rpm) * gam
        plant.command(motor_speed_rpm=w_goal)
        plant.step(1e-3)
    plant.command(motor_torque_nm=0.0, shift_force=1)
    return _time_to_lock(plant)


def _to_neutral(plant: Plant) -> None:
    while plant.outputs().sleeve_travel_m > 0.0:
        plant.step(1e-3)


def _time_to_lock(plant: Plant) -> float:
    """Step until the plant locks; the time that took (nan if not within 1 s)."""
    t_fire = plant.t_s
    for _ in range(1000):
        if plant.step(1e-3).locked:
            return plant.t_s - t_fire
    return math.nan


def _plant(alignment: str = "fixed", seed: int = 0, params: Params | None = None) -> Plant:
    return Plant(
        params or Params(), gear=1, motor_rpm=1500.0, alignment=alignment, alignment_seed=seed
    )


def test_fixed_alignment_repeats_the_engagement_whatever_the_seed() -> None:
    a = _shift(_plant("fixed", seed=1), 2, 10.0)
    b = _shift(_plant("fixed", seed=2), 2, 10.0)
    assert math.isfinite(a)
    assert a == b
    assert _plant().alignments == []


def test_random_alignment_draws_one_angle_per_engagement_over_a_pitch() -> None:
    plant = _plant("random", seed=3)
    _shift(plant, 2, 10.0)
    _shift(plant, 1, 10.0)
    pitch = Params().synchronizer.pitch_rad
    assert [g for _, g, _ in plant.alignments] == [2, 1]
    angles = [a for _, _, a in plant.alignments]
    assert all(-0.5 * pitch <= a < 0.5 * pitch for a in angles)
    assert angles[0] != angles[1]
    drawn = [e for e in plant.events() if e.kind == "alignment"]
    assert [e.t_s for e in drawn] == [t for t, _, _ in plant.alignments]
    assert "gear 2" in drawn[0].value
    # The same seed draws the same angles.
    again = _plant("random", seed=3)
    _shift(again, 2, 10.0)
    assert again.alignments[0] == plant.alignments[0]


def test_a_drawn_angle_engages_as_that_ring_phase_would() -> None:
    plant = _plant("random", seed=11)
    t_random = _shift(plant, 2, 10.0)
    angle = plant.alignments[0][2]
    sy = Params().synchronizer
    phases = list(sy.ring_phase_rad)
    phases[1] = angle
    fixed = _plant(params=Params().replace(synchronizer={"ring_phase_rad": phases}))
    assert _shift(fixed, 2, 10.0) == pytest.approx(t_random, abs=1e-9)


def test_random_alignment_scatters_the_engaging_time() -> None:
    times = [_shift(_plant("random", seed=s), 2, 10.0) for s in range(6)]
    assert all(math.isfinite(t) for t in times)
    # At 10 rpm one tooth pitch of relative rotation takes 0.75 s: where the prong starts
    # decides how long it waits for a groove.
    assert max(times) - min(times) > 0.1


def _fire_on_rig(plant: Plant, dspeed_rpm: float) -> float:
    """Release, run the drive dspeed_rpm below the coasting output side, fire: the time
    from firing to lock-up (nan if none within 1 s)."""
    plant.command(shift_force=-1)
    _to_neutral(plant)
    for _ in range(300):
        plant.command(motor_speed_rpm=plant.outputs().sleeve_rad_s / RPM - dspeed_rpm)
        plant.step(1e-3)
    plant.command(shift_force=1)
    return _time_to_lock(plant)


def _rig_plant(alignment: str = "fixed", seed: int = 0, params: Params | None = None) -> Plant:
    return Plant(params or Params(), gear=1, motor_rpm=500.0, topology="rig",
                 synchronizer="unilateral", alignment=alignment, alignment_seed=seed)  # fmt: skip


def test_unilateral_draws_from_the_ring_tooths_leading_flank() -> None:
    plant = _rig_plant("random", seed=5)
    t_random = _fire_on_rig(plant, 35.0)
    ((_, gear, angle),) = plant.alignments
    assert gear == 1
    assert 0.0 <= angle < Params().synchronizer.pitch_rad
    # The drawn angle is the unilateral ring_phase_rad convention: the same engagement.
    fixed = _rig_plant(params=Params().replace(unilateral={"ring_phase_rad": angle}))
    assert math.isfinite(t_random)
    assert _fire_on_rig(fixed, 35.0) == pytest.approx(t_random, abs=1e-9)


def test_an_unknown_alignment_is_refused() -> None:
    with pytest.raises(ValueError, match="alignment = 'sometimes': must be 'fixed'"):
        Plant(Params(), alignment="sometimes")
