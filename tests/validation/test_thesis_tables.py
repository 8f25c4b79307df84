"""Model against thesis Tables 9.3 and 9.5 (the studies the unstated values are fitted to).

Rows and orderings the model does not meet yet are strict xfails: they fail the suite if
they start to pass, so this list stays true. docs/validation.md shows every number.
"""

from __future__ import annotations

import pytest

from tests.validation.tables import (
    ALIGNMENT_STEPS,
    ORDERINGS,
    PEAK_TOL,
    ROWS,
    alignment_span,
    row_within,
    run_all,
    thesis_results,
)

# Orderings the fitted model breaks (see docs/validation.md, "Orderings"): the engaging
# times hardly depend on k_rg (it acts on the last 30 ms only, docs/model.md); the jerk
# does not fall at 2500 Nm/rad, its spread over the springs is as small in 2nd gear as in
# 1st, and it triples at 30 rpm.
NOT_MET: set[str] = {
    "Table 9.5: the 100 Nm/rad spring engages sooner than 2500",
    "Table 9.3: the 2nd-gear engaging time grows from 2500 to 3500 Nm/rad",
    "ch. 9.5.3: the 2nd-gear engaging time 'significantly extends' from 1500 to 3500 Nm/rad"
    " (by 10 % or more; thesis 2.2x)",
    "Table 9.3: the 3rd-gear engaging time grows from 1500 to 3500 Nm/rad",
    "ch. 9.5.3: 2500 Nm/rad gives the least jerk in 2nd gear",
    "ch. 9.5.3: the 1st-gear jerks are 'almost the same' over the springs, unlike the other"
    " gears' (their spread, max/min - 1, below the margin times the 2nd's and the 3rd's;"
    " thesis 0.16 against 0.66 and 0.35)",
    "ch. 9.5.4: the 1st-gear jerk with 2500 Nm/rad differs little between 30 and 10 rpm"
    " (the larger below 1.5x the smaller; thesis 2.13 against 1.73)",
}


@pytest.fixture(scope="module")
def results():  # type: ignore[no-untyped-def]
    return run_all()


def test_every_row_engages(results) -> None:  # type: ignore[no-untyped-def]
    assert all(m.engaged for m in results.values())


@pytest.mark.xfail(
    strict=True,
    reason="not met: few rows within both tolerances after the fit; see docs/validation.md",
)
def test_rows_within_tolerance(results) -> None:  # type: ignore[no-untyped-def]
    bad = [(row.table, row.gears, row.k_rg) for row, m in results.items() if not row_within(row, m)]
    assert not bad


@pytest.mark.parametrize(
    "ordering",
    [
        pytest.param(o, marks=pytest.mark.xfail(strict=True, reason="not met by the fitted model"))
        if o.name in NOT_MET
        else o
        for o in ORDERINGS
    ],
    ids=[o.name for o in ORDERINGS],
)
def test_thesis_ordering(results, ordering) -> None:  # type: ignore[no-untyped-def]
    assert ordering.holds(results)


@pytest.mark.parametrize("ordering", ORDERINGS, ids=[o.name for o in ORDERINGS])
def test_every_ordering_holds_on_the_thesis_numbers(ordering) -> None:  # type: ignore[no-untyped-def]
    # The criterion (with its margin) is one the thesis's own tables meet.
    assert ordering.holds(thesis_results())


def test_orderings_not_met_are_orderings() -> None:
    assert NOT_MET <= {o.name for o in ORDERINGS}


def test_row_list_is_the_thesis_tables() -> None:
    assert len(ROWS) == 17
    assert sum(r.table == "9.3" for r in ROWS) == 15


def test_every_thesis_engaging_time_is_one_some_alignment_gives() -> None:
    # The thesis does not state where the prong starts; over one pitch of starting angles
    # every row engages, and the thesis's time lies between the model's shortest and
    # longest.
    for row in ROWS:
        span = alignment_span(row)
        assert span.engaged == ALIGNMENT_STEPS, (row.table, row.gears, row.k_rg)
        assert span.holds_time(row.time_s), (row.table, row.gears, row.k_rg, span)


@pytest.mark.xfail(
    strict=True,
    reason="not met: Table 9.5's 2500 Nm/rad peak (24 Nm) is 65-74 Nm at every alignment",
)
def test_every_thesis_torque_peak_is_within_tolerance_at_some_alignment() -> None:
    missed = [
        (row.table, row.gears, row.k_rg)
        for row in ROWS
        if not alignment_span(row).peak_reachable(row.peak, PEAK_TOL)
    ]
    assert not missed


def test_rows_meet_both_tolerances_at_some_alignment_but_the_two_known() -> None:
    # Table 9.5's 2500 Nm/rad peak is out of reach at every angle (65-74 Nm against 24).
    # Table 9.3's 2->1 at 3000 sits on the edge: its peak is 17.51-17.58 Nm at most angles
    # against the band's 17.57, so it may go either way; every other row must meet both
    # tolerances at some angle (docs/validation.md).
    missed = {
        (r.table, r.gears, r.k_rg)
        for r in ROWS
        if not alignment_span(r).angles_within(r.peak, r.time_s)
    }
    assert ("9.5", (2, 1), 2500.0) in missed
    assert missed <= {("9.5", (2, 1), 2500.0), ("9.3", (2, 1), 3000.0)}
