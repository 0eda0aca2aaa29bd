"""The transfer selector: the pair GP over V, the expected coverage gain, the first pick under
the prior, the selector options and `cnmhe select --selector`."""

import itertools
import json
import math

import numpy as np
import pytest
from scipy import integrate, stats
from typer.testing import CliRunner

from cnmhe.contextual import (
    SELECTORS,
    ContextSpace,
    SelectionConfig,
    TransferConfig,
    brute_force,
    expected_gain,
    expected_improvement,
    fit_transfer,
    predict_rows,
    prior_first_pick,
    select_contexts,
    selection_study,
)


def random_space(n=13, seed=0):
    pts = np.random.default_rng(seed).uniform(size=(n, 2))
    return ContextSpace.from_features([f"c{i}" for i in range(n)], pts, ("x", "y"))


def representable_table(space, slope=0.3):
    """V(c, c') = b0 + alpha ||c - c'|| + b(c'): Eq. 6 plus a context difficulty shared by
    every model, a table the pair GP represents exactly (a = g = noise = 0)."""
    e = space.embedding
    hard = 0.05 * np.sin(3 * e[:, 0]) + 0.04 * e[:, 1] ** 2
    return 0.5 + slope * space.distances() + hard[None, :]


def test_pair_gp_recovers_a_table_it_can_represent_from_two_rows():
    space = random_space()
    V = representable_table(space)
    fit = fit_transfer(V[[3, 7]], [3, 7], space.embedding)
    mu, sigma = predict_rows(fit, np.arange(space.n), space.embedding, noise=False)
    # the 11 rows never observed, to 1e-3 of a table whose entries span about 0.4
    assert np.max(np.abs(mu - V)) < 1e-3 * np.ptp(V)
    assert fit.alpha == pytest.approx(0.3, abs=1e-3)  # the slope of Eq. 6
    np.testing.assert_allclose(sigma[[3, 7]], 0.0, atol=1e-3)  # observed rows: certain
    assert np.all(sigma >= 0)


def test_pure_eq6_table_is_recovered_from_its_first_row():
    space = random_space(seed=1)
    V = 0.2 + 0.8 * space.distances()
    fit = fit_transfer(V[[5]], [5], space.embedding)
    mu, _ = predict_rows(fit, np.arange(space.n), space.embedding)
    np.testing.assert_allclose(mu, V, atol=1e-5)  # entries span about 0.8
    assert fit.alpha == pytest.approx(0.8, rel=1e-5)


def test_pair_gp_refuses_bad_rows():
    space = random_space()
    V = representable_table(space)
    with pytest.raises(ValueError, match=r"rows must have shape \(k, n\) = \(2, 13\)"):
        fit_transfer(V[:2, :5], [0, 1], space.embedding)
    with pytest.raises(ValueError, match="must be finite"):
        fit_transfer(np.full((1, 13), np.nan), [0], space.embedding)
    with pytest.raises(ValueError, match="distinct contexts"):
        fit_transfer(V[[0, 0]], [0, 0], space.embedding)
    with pytest.raises(ValueError, match="TransferConfig.kappa"):
        TransferConfig(kappa=-1.0)


def test_expected_improvement_is_the_gaussian_integral():
    rng = np.random.default_rng(0)
    for _ in range(5):
        mu, sigma, best = rng.normal(), rng.uniform(0.1, 2.0), rng.normal()
        ref = integrate.quad(lambda v, m=mu, s=sigma, b=best: (b - v) * stats.norm.pdf(v, m, s),
                             -np.inf, best)[0]
        assert expected_improvement(mu, sigma, best) == pytest.approx(ref, rel=1e-7)
    np.testing.assert_array_equal(expected_improvement([1.0, 3.0], 0.0, 2.0), [1.0, 0.0])
    assert math.isinf(float(expected_improvement(1.0, 0.5, math.inf)))


def test_expected_gain_pick_equals_brute_force_on_tiny_problems():
    """With certain predictions (sigma = 0) the expected gain is the exact coverage gain, so its
    argmax is the best next model by enumeration, for every bank of every tiny table."""
    rng = np.random.default_rng(2)
    for _ in range(20):
        n = int(rng.integers(3, 7))
        V = rng.uniform(size=(n, n))
        for k in range(1, n):
            for bank in itertools.combinations(range(n), k):
                rest = [c for c in range(n) if c not in bank]
                gain = expected_gain(V[rest], np.zeros((len(rest), n)), V[list(bank)].min(0))
                cover = [V[[*bank, c]].min(axis=0).mean() for c in rest]
                assert rest[int(np.argmax(gain))] == rest[int(np.argmin(cover))]
                np.testing.assert_allclose(gain, V[list(bank)].min(0).mean() - np.array(cover),
                                           atol=1e-12)


def test_expected_gain_under_uncertainty_is_the_mean_of_monte_carlo_gains():
    rng = np.random.default_rng(3)
    mu, sigma = rng.uniform(size=(3, 4)), rng.uniform(0.05, 0.3, size=(3, 4))
    lhat = rng.uniform(size=4)
    draws = mu + sigma * rng.standard_normal((200_000, 3, 4))
    mc = np.maximum(lhat - draws, 0.0).mean(axis=(0, 2))
    np.testing.assert_allclose(expected_gain(mu, sigma, lhat), mc, rtol=2e-2)
    # optimism lowers every entry before the expectation: the gain can only grow
    assert np.all(expected_gain(mu, sigma, lhat, kappa=1.0) >= expected_gain(mu, sigma, lhat))


def test_prior_first_pick_is_the_best_single_model_of_an_eq6_table():
    for seed in range(5):
        space = random_space(seed=seed)
        V = 0.3 + 0.5 * space.distances()
        assert (prior_first_pick(space.embedding),) == brute_force(V, 1)[0]
    paper = ContextSpace.paper()  # symmetric around no wind: centre and 1-median agree
    assert prior_first_pick(paper.embedding) == paper.centre_index()


def test_transfer_selector_picks_the_brute_force_set_on_a_representable_table():
    space = random_space(n=8, seed=4)
    V = representable_table(space, slope=0.6)
    cfg = SelectionConfig.from_selector("transfer")
    trace = select_contexts(space, 3, lambda i: V[i], cfg)
    assert trace.order[0] == prior_first_pick(space.embedding)
    for k in (2, 3):
        # each step adds the model that the enumeration of every next context finds best
        bank = list(trace.order[:k - 1])
        cover = {c: V[[*bank, c]].min(axis=0).mean() for c in range(space.n) if c not in bank}
        assert trace.order[k - 1] == min(cover, key=cover.get)
    assert set(trace.order[:3]) == set(brute_force(V, 3)[0])
    # one row cannot tell the difficulty b(c') from the transfer loss; two rows can
    assert trace.alpha[1] == pytest.approx(0.6, abs=0.05)
    assert trace.alpha[2] == pytest.approx(0.6, abs=1e-3)
    assert np.all(np.isnan(trace.acquisition[0])) and np.all(np.isfinite(trace.mu[1:]))


def test_transfer_selector_is_sign_symmetric_and_never_picks_twice():
    space = random_space(seed=5)
    V = representable_table(space) + 0.02 * np.random.default_rng(0).standard_normal((13, 13))
    cfg = SelectionConfig.from_selector("transfer")
    by_loss = select_contexts(space, 5, lambda i: V[i], cfg)
    perf = SelectionConfig.from_selector("transfer", sense="performance")
    by_perf = select_contexts(space, 5, lambda i: -V[i], perf)
    assert by_loss.order == by_perf.order and len(set(by_loss.order)) == 5


def test_selector_options():
    assert SELECTORS == ("paper", "fitted", "transfer")
    paper = SelectionConfig.from_selector("paper")
    assert paper == SelectionConfig() and paper.selector == "paper" and paper.first == "centre"
    fitted = SelectionConfig.from_selector("fitted", first="prior")
    assert fitted.alpha_mode == "fitted" and fitted.first == "prior"
    transfer = SelectionConfig.from_selector("transfer")
    assert transfer.selector == "transfer" and transfer.first == "prior"
    assert json.loads(json.dumps(transfer.as_dict()))["selector"] == "transfer"
    with pytest.raises(ValueError, match="selector must be one of paper, fitted, transfer"):
        SelectionConfig.from_selector("bayes")
    with pytest.raises(ValueError, match="SelectionConfig.first must be one of"):
        SelectionConfig(first="corner")
    space = random_space(seed=6)
    first = select_contexts(space, 1, lambda i: space.distances()[i],
                            SelectionConfig(first="prior")).order[0]
    assert first == prior_first_pick(space.embedding)


def test_selection_study_has_every_selector():
    space = random_space(n=7, seed=7)
    V = representable_table(space)
    study = selection_study(V, space, ks=(1, 2), n_random=10)
    for key in ("gp_paper", "gp_fitted", "transfer", "brute_force", "random_mean"):
        assert study.traces[key].shape == (2,)
    assert study.traces["transfer"][1] >= study.traces["brute_force"][1] - 1e-12


runner = CliRunner()


@pytest.mark.parametrize("args, words", [
    (["--selector", "bayes"], ["'--selector'", "'bayes' is not one of 'paper', 'fitted', "
                                               "'transfer'"]),
    (["--alpha", "steep"], ["'--alpha'", "'steep' is not one of 'paper', 'fitted'"]),
    (["--selector", "transfer", "--alpha", "paper"], ["contradicts", "give only one"]),
])
def test_select_refuses_a_bad_selector(tmp_path, args, words):
    from cnmhe.cli import app

    r = runner.invoke(app, ["select", "--out", str(tmp_path / "bank"), *args])
    assert r.exit_code == 2
    err = " ".join(r.stderr.replace("\u2502", " ").split())  # Typer boxes usage errors
    assert all(w in err for w in words), err
    assert not (tmp_path / "bank").exists()  # refused before any work


def test_alpha_is_the_older_spelling_of_selector():
    from cnmhe.cli._models import _selection_config
    from cnmhe.cli._options import AlphaMode, Selector
    from cnmhe.contextual import DEFAULT_SELECTOR

    assert _selection_config(None, None, 1.0).selector == DEFAULT_SELECTOR == "fitted"
    assert (_selection_config(None, AlphaMode.fitted, 1.0)
            == SelectionConfig.from_selector("fitted"))
    assert _selection_config(Selector.paper, AlphaMode.paper, 0.5) == SelectionConfig(beta=0.5)
    assert _selection_config(Selector.transfer, None, 1.0).transfer == TransferConfig()


def test_manifest_records_the_selector(tmp_path):
    from cnmhe.contextual import BankManifest, write_manifest

    (tmp_path / "models").mkdir()
    (tmp_path / "models" / "c0.cnmhe").write_bytes(b"model")
    cfg = SelectionConfig.from_selector("transfer")
    write_manifest(tmp_path, BankManifest(source="sim", models=("c0",), space_contexts=("c0",),
                                          budget=1, full=False, recognizer=None,
                                          selector=cfg.as_dict()))
    manifest = json.loads((tmp_path / "manifest.json").read_text())
    assert manifest["selector"] == {"selector": "transfer", "first": "prior", "sense": "loss",
                                    "kappa": 0.0}


@pytest.mark.parametrize("cfg", [
    SelectionConfig.from_selector("transfer"),
    SelectionConfig.from_selector("transfer", first="centre", sense="performance"),
    SelectionConfig.from_selector("fitted", beta=0.5, first="prior"),
    SelectionConfig(alpha=0.2),
])
def test_the_manifest_gives_back_the_selector_it_recorded(cfg):
    recorded = json.loads(json.dumps(cfg.as_dict()))
    assert SelectionConfig.from_manifest(recorded) == cfg
    assert SelectionConfig.from_manifest({}) == SelectionConfig()  # old banks: the paper's rule
    assert SelectionConfig.from_manifest(None) == SelectionConfig()


def test_the_report_retraces_a_bank_by_its_recorded_selector():
    from cnmhe.contextual import PerformanceTable
    from cnmhe.experiments._reproduce import _trace_from_manifest

    space = random_space(seed=8)
    V = representable_table(space) + 0.02 * np.random.default_rng(1).standard_normal((13, 13))
    table = PerformanceTable(V, space.names, space.names, "loss")
    for cfg in (SelectionConfig.from_selector("transfer"), SelectionConfig()):
        trace = _trace_from_manifest(cfg.as_dict(), space, table, 4)
        assert trace.config == cfg
        assert trace.order == select_contexts(space, 4, lambda i: V[i], cfg).order
    assert _trace_from_manifest({}, space, table, 2).config == SelectionConfig()
