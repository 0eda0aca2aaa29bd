"""GP context selection (Algorithm 1), the baselines and the synthetic selection study."""

import math

import numpy as np
import pytest

from cnmhe.contextual import (
    ContextSpace,
    SelectionConfig,
    brute_force,
    budget_trace,
    coverage_loss,
    fit_alpha,
    kmedian_greedy,
    oracle_greedy,
    random_order,
    select_contexts,
    selection_study,
)


def axes_space():
    """The wind3d layout of the paper's 13 contexts: no wind at the centre, 2 speeds on 6 axes."""
    names, pts = ["no_wind"], [np.zeros(3)]
    for axis, label in enumerate(("fwd", "left", "up")):
        for sign, side in ((1, "pos"), (-1, "neg")):
            for speed, level in ((1.5, "low"), (3.0, "high")):
                names.append(f"{label}_{side}_{level}")
                pts.append(sign * speed * np.eye(3)[axis])
    dims = ("wind_fwd", "wind_left", "wind_up")
    return ContextSpace.from_features(names, pts, dims, bounds={k: (-3.0, 3.0) for k in dims})


def smooth_table(space, slope=0.3, tilt=(0.05, -0.03, 0.08)):
    """Smooth synthetic losses: harder contexts far from calm, transfer worse with distance."""
    e = space.embedding
    target = 0.2 + 0.4 * np.sum((e - 0.5) ** 2, axis=1) + (e - 0.5) @ np.asarray(tilt)
    return 0.5 * (target[:, None] + target[None, :]) + slope * space.distances()


@pytest.fixture(scope="module")
def space():
    return axes_space()


@pytest.fixture(scope="module")
def table(space):
    return smooth_table(space)


def test_first_pick_is_the_centre_and_the_trace_is_complete(space, table):
    calls = []
    trace = select_contexts(space, 4, lambda i: calls.append(i) or table[i],
                            progress=lambda *a: calls.append(a))
    assert trace.order[0] == space.index("no_wind") == space.centre_index()
    assert calls == [trace.order[0], (1, 4, trace.order[0]), trace.order[1], (2, 4, trace.order[1]),
                     trace.order[2], (3, 4, trace.order[2]), trace.order[3],
                     (4, 4, trace.order[3])]
    assert trace.names == tuple(space.names[i] for i in trace.order)
    for field in ("rows", "acquisition", "mu", "sigma", "best"):
        assert getattr(trace, field).shape == (4, 13)
    assert np.all(np.isnan(trace.acquisition[0])) and np.all(np.isnan(trace.mu[0]))
    assert np.all(np.isinf(trace.best[0])) and math.isnan(trace.alpha[0])
    np.testing.assert_allclose(trace.alpha[1:], 1e-3)
    for k in range(1, 4):
        # the recorded acquisition is NaN exactly on the trained contexts; the pick is its argmax
        assert set(np.flatnonzero(np.isnan(trace.acquisition[k]))) == set(trace.order[:k])
        acq = trace.acquisition[k]
        top = np.nanmax(acq)
        assert acq[trace.order[k]] >= top - 1e-9 * abs(top)
        assert not np.any(acq[:trace.order[k]] >= top - 1e-9 * abs(top))
        np.testing.assert_array_equal(trace.best[k], table[list(trace.order[:k])].min(axis=0))
        assert np.all(trace.sigma[k] >= 0)
    np.testing.assert_allclose(trace.coverage(), budget_trace(table, trace.order))
    V = trace.to_table(space, "synthetic_loss", seeds=(0,))
    assert V.model_names == trace.names and V.context_names == space.names
    assert V.best_model_for(trace.order[2]) == trace.names[2]  # own context: its own minimum


def test_mirrored_contexts_tie_and_the_tie_goes_to_the_lowest_index(space):
    """A table that depends only on the distance from calm: after the centre, the six contexts of
    each speed score the same up to rounding. Perturbed in its last digits (as a rerun of the
    same training perturbs V), the selection stays the same and takes the lowest index."""
    e = space.embedding
    table = 0.2 + 0.4 * np.sum((e - 0.5) ** 2, axis=1)[None, :] + 0.3 * space.distances()
    orders = set()
    for seed in range(8):
        noise = np.random.default_rng(seed).uniform(-1.0, 1.0, table.shape)
        V = table * (1.0 + 1e-14 * noise)
        trace = select_contexts(space, 3, lambda i, V=V: V[i])
        orders.add(trace.order)
        acq = trace.acquisition[1]
        tied = np.flatnonzero(np.abs(acq - np.nanmax(acq)) <= 1e-9 * np.nanmax(acq))
        assert tied.size >= 2  # the case this test is about: a tie up to rounding
        assert trace.order[1] == tied[0]
    assert len(orders) == 1


def test_never_picks_twice(space, table):
    for mode in ("paper", "fitted"):
        seen: list[int] = []
        evaluate = lambda i, seen=seen: seen.append(i) or table[i]
        trace = select_contexts(space, space.n, evaluate, SelectionConfig(alpha_mode=mode))
        assert sorted(trace.order) == list(range(space.n)) == sorted(seen)


def test_losses_and_negated_performances_select_the_same(space, table):
    for mode in ("paper", "fitted"):
        by_loss = select_contexts(space, 6, lambda i: table[i], SelectionConfig(alpha_mode=mode))
        by_perf = select_contexts(space, 6, lambda i: -table[i],
                                  SelectionConfig(alpha_mode=mode, sense="performance"))
        assert by_loss.order == by_perf.order
        np.testing.assert_array_equal(by_perf.mu[1:], -by_loss.mu[1:])
        np.testing.assert_allclose(by_perf.acquisition[1:], by_loss.acquisition[1:],
                                   atol=1e-15, equal_nan=True)
        np.testing.assert_allclose(by_perf.coverage(), -by_loss.coverage())


def test_fitted_alpha_is_refit_after_each_row(space, table):
    trace = select_contexts(space, 5, lambda i: table[i], SelectionConfig(alpha_mode="fitted"))
    for k in range(1, 5):
        assert trace.alpha[k] == fit_alpha(table[list(trace.order[:k])], trace.order[:k],
                                           space.embedding)
    # on a table that obeys Eq. 6 exactly the fitted slope is the true one from the first row
    own = np.linspace(0.2, 0.5, space.n)
    exact = own[:, None] + 0.45 * space.distances()
    trace = select_contexts(space, 3, lambda i: exact[i], SelectionConfig(alpha_mode="fitted"))
    np.testing.assert_allclose(trace.alpha[1:], 0.45, rtol=1e-12)


@pytest.mark.parametrize("budget", [0, 14, -1, 2.5, True, "3"])
def test_budget_errors(space, table, budget):
    with pytest.raises(ValueError, match="budget K"):
        select_contexts(space, budget, lambda i: table[i])


def test_bad_rows_and_config(space, table):
    with pytest.raises(ValueError, match=r"returned shape \(12,\)"):
        select_contexts(space, 2, lambda i: table[i][:12])
    with pytest.raises(ValueError, match="non-finite"):
        select_contexts(space, 2, lambda i: np.full(13, np.nan))
    with pytest.raises(ValueError, match="alpha_mode must be one of"):
        SelectionConfig(alpha_mode="learned")
    with pytest.raises(ValueError, match="sense must be one of"):
        SelectionConfig(sense="reward")
    with pytest.raises(ValueError, match="SelectionConfig.beta"):
        SelectionConfig(beta=-0.5)


def test_coverage_and_budget_trace_hand_case():
    V = np.array([[1.0, 4.0, 3.0], [2.0, 1.0, 5.0], [6.0, 2.0, 1.0]])
    assert coverage_loss(V, [0]) == pytest.approx(8 / 3)
    assert coverage_loss(V, [0, 1]) == pytest.approx(5 / 3)
    np.testing.assert_allclose(budget_trace(V, (2, 0, 1)), [3.0, 4 / 3, 1.0])
    assert brute_force(V, 1) == ((0,), pytest.approx(8 / 3))  # 0 and 1 tie at 8/3: first wins
    assert brute_force(V, 2)[0] == (0, 2)
    assert oracle_greedy(V) == (0, 2, 1)
    with pytest.raises(ValueError, match="subset is empty"):
        coverage_loss(V, [])


def test_oracle_greedy_within_1_minus_1_over_e_of_brute_force():
    rng = np.random.default_rng(7)
    worst = np.inf
    for trial in range(8):
        n = int(rng.integers(6, 11))
        V = rng.uniform(0, 1, (n, n)) ** (1 + trial % 3)
        M = V.max()  # nothing trained: every context at the worst loss, so gain(empty) = 0
        order = oracle_greedy(V)
        for k in range(1, n + 1):
            best = M - brute_force(V, k)[1]
            greedy = M - coverage_loss(V, order[:k])
            assert greedy >= (1 - 1 / math.e) * best - 1e-12
            worst = min(worst, greedy / best)
        assert oracle_greedy(V, 1)[0] == brute_force(V, 1)[0][0]  # k = 1 greedy is exact
    assert worst < 1.0  # the random tables do exercise greedy's suboptimality


def test_random_order_and_kmedian():
    assert random_order(10, 3) == random_order(10, 3) != random_order(10, 4)
    assert sorted(random_order(10, 3)) == list(range(10))
    # five points on a line: the 1-median is the middle; after it every point gains the same,
    # and after {2, 0} adding 3 or 4 (then 1 or 4) ties too: ties go to the lowest index
    line = np.array([[0.0], [0.25], [0.5], [0.75], [1.0]])
    assert kmedian_greedy(line) == (2, 0, 3, 1, 4)
    # a tight cluster far from the median is covered before the median's neighbour
    line = np.array([[0.0], [0.1], [0.8], [0.9], [1.0]])  # sums of distances: 2.8 2.5 1.8 1.9 2.2
    assert kmedian_greedy(line, 2) == (2, 0)
    assert kmedian_greedy(axes_space().embedding, 1) == (0,)


def test_selection_study_orders_the_methods(space, table):
    ks = tuple(range(1, 14))
    study = selection_study(table, space, ks, n_random=100, seed=0)
    t = study.traces
    for name, trace in t.items():
        assert trace.shape == (13,)
        assert np.all(trace >= t["brute_force"] - 1e-12), name
        assert trace[-1] == pytest.approx(t["brute_force"][-1]), name  # all 13: same coverage
    assert np.all(np.diff(t["brute_force"]) <= 1e-12)
    assert np.all(t["random_p5"] <= t["random_mean"] + 1e-12)
    assert np.all(t["random_mean"] <= t["random_p95"] + 1e-12)
    assert np.all(t["oracle_greedy"] <= t["random_mean"] + 1e-12)
    mid = slice(1, 6)  # budgets 2..6, where selection matters
    closed = {m: np.nanmean(study.gap_closed(m)[mid]) for m in ("gp_paper", "gp_fitted")}
    assert 0 < closed["gp_paper"] <= closed["gp_fitted"] <= 1 + 1e-12
    assert study.orders["gp_paper"][0] == space.centre_index()
    with pytest.raises(ValueError, match="must be \\(n, n\\)"):
        selection_study(table[:5], space, ks)
    with pytest.raises(ValueError, match="ks must be budgets"):
        selection_study(table, space, (0, 3))
