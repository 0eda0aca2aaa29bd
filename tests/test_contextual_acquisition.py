"""GP posterior, the Eq. 7 acquisition and the Eq. 6 slope fit, against known answers."""

import numpy as np
import pytest

from cnmhe.contextual import (
    GPConfig,
    acquisition_loss,
    acquisition_performance,
    coverage_loss,
    fit_alpha,
    gp_predict,
    observed_best_loss,
    oracle_greedy,
    pairwise_distances,
)


def linear_gap_table(rng, n=9, d=2, alpha=0.37):
    """A table that obeys Eq. 6 exactly: V[i, c'] = V[i, i] + alpha ||c_i - c'||."""
    emb = rng.uniform(0, 1, (n, d))
    own = rng.uniform(0.2, 1.0, n)
    D = pairwise_distances(emb, emb)
    return emb, own, D, own[:, None] + alpha * D


def test_gp_matches_the_closed_form_posterior():
    x = np.array([[0.1, 0.2], [0.7, 0.4], [0.3, 0.9]])
    y = np.array([0.5, 0.8, 0.6])
    q = np.array([[0.0, 0.0], [0.5, 0.5], [0.7, 0.4]])
    cfg = GPConfig(length_scale=0.6, noise_var=1e-3)
    pred = gp_predict(x, y, q, cfg)
    # hand-written GP with the documented standardisation (mean, floored std)
    m, s = y.mean(), max(y.std(), 0.1 * np.abs(y).mean())
    k = lambda a, b: np.exp(-0.5 * pairwise_distances(a, b) ** 2 / 0.6**2)
    A = k(x, x) + 1e-3 * np.eye(3)
    kq = k(q, x)
    mu = m + s * kq @ np.linalg.solve(A, (y - m) / s)
    var = 1.0 - np.sum(kq * np.linalg.solve(A, kq.T).T, axis=1)
    np.testing.assert_allclose(pred.mu, mu, rtol=1e-10)
    np.testing.assert_allclose(pred.sigma, s * np.sqrt(var), rtol=1e-8)
    assert (pred.mean, pred.scale) == pytest.approx((m, s))


def test_gp_limits_and_single_point():
    x, y = np.array([[0.5, 0.5]]), np.array([2.0])
    far = np.array([[50.0, 50.0], [0.5, 0.5]])
    pred = gp_predict(x, y, far, GPConfig(noise_var=1e-10))
    # one observation: std 0 -> floored scale 0.1 * |y|; prior mean = the observation
    assert pred.scale == pytest.approx(0.2)
    np.testing.assert_allclose(pred.mu, [2.0, 2.0])
    np.testing.assert_allclose(pred.sigma, [0.2, 0.0], atol=1e-5)
    fixed = gp_predict(x, y, far, GPConfig(target_scale=3.0))
    assert fixed.sigma[0] == pytest.approx(3.0)


def test_gp_is_sign_symmetric():
    rng = np.random.default_rng(1)
    x, y, q = rng.uniform(size=(4, 3)), rng.uniform(size=4), rng.uniform(size=(7, 3))
    a, b = gp_predict(x, y, q), gp_predict(x, -y, q)
    np.testing.assert_array_equal(b.mu, -a.mu)
    np.testing.assert_array_equal(b.sigma, a.sigma)


@pytest.mark.parametrize("field,value", [("length_scale", 0.0), ("noise_var", -1.0),
                                         ("std_floor", np.inf), ("target_scale", 0.0)])
def test_gp_config_validation(field, value):
    with pytest.raises(ValueError, match=f"GPConfig.{field}"):
        GPConfig(**{field: value})


def test_gp_input_validation():
    with pytest.raises(ValueError, match="need k >= 1"):
        gp_predict(np.zeros((0, 2)), np.zeros(0), np.zeros((3, 2)))
    with pytest.raises(ValueError, match="finite"):
        gp_predict(np.zeros((1, 2)), np.array([np.nan]), np.zeros((3, 2)))


def test_acquisition_is_the_exact_greedy_gain_with_a_true_model():
    rng = np.random.default_rng(0)
    alpha = 0.37
    emb, own, D, V = linear_gap_table(rng, alpha=alpha)
    n = len(own)
    for trial in range(5):
        trained = list(rng.choice(n, size=1 + trial, replace=False))
        lhat = observed_best_loss(V[trained], n)
        a = acquisition_loss(own, np.zeros(n), lhat, D, beta=1.0, alpha=alpha)
        gain = np.array([coverage_loss(V, trained) - coverage_loss(V, trained + [c])
                         for c in range(n)])
        np.testing.assert_allclose(a, gain, atol=1e-14)
        np.testing.assert_allclose(a[trained], 0.0, atol=1e-14)  # nothing new from a re-pick


def test_greedy_on_a_true_acquisition_equals_oracle_greedy():
    rng = np.random.default_rng(3)
    emb, own, D, V = linear_gap_table(rng, n=10, alpha=0.8)
    order = [int(np.argmin(np.linalg.norm(emb - 0.5, axis=1)))]
    while len(order) < 10:
        a = acquisition_loss(own, np.zeros(10), V[order].min(axis=0), D, alpha=0.8)
        a[order] = -np.inf
        order.append(int(np.argmax(a)))
    assert tuple(order) == oracle_greedy(V, start=order[:1])


def test_loss_and_performance_forms_agree():
    rng = np.random.default_rng(2)
    mu, sigma, lhat = rng.uniform(size=6), rng.uniform(size=6), rng.uniform(size=8)
    D = rng.uniform(size=(6, 8))
    for beta, alpha in ((1.0, 1e-3), (0.0, 0.5), (4.0, 2.0)):
        a_loss = acquisition_loss(mu, sigma, lhat, D, beta, alpha)
        a_perf = acquisition_performance(-mu, sigma, -lhat, D, beta, alpha)
        np.testing.assert_allclose(a_loss, a_perf, atol=1e-15)
        assert np.all(a_loss >= 0)


def test_acquisition_hand_case_and_optimism():
    # one candidate, two contexts at distances 0 and 1: [1 - 0.4]_+ and [0.5 - 0.6]_+ -> 0.3
    a = acquisition_loss(np.array([0.5]), np.array([0.1]), np.array([1.0, 0.5]),
                         np.array([[0.0, 1.0]]), beta=1.0, alpha=0.2)
    assert a[0] == pytest.approx(0.3)
    # more exploration weight (beta) makes an uncertain candidate look no worse
    lo = acquisition_loss(np.array([0.5]), np.array([0.1]), np.array([1.0, 0.5]),
                          np.array([[0.0, 1.0]]), beta=0.0, alpha=0.2)
    assert lo[0] == pytest.approx(0.25) and lo[0] < a[0]
    assert np.all(np.isinf(acquisition_loss(np.ones(2), np.ones(2), observed_best_loss(
        np.zeros((0, 3)), 3), np.ones((2, 3)))))
    with pytest.raises(ValueError, match="beta must be"):
        acquisition_loss(np.ones(1), np.ones(1), np.ones(1), np.ones((1, 1)), beta=-1.0)
    with pytest.raises(ValueError, match="alpha must be"):
        acquisition_performance(np.ones(1), np.ones(1), np.ones(1), np.ones((1, 1)),
                                alpha=np.nan)


def test_fit_alpha_recovers_the_slope_exactly():
    rng = np.random.default_rng(4)
    emb, own, D, V = linear_gap_table(rng, n=12, d=3, alpha=0.37)
    for trained in ([5], [0, 7], [1, 2, 3, 11]):
        assert fit_alpha(V[trained], trained, emb) == pytest.approx(0.37, rel=1e-12)


def test_fit_alpha_hand_case_and_clip():
    emb = np.array([[0.0], [1.0], [2.0]])
    # gaps 1 and 4 at distances 1 and 2: slope = (1*1 + 4*2) / (1 + 4) = 9/5
    assert fit_alpha(np.array([[0.0, 1.0, 4.0]]), [0], emb) == pytest.approx(1.8)
    # a model that does better away from home: negative slope clipped to 0
    assert fit_alpha(np.array([[3.0, 2.0, 1.0]]), [0], emb) == 0.0
    with pytest.raises(ValueError, match="shape"):
        fit_alpha(np.ones((2, 3)), [0], emb)
