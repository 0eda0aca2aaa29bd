"""The interval of a positive metric's mean: hand-computed values, never below zero, the small-n
warning, and its coverage on lognormal data by simulation."""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cnmhe._intervals import FEW_FOR_INTERVAL, format_mean_interval, mean_interval

# Two-sided 95 % Student-t quantiles t_{0.975, dof}, from printed tables (not from scipy).
T975 = {1: 12.706205, 2: 4.302653, 4: 2.776445}


def test_log_t_interval_of_known_values_matches_the_hand_computation():
    # x = 1, e, e^2: y = log x = 0, 1, 2, so ybar = 1, s^2 = 1, n = 3; the centre of the log
    # interval is ybar + s^2 / 2 = 1.5, its half width t_{0.975, 2} sqrt(1/3 + 1/4).
    m, lo, hi = mean_interval([1.0, math.e, math.e**2])
    half = T975[2] * math.sqrt(1 / 3 + 1 / 4)
    assert m == pytest.approx((1 + math.e + math.e**2) / 3, rel=1e-12)
    assert (lo, hi) == pytest.approx((math.exp(1.5 - half), math.exp(1.5 + half)), rel=1e-6)
    # x = 2, 2 e^2, 2 e^4, 2 e^6, 2 e^8: y = log 2 + (0, 2, 4, 6, 8), s^2 = 10, n = 5
    m, lo, hi = mean_interval([2 * math.exp(2 * k) for k in range(5)])
    c, half = math.log(2) + 4 + 5, T975[4] * math.sqrt(10 / 5 + 100 / 8)
    assert (lo, hi) == pytest.approx((math.exp(c - half), math.exp(c + half)), rel=1e-6)


def test_two_flights_of_the_issue_give_a_positive_interval_marked_too_few():
    """Force RMSE 2.91 and 10.42 mN: the old t-interval was [-41.04, 54.37] mN."""
    x = [2.91e-3, 10.42e-3]
    old_half = T975[1] * np.std(x, ddof=1) / math.sqrt(2)
    assert 1e3 * (np.mean(x) - old_half) == pytest.approx(-41.04, abs=0.01)  # what it was
    m, lo, hi = mean_interval(x)
    y = np.log(x)
    half = T975[1] * math.sqrt(y.var(ddof=1) / 2 + y.var(ddof=1) ** 2 / 2)
    assert (lo, hi) == pytest.approx((math.exp(y.mean() + y.var(ddof=1) / 2 - half),
                                      math.exp(y.mean() + y.var(ddof=1) / 2 + half)), rel=1e-6)
    assert 0 < lo < m < hi
    # printed: the mean and the warning, not an interval of [0.00, 454066.92] mN
    text = format_mean_interval(m, lo, hi, 2, digits=2, scale=1e3)
    assert text == "6.67 (n = 2 < 3: too few for a useful interval)"
    assert format_mean_interval(m, lo, hi, 2, short=True) == "0.007 (n = 2: too few)"


def test_enough_values_carry_no_warning_and_edge_cases_are_explicit():
    m, lo, hi = mean_interval([0.1, 0.2, 0.3])
    assert format_mean_interval(m, lo, hi, 3) == f"0.200 [{lo:.3f}, {hi:.3f}]"
    assert FEW_FOR_INTERVAL == 3
    assert all(math.isnan(v) for v in mean_interval([]))
    m, lo, hi = mean_interval([0.4, None, float("nan")])  # missing values are left out
    assert m == 0.4 and math.isnan(lo) and math.isnan(hi)
    assert format_mean_interval(m, lo, hi, 1) == "0.400 (n = 1 < 3: too few for a useful interval)"
    assert format_mean_interval(math.nan, math.nan, math.nan, 0) == "—"
    assert mean_interval([0.25] * 4) == (0.25, 0.25, 0.25)  # no spread: a point
    with pytest.raises(ValueError, match="confidence"):
        mean_interval([1.0, 2.0], confidence=1.5)
    with pytest.raises(ValueError, match=r"value 0.0 <= 0.*positive"):
        mean_interval([1.0, 0.0, 2.0])


@given(st.lists(st.floats(1e-6, 1e3), min_size=2, max_size=30),
       st.floats(1e-3, 1e3), st.sampled_from([0.5, 0.9, 0.95, 0.99]))
def test_interval_is_positive_ordered_and_scales_with_the_data(xs, c, conf):
    m, lo, hi = mean_interval(xs, conf)
    assert 0 <= lo <= hi and not math.isnan(hi)
    # A spread a metric can have, with enough values for a printed interval: strictly
    # positive and finite (with two values, t = 63.7 at 99 %, exp overflows: [61, 0.25]).
    if max(xs) / min(xs) < 1e4 and len(xs) >= FEW_FOR_INTERVAL:
        assert 0 < lo <= hi < math.inf
    m2, lo2, hi2 = mean_interval([c * x for x in xs], conf)
    assert (m2, lo2, hi2) == pytest.approx((c * m, c * lo, c * hi), rel=1e-9)
    _, lo95, hi95 = mean_interval(xs, 0.95)
    if conf < 0.95:  # a lower level never gives a wider interval
        assert lo95 <= lo * (1 + 1e-12) and hi <= hi95 * (1 + 1e-12)


def _coverage(n, sigma, draws, interval):
    rng = np.random.default_rng(20261217)
    mu = math.log(0.2)  # an RMSE of about 0.2 m
    mean = math.exp(mu + sigma**2 / 2)
    hits = 0
    for x in rng.lognormal(mu, sigma, (draws, n)):
        _, lo, hi = interval(x)
        hits += lo <= mean <= hi
    return hits / draws


@pytest.mark.parametrize("n, sigma", [(3, 0.1), (5, 0.5), (10, 1.0)])
def test_coverage_on_lognormal_data_is_close_to_95_percent(n, sigma):
    """4000 draws: Monte-Carlo standard error 0.0034; the tolerance 0.015 allows four of them
    plus the method's own bias (Olsson 2005: within a percent for these n and sigma)."""
    assert _coverage(n, sigma, 4000, mean_interval) == pytest.approx(0.95, abs=0.015)


def test_the_plain_t_interval_undercovers_skewed_data():
    """Why the plain interval went: on the same kind of data it covers about 0.82, not 0.95."""
    def t_interval(x):
        h = T975[4] * np.std(x, ddof=1) / math.sqrt(len(x))
        return np.mean(x), np.mean(x) - h, np.mean(x) + h

    assert _coverage(5, 1.0, 4000, t_interval) < 0.87
    assert _coverage(5, 1.0, 4000, mean_interval) == pytest.approx(0.95, abs=0.015)


def test_evaluate_table_marks_too_few_seeds():
    from cnmhe.experiments._grid import format_table, summarize

    rows = [{"env": 1, "trajectory": "square", "seed": s, "crashed": False, "rmse_ape": v}
            for s, v in enumerate((0.10, 0.12))]
    rows += [{"env": 1, "trajectory": "figure8", "seed": s, "crashed": False, "rmse_ape": v}
             for s, v in enumerate((0.20, 0.22, 0.21))]
    text = format_table(summarize(rows), "RMSE APE")
    square, figure8 = summarize(rows)[(1, "square")], summarize(rows)[(1, "figure8")]
    assert square[1] > 0 and "(n = 2 < 3: too few for a useful interval)" in text
    assert f"0.2100 [{figure8[1]:.4f}, {figure8[2]:.4f}]" in text
