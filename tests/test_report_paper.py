"""The paper's numbers: which definition reproduces its headline percentages, that the marking
rule reproduces its bold cells, and headline() on synthetic results against a hand computation."""

import math

import numpy as np
import pytest

from cnmhe.report import (
    MAX_APE_CASES,
    PAPER_HEADLINE,
    PAPER_MAX_APE_MEAN,
    TABLE1,
    TABLE1_BOLD,
    TABLE1_COLUMNS,
    EvalResults,
    FlightRow,
    best_marks,
    headline,
    paper_headline,
    reduction,
)


def test_rmse_percentages_are_the_reduction_of_the_mean_over_the_nine_cells():
    base, one, three = (np.asarray(TABLE1[r]) for r in ("base", "one", "contextual"))
    of_means = (100 * (base.mean() - three.mean()) / base.mean(),
                100 * (one.mean() - three.mean()) / one.mean())
    assert round(of_means[0], 1) == PAPER_HEADLINE["rmse_vs_base"] == 14.9
    assert round(of_means[1], 1) == PAPER_HEADLINE["rmse_vs_one"] == 4.9
    # The other plausible definitions do not give the printed numbers.
    per_cell = (100 * np.mean((base - three) / base), 100 * np.mean((one - three) / one))
    assert round(per_cell[0], 1) != 14.9 and round(per_cell[1], 1) != 4.9
    relative_to_three = 100 * (base.mean() - three.mean()) / three.mean()
    assert round(relative_to_three, 1) != 14.9


def test_max_ape_percentages_come_from_the_six_case_averages():
    a = PAPER_MAX_APE_MEAN
    assert round(100 * (a["base"] - a["contextual"]) / a["base"], 1) == 24.2
    assert round(100 * (a["one"] - a["contextual"]) / a["one"], 1) == 20.3
    # relative to the ThreeContext value it would be 31.9 %, not the printed 24.2 %
    assert round(100 * (a["base"] - a["contextual"]) / a["contextual"], 1) != 24.2


def test_paper_headline_reproduces_every_printed_percentage():
    h = paper_headline()
    assert {k: round(v, 1) for k, v in h.percentages().items()} == PAPER_HEADLINE
    assert (h.rmse_cells, h.max_cells) == (9, 6)


def test_best_marks_reproduce_the_bold_cells_of_table1():
    marks = best_marks(TABLE1, reference=("full",))
    assert {r: tuple(int(b) for b in m) for r, m in marks.items()} == TABLE1_BOLD


def test_best_marks_ties_nan_and_reference_rows():
    marks = best_marks({"a": [0.2, math.nan, 0.3, 0.5], "b": [0.2, 0.4, 0.1, math.nan],
                        "ref": [0.3, 0.1, 0.1, 0.4]}, reference=("ref",))
    assert marks["a"] == (True, False, False, True)
    assert marks["b"] == (True, True, True, False)
    assert marks["ref"] == (False, True, True, True)  # at or below the best contender
    only_ref = best_marks({"ref": [0.3, math.nan]}, reference=("ref",))
    assert only_ref["ref"] == (True, False)
    with pytest.raises(ValueError, match="different lengths"):
        best_marks({"a": [1.0], "b": [1.0, 2.0]})


def test_reduction_is_relative_to_the_first_value():
    assert reduction(0.62, 0.47) == pytest.approx(100 * 0.15 / 0.62)
    assert math.isnan(reduction(0.0, 0.1)) and math.isnan(reduction(math.nan, 0.1))


def synthetic(values: dict, max_values: dict, crashed_cell=None) -> EvalResults:
    """One seed per cell; hover as corner 0 only. values: method -> 9 RMSE cell values."""
    rows = []
    for m in values:
        for j, (e, t) in enumerate(TABLE1_COLUMNS):
            mx = max_values[m][MAX_APE_CASES.index((e, t))] if (e, t) in MAX_APE_CASES else 1.0
            crashed = crashed_cell == (m, e, t)
            rows.append(FlightRow(m, e, t, 0, 0, None if crashed else values[m][j],
                                  None if crashed else mx, crashed))
    return EvalResults(rows, tuple(values), seeds=(0,))


@pytest.fixture(scope="module")
def hand():
    values = {"base": [0.4] * 9, "one": [0.3] * 8 + [0.48], "k": [0.3] * 9}
    max_values = {"base": [0.8] * 6, "one": [0.6] * 6, "k": [0.5] * 6}
    return values, max_values


def test_headline_on_synthetic_results_equals_the_hand_computation(hand):
    h = headline(synthetic(*hand))
    assert h.rmse_means == pytest.approx({"base": 0.4, "one": 0.32, "contextual": 0.3})
    assert h.rmse_vs_base == pytest.approx(25.0)
    assert h.rmse_vs_one == pytest.approx(6.25)  # a mean of per-cell ratios would give 4.17 %
    assert h.max_vs_base == pytest.approx(37.5)
    assert h.max_vs_one == pytest.approx(100 / 6)
    assert (h.rmse_cells, h.max_cells, h.notes) == (9, 6, ())


def test_headline_drops_a_fully_crashed_cell_for_every_method(hand):
    h = headline(synthetic(*hand, crashed_cell=("k", 3, "figure8")))
    assert (h.rmse_cells, h.max_cells) == (8, 5)
    assert h.rmse_means["one"] == pytest.approx(0.3)  # the 0.48 cell left with k's crash
    assert h.rmse_vs_one == pytest.approx(0.0)
    assert any("env3 figure8" in n for n in h.notes)


def test_headline_roles_and_missing_methods(hand):
    values, max_values = hand
    res = synthetic({"base": values["base"], "mine": values["k"]},
                    {"base": max_values["base"], "mine": max_values["k"]})
    h = headline(res, roles={"contextual": "mine"})
    assert h.rmse_vs_base == pytest.approx(25.0)
    assert math.isnan(h.rmse_vs_one) and any("'one'" in n for n in h.notes)
    with pytest.raises(ValueError, match="roles \\['oracle'\\]"):
        headline(res, roles={"oracle": "mine"})
