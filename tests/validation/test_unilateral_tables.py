"""Model against thesis Tables 6.1 and 6.2 (unilateral Harpoon shift, ch. 6.3-6.4).

Rows and orderings the model does not meet are strict xfails: they fail the suite if they
start to pass, so this list stays true. docs/validation.md shows every number.
"""

from __future__ import annotations

import math

import pytest

from tests.validation import unilateral as uni
from tests.validation.unilateral import (
    ORDERINGS,
    ROWS,
    model_value,
    model_values,
    run_path,
    thesis_values,
    tolerance,
)

# The thesis's optimized springs cut the engagement peak and jerk 3-9x; the model's
# engagement is a collision over ~1 ms either way (docs/validation.md, "Unilateral").
NOT_MET = {
    *[
        f"Table 6.2: {a}->{b} {m} >= 10 % lower with the optimized springs"
        for a, b in ((1, 2), (2, 3), (3, 2), (2, 1))
        for m in ("torque peak", "max jerk")
    ],
    *[
        f"Table 6.1: engaging into gear {g} takes >= 5 ms longer with the optimized spring"
        for g in (2, 3)
    ],
    "Table 6.1: non-optimized engaging time falls from 1st to 2nd to 3rd gear",
    "ch. 6.3 (Fig. 6.3): the 2->1 torque peak with 1000 Nm/rad is >= 10 % above that with"
    " 10000 (thesis 105.5 against about 40 Nm)",
}


@pytest.mark.parametrize("springs", ["non-optimized", "optimized"])
def test_every_shift_of_the_path_engages(springs: str) -> None:
    shifts = run_path(springs)
    assert len(shifts) == 4
    assert all(s.engaged for s in shifts), [s.failure for s in shifts]
    # The sleeve is faster than the dog gear when it leaves neutral: the unilateral rule.
    assert all(0.0 < s.dspeed_rpm <= 31.0 for s in shifts)


def _rows_within() -> list[tuple[str, tuple[int, int], str, str]]:
    out = []
    for row in ROWS:
        tol = tolerance(row)
        if tol is None:
            continue
        m = model_value(row)
        if not (math.isfinite(m) and abs(m - row.thesis) <= tol * abs(row.thesis)):
            out.append((row.table, row.shift, row.springs, row.metric))
    return out


@pytest.mark.xfail(
    strict=True, reason="not met: the optimized-spring rows are far off; see docs/validation.md"
)
def test_rows_within_tolerance() -> None:
    assert not _rows_within()


@pytest.mark.parametrize(
    "ordering",
    [
        pytest.param(o, marks=pytest.mark.xfail(strict=True, reason="not met by the model"))
        if o.name in NOT_MET
        else o
        for o in ORDERINGS
    ],
    ids=[o.name for o in ORDERINGS],
)
def test_thesis_ordering(ordering) -> None:  # type: ignore[no-untyped-def]
    assert ordering.on(model_values)


@pytest.mark.parametrize("ordering", [o for o in ORDERINGS if o.from_tables], ids=lambda o: o.name)
def test_every_ordering_holds_on_the_thesis_numbers(ordering) -> None:  # type: ignore[no-untyped-def]
    # The criterion (with its margin) is one Tables 6.1 and 6.2 themselves meet.
    assert ordering.on(thesis_values)


def test_orderings_not_met_are_orderings() -> None:
    assert NOT_MET <= {o.name for o in ORDERINGS}


def test_a_statement_of_the_text_is_not_checked_on_table_numbers() -> None:
    text_only = next(o for o in ORDERINGS if not o.from_tables)
    with pytest.raises(ValueError, match="states no table numbers"):
        text_only.on(thesis_values)


def test_row_list_is_the_thesis_tables() -> None:
    assert sum(r.table == "6.1" for r in ROWS) == 12
    assert sum(r.table == "6.2" for r in ROWS) == 16


def test_every_starting_angle_engages_with_either_spring_set() -> None:
    for springs in uni.SPRINGS:
        spans = uni.alignment_spans(springs)
        assert set(spans) == {(1, 2), (2, 3), (3, 2), (2, 1)}
        for shift, span in spans.items():
            assert span.engaged == span.steps, (springs, shift)


@pytest.mark.xfail(
    strict=True,
    reason="not met: at 30 rpm the longest unilateral engagement is ~0.30 s (one pitch and "
    "the travel); Table 6.1's are 0.27-0.41 s",
)
def test_every_table_6_1_time_is_one_some_alignment_gives() -> None:
    missed = []
    for springs in uni.SPRINGS:
        for shift, span in uni.alignment_spans(springs).items():
            t, _ = uni.thesis_time_and_peak(shift, springs)
            if t == t and not span.holds_time(t):
                missed.append((springs, shift))
    assert not missed
