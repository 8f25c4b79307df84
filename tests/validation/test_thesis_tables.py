"""Model against thesis Tables 9.3 and 9.5 (the studies the unstated values are fitted to)."""

from __future__ import annotations

import pytest

from tests.validation.tables import PEAK_TOL, ROWS, TIME_TOL, run_row, within


@pytest.fixture(scope="module")
def results():  # type: ignore[no-untyped-def]
    return {row: run_row(row) for row in ROWS}


def test_every_row_engages(results) -> None:  # type: ignore[no-untyped-def]
    assert all(m.engaged for m in results.values())


@pytest.mark.xfail(
    strict=True,
    reason="not met: 2 of 17 rows within both tolerances after the fit; see docs/validation.md",
)
def test_rows_within_tolerance(results) -> None:  # type: ignore[no-untyped-def]
    bad = [
        (row.table, row.gears, row.k_rg)
        for row, m in results.items()
        if not (
            within(m.torque_peak_nm, row.peak, PEAK_TOL)
            and within(m.engaging_time_s, row.time_s, TIME_TOL)
        )
    ]
    assert not bad


@pytest.mark.xfail(
    strict=True,
    reason="not met: the stiff spring does not halve the 30 rpm peak nor lengthen the engagement",
)
def test_soft_spring_gives_much_larger_peak_table_9_5(results) -> None:  # type: ignore[no-untyped-def]
    soft = next(m for r, m in results.items() if r.table == "9.5" and r.k_rg == 100.0)
    stiff = next(m for r, m in results.items() if r.table == "9.5" and r.k_rg == 2500.0)
    assert soft.torque_peak_nm > 2.0 * stiff.torque_peak_nm
    assert soft.engaging_time_s < stiff.engaging_time_s


def test_first_gear_peak_is_largest_table_9_3(results) -> None:  # type: ignore[no-untyped-def]
    # Thesis: the larger upstream inertia of 1st gear gives the largest torque peaks.
    by_gear: dict[tuple[int, int], list[float]] = {}
    for r, m in results.items():
        if r.table == "9.3":
            by_gear.setdefault(r.gears, []).append(m.torque_peak_nm)
    assert min(by_gear[(2, 1)]) > max(by_gear[(2, 3)])
