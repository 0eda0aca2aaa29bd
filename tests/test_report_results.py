"""The results schema (validation, JSON round trip) and the per-cell statistics: means and
log-scale t intervals against hand-computed values, hover corner averaging, crash handling."""

import json
import math

import pytest

from cnmhe.report import (
    TABLE1_COLUMNS,
    CellStats,
    EvalResults,
    FlightRow,
    aggregate,
    crash_counts,
    mean_interval,
    mean_over_cells,
)

# Two-sided 95 % Student-t quantiles t_{0.975, dof}, from printed tables (not from scipy).
T975 = {2: 4.302653, 3: 3.182446, 4: 2.776445}


def row(method="base", env=1, trajectory="square", corner=0, seed=0, value=0.2,
        crashed=False, force=None, record=None):
    return FlightRow(method, env, trajectory, corner, seed, None if crashed else value,
                     None if crashed else 2 * value, crashed, force, record)


@pytest.fixture(scope="module")
def results():
    rows = [row(seed=s, value=v) for s, v in enumerate((0.1, 0.2, 0.3))]  # env 1 square
    hover = {0: (0.1, 0.2, 0.3, 0.4), 1: (0.2, 0.2, 0.2, 0.2), 2: (0.3, 0.3, 0.3, 0.3)}
    rows += [row(trajectory="hover", corner=c, seed=s, value=v)
             for s, vs in hover.items() for c, v in enumerate(vs)]
    # env 1 figure-8: seed 3 crashed
    for s, v in enumerate((0.20, 0.22, 0.24, None, 0.26)):
        rows.append(row(trajectory="figure8", seed=s, value=v, crashed=v is None))
    # env 2 hover: seed 1 has one crashed corner, so seed 1 leaves the mean
    for s in range(3):
        for c in range(4):
            rows.append(row(env=2, trajectory="hover", corner=c, seed=s, value=0.1 * (s + 1),
                            crashed=(s == 1 and c == 2)))
    rows.append(row("one", env=3, trajectory="square", seed=0, value=0.5, force=0.07))
    return EvalResults(rows, ("base", "one"), {"dt": 0.02}, (0, 1, 2, 3, 4), "synthetic")


def cox(values, t):
    """The interval of cnmhe._intervals written out: exp(ybar + s^2/2 -+ t sqrt(s^2/n +
    s^4/(2(n-1)))), y = log x, with the printed quantile t."""
    y = [math.log(v) for v in values]
    n = len(y)
    ybar = sum(y) / n
    s2 = sum((v - ybar) ** 2 for v in y) / (n - 1)
    half = t * math.sqrt(s2 / n + s2**2 / (2 * (n - 1)))
    return math.exp(ybar + s2 / 2 - half), math.exp(ybar + s2 / 2 + half)


def test_cell_interval_matches_the_hand_computation():
    m, lo, hi = mean_interval([0.1, 0.2, 0.3])
    assert m == pytest.approx(0.2)
    assert (lo, hi) == pytest.approx(cox([0.1, 0.2, 0.3], T975[2]), rel=1e-6)
    m, lo, hi = mean_interval([1.0, 2.0, 4.0, 5.0, 3.0])
    assert m == pytest.approx(3.0)
    assert (lo, hi) == pytest.approx(cox([1.0, 2.0, 4.0, 5.0, 3.0], T975[4]), rel=1e-6)
    assert all(math.isnan(x) for x in mean_interval([]))
    m, lo, hi = mean_interval([0.4])
    assert m == 0.4 and math.isnan(lo) and math.isnan(hi)
    with pytest.raises(ValueError, match="confidence"):
        mean_interval([1.0, 2.0], confidence=1.5)


def test_square_cell_is_the_mean_over_seeds(results):
    c = aggregate(results)[("base", 1, "square")]
    assert (c.n, c.n_flights, c.n_crashed) == (3, 3, 0)
    assert c.values == pytest.approx((0.1, 0.2, 0.3))
    lo, hi = cox([0.1, 0.2, 0.3], T975[2])
    assert (c.lo, c.hi) == pytest.approx((lo, hi), rel=1e-6)
    assert c.format() == f"0.200 [{lo:.3f}, {hi:.3f}]" and not c.few
    # max_ape is twice the RMSE in this data set
    assert aggregate(results, "max_ape")[("base", 1, "square")].mean == pytest.approx(0.4)


def test_hover_averages_the_four_corners_per_seed_first(results):
    c = aggregate(results)[("base", 1, "hover")]
    assert c.values == pytest.approx((0.25, 0.2, 0.3))  # corner means of seeds 0, 1, 2
    assert (c.n, c.n_flights) == (3, 12)
    assert c.mean == pytest.approx(0.25)
    assert (c.lo, c.hi) == pytest.approx(cox([0.25, 0.2, 0.3], T975[2]), rel=1e-6)


def test_crashed_flights_are_counted_not_averaged(results):
    cells = aggregate(results)
    c = cells[("base", 1, "figure8")]
    assert (c.n, c.n_flights, c.n_crashed) == (4, 5, 1)
    assert c.mean == pytest.approx(0.23)
    lo, hi = cox([0.20, 0.22, 0.24, 0.26], T975[3])
    assert (c.lo, c.hi) == pytest.approx((lo, hi), rel=1e-6)
    assert c.format() == f"0.230 [{lo:.3f}, {hi:.3f}] (1/5 crashed)"
    h = cells[("base", 2, "hover")]  # seed 1 lost a corner: seeds 0 and 2 remain
    assert h.values == pytest.approx((0.1, 0.3))
    assert (h.n, h.n_flights, h.n_crashed) == (2, 12, 1)
    assert 0 < h.lo < h.hi  # two seeds: a wide interval, never below zero, marked too few
    assert h.few and h.format().endswith("(n = 2: too few) (1/12 crashed)")
    assert crash_counts(results)[("base", 1, "figure8")] == (1, 5)


def test_empty_single_and_fully_crashed_cells_format_honestly(results):
    cells = aggregate(results)
    assert cells[("one", 1, "square")].format() == "—"
    assert cells[("one", 3, "square")].format() == "0.500 (n = 1: too few)"
    dead = CellStats(math.nan, math.nan, math.nan, 0, 5, 5, ())
    assert dead.format() == "crashed (5/5)" and not dead.finite
    assert set(cells) == {(m, e, t) for m in ("base", "one") for e, t in TABLE1_COLUMNS}


def test_force_rmse_leaves_out_flights_without_an_estimate(results):
    cells = aggregate(results, "force_rmse")
    assert cells[("one", 3, "square")].mean == pytest.approx(0.07)
    assert not cells[("base", 1, "square")].finite  # the base controller has no estimate
    with pytest.raises(ValueError, match="metric"):
        aggregate(results, "rmse")


def test_mean_over_cells_uses_only_the_common_cells(results):
    cells = aggregate(results)
    means, used = mean_over_cells(cells, ["base"], [(1, "square"), (1, "hover"), (3, "square")])
    assert used == ((1, "square"), (1, "hover")) and means["base"] == pytest.approx(0.225)
    means, used = mean_over_cells(cells, ["base", "one"], TABLE1_COLUMNS)
    assert used == () and math.isnan(means["one"])


def test_json_round_trip_is_exact(results, tmp_path):
    path = results.save(tmp_path / "sub" / "results.json")
    back = EvalResults.load(path)
    assert back == results
    assert back.rows[0] == results.rows[0] and back.config == {"dt": 0.02}
    assert EvalResults.from_json(results.to_json()) == results
    assert [p.name for p in path.parent.iterdir()] == ["results.json"]  # no temporary left


@pytest.mark.parametrize("kw, match", [
    ({"env": 4}, "FlightRow.env = 4"),
    ({"trajectory": "line"}, "FlightRow.trajectory = 'line'"),
    ({"corner": 2}, "FlightRow.corner = 2 for a square"),
    ({"trajectory": "hover", "corner": 5}, "allowed: \\(0, 1, 2, 3\\)"),
    ({"value": -0.1}, "FlightRow.rmse_ape = -0.1"),
    ({"value": math.nan}, "FlightRow.rmse_ape = nan"),
    ({"force": math.inf}, "FlightRow.force_rmse = inf"),
    ({"method": ""}, "FlightRow.method"),
])
def test_flight_row_rejects_bad_fields(kw, match):
    with pytest.raises(ValueError, match=match):
        row(**kw)


def test_crashed_rows_carry_no_numbers():
    with pytest.raises(ValueError, match="crashed flight"):
        FlightRow("base", 1, "square", 0, 0, None, 0.4, True)
    with pytest.raises(ValueError, match="needs a number"):
        FlightRow("base", 1, "square", 0, 0, None, 0.4, False)


def test_eval_results_checks_methods_seeds_and_duplicates():
    r = row()
    with pytest.raises(ValueError, match="missing from EvalResults.methods"):
        EvalResults([r], ("one",), seeds=(0,))
    with pytest.raises(ValueError, match="missing from EvalResults.seeds"):
        EvalResults([r], ("base",), seeds=(1,))
    with pytest.raises(ValueError, match="appears twice"):
        EvalResults([r, r], ("base",), seeds=(0,))
    with pytest.raises(ValueError, match="duplicate keys"):
        EvalResults([r], ("base", "base"), seeds=(0,))
    with pytest.raises(ValueError, match="JSON-serialisable"):
        EvalResults([r], ("base",), {"bad": math.nan}, seeds=(0,))


def test_load_rejects_foreign_files_and_bad_rows(results):
    d = json.loads(results.to_json())
    with pytest.raises(ValueError, match="format"):
        EvalResults.from_dict({**d, "format": "other"})
    with pytest.raises(ValueError, match="version"):
        EvalResults.from_dict({**d, "version": 99})
    bad = {**d, "rows": [{**d["rows"][0], "env": 7}]}
    with pytest.raises(ValueError, match="FlightRow.env = 7"):
        EvalResults.from_dict(bad)
    with pytest.raises(ValueError, match="rows\\[0\\]"):
        EvalResults.from_dict({**d, "rows": [{"method": "base"}]})


def test_labels_default_to_the_paper_names(results):
    assert results.label("base") == "Base Controller"
    assert results.label("k") == "ThreeContext-NeuroMHE"
    assert EvalResults((), ("k",), labels={"k": "FiveContext"}).label("k") == "FiveContext"
    assert results.label("custom") == "custom"


def test_from_metrics_takes_a_grid_row_and_ignores_the_rest():
    import numpy as np

    grid_row = {"method": "k", "env": np.int64(2), "trajectory": "hover", "corner": 3,
                "seed": 7, "rmse_ape": np.float64(0.12), "max_ape": 0.3,
                "crashed": np.bool_(False), "force_rmse": 0.05, "torque_rmse": 0.001,
                "per_context": {"no_wind": 0.1}, "duration_s": 12.0}
    r = FlightRow.from_metrics(grid_row, record="records/k.parquet")
    assert r == FlightRow("k", 2, "hover", 3, 7, 0.12, 0.3, False, 0.05, "records/k.parquet")
    assert type(r.crashed) is bool and type(r.env) is int
    dead = FlightRow.from_metrics({**grid_row, "crashed": True, "rmse_ape": None,
                                   "max_ape": None, "force_rmse": None})
    assert dead.crashed and dead.rmse_ape is None
    with pytest.raises(ValueError, match="lacks \\['seed'\\]"):
        FlightRow.from_metrics({k: v for k, v in grid_row.items() if k != "seed"})


def test_table_marks_cells_of_too_few_seeds_and_says_why(results):
    from cnmhe._intervals import FEW_CAPTION
    from cnmhe.report import table1

    csv_text, md = table1(results)
    assert "(n = 2: too few)" in md and FEW_CAPTION in md  # env 2 hover has two seeds left
    assert "±" not in md and "t-interval of the log, never below 0" in md
