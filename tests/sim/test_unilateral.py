"""Unilateral Harpoon shift (ch. 3, 4.3): phases 1-7, failure modes, the two variants."""

from __future__ import annotations

import numpy as np
import pytest

from sim import Params, Scenario, simulate
from tests.validation import unilateral as uni


def _rig(synchronizer: str, direction: str, dspeed: float = 35.0, k_rg: float | None = None):
    prm = Params().replace(control={"dspeed_rpm": dspeed})
    if k_rg is not None:
        prm = prm.replace(rig={"k_rg": k_rg})
    return simulate(
        Scenario(
            topology="rig",
            synchronizer=synchronizer,
            direction=direction,
            motor_rpm=500.0,
            params=prm,
        )
    )


def test_unilateral_goes_through_phases_1_to_7_in_order() -> None:
    res = _rig("unilateral", "sleeve-faster")
    assert res.shifts[0].engaged
    assert res.stage_sequence()[-8:] == [0, 1, 2, 3, 4, 5, 6, 7]


def test_phase_1_goes_straight_to_phase_3_when_the_prong_clears_the_ring_tooth() -> None:
    # ch. 4.3: "the prongs can directly touch ... the dog gear flat head face instead of the
    # guide ring front face, which means the actuation enters phase ... 3". At 0.4 rad from
    # the ring tooth's leading flank (tooth 0.25 rad wide) the prong misses the ring.
    prm = Params().replace(unilateral={"ring_phase_rad": 0.4}, control={"dspeed_rpm": 35.0})
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", motor_rpm=500.0, params=prm))
    s = res.shifts[0]
    assert s.engaged, s.failure
    after = [int(e.value) for e in res.events if e.kind == "stage" and e.t_s >= s.engage_start_s]
    assert after == [1, 3, 4, 5, 6, 7]
    # The sleeve first stops at the dog-gear face (10 mm), never at the ring face (5 mm).
    m = (res.t >= s.engage_start_s) & (res["stage"] == 3)
    assert np.all(np.abs(res["x_sleeve"][m] - 10e-3) < 1e-6)


def test_unilateral_refuses_when_the_sleeve_is_slower() -> None:
    res = _rig("unilateral", "sleeve-slower")
    s = res.shifts[0]
    assert not s.engaged
    assert s.dspeed_rpm < 0.0
    assert "slower than the dog gear" in s.failure
    assert not any(e.kind == "lock" for e in res.events)
    assert 7 not in res.stage_sequence()
    # It never reaches the groove either: the prong stays out of phases 5 and 6.
    assert not {5, 6} & set(res.stage_sequence())


def test_unilateral_refuses_a_speed_difference_too_small_for_the_spring() -> None:
    res = _rig("unilateral", "sleeve-faster", dspeed=3.0, k_rg=20000.0)
    s = res.shifts[0]
    assert not s.engaged
    assert s.dspeed_rpm > 0.0
    assert "too small" in s.failure and "never reached the dog-gear chamfer" in s.failure
    assert 4 in res.stage_sequence() and 5 not in res.stage_sequence()


@pytest.mark.parametrize(
    ("extra", "says"),
    [
        # Cut short with most of the difference left: the time ran out, not the difference.
        ({"engage_timeout_s": 0.1}, "not locked up within 0.10 s: phase 3 at the end"),
        # The valve slower than the time allowed: the sleeve never moved.
        ({"valve_delay_s": 0.5, "engage_timeout_s": 0.3}, "did not leave neutral within 0.30 s"),
    ],
)
def test_an_engagement_cut_short_says_the_time_ran_out(extra: dict, says: str) -> None:  # type: ignore[type-arg]
    prm = Params().replace(control={"dspeed_rpm": 35.0})
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", direction="sleeve-faster",
                            motor_rpm=500.0, params=prm, **extra))  # fmt: skip
    s = res.shifts[0]
    assert not s.engaged
    assert says in s.failure, s.failure
    assert "too small" not in s.failure


@pytest.mark.parametrize("direction", ["sleeve-faster", "sleeve-slower"])
def test_bilateral_engages_in_both_directions(direction: str) -> None:
    res = _rig("bilateral", direction)
    s = res.shifts[0]
    assert s.engaged, s.failure
    assert (s.dspeed_rpm > 0.0) == (direction == "sleeve-faster")
    assert res.stage_sequence()[-7:] == [0, 1, 2, 3, 4, 5, 6]


@pytest.mark.parametrize("gears", [(1, 2), (2, 1), (3, 2)])
def test_vehicle_shift_synchronises_the_dog_gear_below_the_sleeve(gears) -> None:  # type: ignore[no-untyped-def]
    prm = Params().replace(control={"dspeed_rpm": 30.0})
    res = simulate(Scenario(gears=gears, motor_rpm=1500.0, synchronizer="unilateral", params=prm))
    s = res.shifts[0]
    assert s.engaged, s.failure
    # Upshifts come down through zero, downshifts up from below: both end sleeve-faster.
    assert 27.0 <= s.dspeed_rpm <= 31.0
    assert res.stage_sequence()[-1] == 7


def test_multi_shift_path_of_figs_6_4_to_6_8() -> None:
    prm = Params().replace(unilateral={"k_rg": [1000.0] * 3}, control={"dspeed_rpm": 30.0})
    res = simulate(
        Scenario(gears=(1, 2, 3, 2, 1), motor_rpm=1500.0, synchronizer="unilateral", params=prm)
    )
    assert [(s.from_gear, s.to_gear) for s in res.shifts] == [(1, 2), (2, 3), (3, 2), (2, 1)]
    assert all(s.engaged for s in res.shifts)
    locks = [e.value for e in res.events if e.kind == "lock"]
    assert locks == ["gear 2", "gear 3", "gear 2", "gear 1"]


@pytest.mark.parametrize("springs", sorted(uni.SPRINGS))
def test_the_sleeve_stops_at_the_dog_face_not_at_the_ring_face(springs: str) -> None:
    # Fig. 6.8: "in all the cases ... the sleeve does not stop at the position of 5 mm but
    # only stops at 10 mm": it slips over the ring chamfer (phase 2) and waits on the dog
    # gear's head face (phase 3) in every engagement of the multi-shift.
    res = simulate(
        Scenario(
            gears=uni.PATH,
            motor_rpm=uni.MOTOR_RPM,
            synchronizer="unilateral",
            params=uni.params(springs),
        )
    )
    t, x = res.channels["t"], np.abs(res.channels["x_sleeve"])
    dt = float(t[1] - t[0])
    assert len(res.shifts) == 4
    for s in res.shifts:
        m = (t >= s.engage_start_s) & (t <= s.lock_s)
        at_ring = np.count_nonzero(np.abs(x[m] - 5e-3) < 1e-4) * dt
        at_dog = np.count_nonzero(np.abs(x[m] - 10e-3) < 1e-4) * dt
        assert at_ring < 0.005, (s.from_gear, s.to_gear, at_ring)  # passing through
        assert at_dog > 0.05, (s.from_gear, s.to_gear, at_dog)  # waiting on the head


def test_a_prong_pushed_back_off_the_dog_chamfer_is_a_speed_difference_too_small() -> None:
    # With stiffer flank contacts (k_sr, k_sg 3e6) the 30 rpm 2->1 engagement of the
    # Table 6.1 study brings the prong onto the dog-gear chamfer (phase 5) against a 16000
    # Nm/rad ring, and the springs push it back before the groove opens.
    base = Params().replace(synchronizer={"k_sr": 3e6, "k_sg": 3e6})
    p = uni.params("optimized", base).replace(unilateral={"k_rg": [16000.0, 4000.0, 2500.0]})
    res = simulate(
        Scenario(gears=(2, 1), motor_rpm=uni.MOTOR_RPM, synchronizer="unilateral", params=p)
    )
    s = res.shifts[0]
    assert not s.engaged
    assert "too small" in s.failure and "pushed it back" in s.failure
    assert 5 in res.stage_sequence() and 6 not in res.stage_sequence()


def test_a_speed_difference_that_dies_away_before_the_ring_flank_says_so() -> None:
    # On the rig at 10 rpm with the light brake, a prong that starts far from the ring's
    # flank slides on the dog gear's face while drag closes the difference: it never
    # pushes the ring (phase 4).
    prm = Params().replace(control={"dspeed_rpm": 10.0}, unilateral={"ring_phase_rad": 0.278})
    res = simulate(Scenario(topology="rig", synchronizer="unilateral", motor_rpm=500.0,
                            params=prm.replace(rig={"brake_field_current_a": 0.05})))  # fmt: skip
    s = res.shifts[0]
    assert not s.engaged
    assert "died away before the prong reached the guide ring's flank" in s.failure
    assert 4 not in res.stage_sequence()
