"""The window solver: known answers (batch least squares), KKT conditions, warm start, masks."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation._mhe import MHEConfig
from cnmhe.estimation._mhe_model import ModelParams, measurement_matrix, step, step_jacobians
from cnmhe.estimation._weights import weight_schedule
from test_mhe_data import (
    CFG,
    DT,
    MODEL,
    THETA,
    N,
    fly,
    kkt_reference,
    solve,
    solve_params,
    take,
    windows,
)

THETA_TEST = THETA.at[12].set(0.7).at[18].set(0.6)  # forgetting factors that matter


@pytest.fixture(scope="module")
def flight_windows():
    fl = fly(40, [0.02, -0.015, 0.01], [2e-6, -1e-6, 1e-6], seed=1, sigma_v=0.05,
             sigma_omega=0.05, excite=2.0)
    return windows(fl, THETA_TEST)


SPHERICAL = ModelParams(MODEL.mass, jnp.full(3, 2e-5))  # omega x J omega = 0: a linear model


def _cold(window):
    return jnp.tile(window.xbar, (N + 1, 1)), jnp.zeros((N, 6))


@jax.jit
def _affine(params, u):
    zero_x, zero_w = jnp.zeros(12), jnp.zeros(6)

    def one(u):
        F, G = step_jacobians(params, zero_x, u, zero_w, DT)
        return F, G, step(params, zero_x, u, zero_w, DT)

    return jax.vmap(one)(u)


def _batch_least_squares(params, win, theta, n_pad=0):
    """The linear MHE solved densely in NumPy by single shooting from the first real point.

    Unknowns z = (x_s, w_s..w_{N-1}) with s = n_pad (the padded start of a growing window);
    the forgetting exponents count from the newest sample, as in the MHE.
    """
    wts = weight_schedule(theta, N)
    H = np.asarray(measurement_matrix())
    n = N - n_pad  # transitions
    nz = 12 + 6 * n
    # The model is affine here: x+ = F x + G w + e, with F, G by autodiff of the 12-state RK4.
    F, G, e = (np.asarray(t) for t in _affine(params, jax.tree.map(lambda a: a[n_pad:], win.u)))
    Phi, c = [np.hstack([np.eye(12), np.zeros((12, 6 * n))])], [np.zeros(12)]
    for j in range(n):
        nxt = F[j] @ Phi[-1]
        nxt[:, 12 + 6 * j:18 + 6 * j] += G[j]
        Phi.append(nxt)
        c.append(F[j] @ c[-1] + e[j])
    rows, rhs = [np.sqrt(wts.P)[:, None] * Phi[0]], [np.sqrt(wts.P) * np.asarray(win.xbar)]
    for j in range(n + 1):
        sw = np.sqrt(np.asarray(win.mask[n_pad + j] * wts.R[n_pad + j]))
        rows.append(sw[:, None] * (H @ Phi[j]))
        rhs.append(sw * (np.asarray(win.y[n_pad + j]) - H @ c[j]))
    for j in range(n):
        block = np.zeros((6, nz))
        block[:, 12 + 6 * j:18 + 6 * j] = np.diag(np.sqrt(np.asarray(wts.Q[n_pad + j])))
        rows.append(block)
        rhs.append(np.zeros(6))
    z = np.linalg.lstsq(np.vstack(rows), np.concatenate(rhs), rcond=None)[0]
    return np.stack([Phi[j] @ z + c[j] for j in range(n + 1)]), z[12:].reshape(n, 6)


def _close(a, b, tol):
    scale = np.max(np.abs(b), 0) + 1e-300
    np.testing.assert_allclose(np.asarray(a) / scale, b / scale, atol=tol)


@pytest.mark.slow
def test_linear_case_equals_batch_least_squares(flight_windows):
    """Spherical inertia makes the model linear: the MHE is a weighted least-squares problem."""
    win = take(flight_windows, 25)
    res = solve_params(SPHERICAL, win, THETA_TEST, *_cold(win))
    x_ls, w_ls = _batch_least_squares(SPHERICAL, win, THETA_TEST)
    _close(res.x, x_ls, 1e-8)
    _close(res.w, w_ls, 1e-8)
    assert np.max(np.abs(x_ls[:, 6:9])) > 0.1  # the body rates are not trivially zero


@pytest.mark.slow
def test_kkt_and_costate_sign(flight_windows):
    """At the solution the KKT conditions of Lagr = J + sum lam_k^T (x_{k+1} - f_k) hold,
    checked by autodiff of the Lagrangian (no solver code): the costate sign is the documented
    one (with lam flipped they fail)."""
    win = take(flight_windows, 30)
    res = solve(win, THETA_TEST, *_cold(win))
    K, _, _ = kkt_reference(win, THETA_TEST, res.x, res.w, res.lam)
    tol = 1e-9 * (1.0 + float(res.kkt_scale))
    assert float(jnp.max(jnp.abs(K))) <= tol and float(res.kkt) <= tol
    assert np.all(res.steps[-2:] < 1e-12)
    K_flip, _, _ = kkt_reference(win, THETA_TEST, res.x, res.w, -res.lam)
    assert float(jnp.max(jnp.abs(K_flip))) > 1e3 * tol
    # The last point's stationarity: lam_{N-1} = -m_N H^T R_N (H x_N - y_N).
    wts = weight_schedule(THETA_TEST, N)
    H = measurement_matrix()
    last = -win.mask[-1] * H.T @ (wts.R[-1] * (H @ res.x[-1] - win.y[-1]))
    np.testing.assert_allclose(res.lam[-1], last, rtol=1e-7, atol=1e-12)
    assert float(jnp.max(jnp.abs(last))) > 1e-3  # the check is not vacuous


@pytest.mark.slow
def test_warm_start_converges_in_fewer_iterations(flight_windows):
    prev, win = take(flight_windows, 20), take(flight_windows, 21)
    sol_prev = solve(prev, THETA_TEST, *_cold(prev))
    x_warm = jnp.concatenate([sol_prev.x[1:], sol_prev.x[-1:]], 0)
    w_warm = jnp.concatenate([sol_prev.w[1:], jnp.zeros((1, 6))], 0)
    cold = solve(win, THETA_TEST, *_cold(win))
    warm = solve(win, THETA_TEST, x_warm, w_warm)
    n_cold = int(jnp.sum(cold.steps > 1e-10))
    n_warm = int(jnp.sum(warm.steps > 1e-10))
    assert n_warm < n_cold
    assert n_warm <= CFG.iterations  # the default iteration count is enough from a warm start
    np.testing.assert_allclose(warm.x, cold.x, atol=1e-12)


def test_masked_sample_changes_nothing(flight_windows):
    win = take(flight_windows, 30)
    win = win._replace(mask=win.mask.at[4].set(0.0))
    a = solve(win, THETA_TEST, *_cold(win))
    b = solve(win._replace(y=win.y.at[4].add(100.0)), THETA_TEST, *_cold(win))
    np.testing.assert_allclose(a.x, b.x, rtol=0, atol=1e-15)
    c = solve(win._replace(y=win.y.at[5].add(0.1)), THETA_TEST, *_cold(win))  # not masked
    assert float(jnp.max(jnp.abs(c.x - a.x))) > 1e-4


def test_all_but_one_sample_masked(flight_windows):
    win = take(flight_windows, 30)
    win = win._replace(mask=jnp.zeros(N + 1).at[N].set(1.0))
    res = solve(win, THETA_TEST, *_cold(win))
    assert np.all(np.isfinite(res.x))
    assert float(res.kkt) <= 1e-9 * (1.0 + float(res.kkt_scale))
    # Only the prior and one sample: the newest v, omega sit between the two.
    np.testing.assert_array_less(jnp.abs(res.x[-1, :3] - win.y[-1, :3]),
                                 jnp.abs(win.xbar[:3] - win.y[-1, :3]) + 0.5)


@pytest.mark.slow
def test_growing_window_equals_short_horizon(flight_windows):
    """Three packets in a 10-step window: the horizon-2 MHE on them, prior on the first one."""
    win = take(flight_windows, 2)  # the estimator's window after 3 packets
    np.testing.assert_array_equal(win.mask, np.r_[np.zeros(N - 2), np.ones(3)])
    np.testing.assert_array_equal(win.u.active, np.r_[np.zeros(N - 2), np.ones(2)])
    res = solve_params(SPHERICAL, win, THETA_TEST, *_cold(win))
    x_ls, _ = _batch_least_squares(SPHERICAL, win, THETA_TEST, n_pad=N - 2)
    _close(res.x[-3:], x_ls, 1e-8)
    np.testing.assert_allclose(res.x[:-3], jnp.tile(res.x[-3], (N - 2, 1)), atol=1e-15)


@pytest.mark.parametrize("field, value, match", [
    ("horizon", 0, "horizon = 0 must be an integer >= 1"),
    ("dt", -0.02, "dt = -0.02 must be a positive"),
    ("iterations", 0, "iterations = 0 must be an integer >= 1"),
    ("tol", float("nan"), "tol = nan must be a positive"),
])
def test_config_validation(field, value, match):
    with pytest.raises(ValueError, match=match):
        MHEConfig(**{field: value})
