"""The analytic sensitivity dxhat/dtheta (auxiliary MHE, Eqs. 10-16) against two independent
references: central finite differences of the solver, and implicit differentiation of the dense
KKT system (jax.jacfwd of the Lagrangian's gradient, one dense solve)."""

import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation._mhe_grad import _CHAIN_COLS, _ROT_COLS
from cnmhe.estimation._weights import I_GQ, I_GR, I_P, I_Q, I_R
from test_mhe_data import (
    THETA,
    N,
    fly,
    implicit,
    run_flight,
    sensitivity,
    solve,
    take,
)

BLOCKS = {"P": I_P, "gamma_r": slice(I_GR, I_GR + 1), "R": I_R,
          "gamma_q": slice(I_GQ, I_GQ + 1), "Q": I_Q}
# Forgetting factors far from 1 and a moderate arrival weight: every term of theta matters.
THETA_HARD = (THETA.at[12].set(0.5).at[18].set(0.6).at[I_P].multiply(0.05))


def block_errors(X, X_ref):
    """Relative error per block of theta (P, gamma_r, R, gamma_q, Q)."""
    X, X_ref = np.asarray(X), np.asarray(X_ref)
    return {k: np.linalg.norm(X[..., sl] - X_ref[..., sl]) / np.linalg.norm(X_ref[..., sl])
            for k, sl in BLOCKS.items()}


def finite_differences(win, theta, sol, rel=1e-5):
    """Central differences of the solved xhat, re-solved from the solution (tight)."""
    cols = []
    for i in range(theta.shape[0]):
        h = rel * float(theta[i])
        e = jnp.zeros_like(theta).at[i].set(h)
        xp = solve(win, theta + e, sol.x, sol.w).x
        xm = solve(win, theta - e, sol.x, sol.w).x
        cols.append((xp - xm) / (2 * h))
    return jnp.stack(cols, -1)


@pytest.fixture(scope="module")
def flight():
    return fly(40, [0.02, -0.015, 0.01], [2e-6, -1e-6, 1e-6], seed=1, sigma_v=0.05,
               sigma_omega=0.05, excite=2.0)


@pytest.fixture(scope="module")
def run_hard(flight):
    return run_flight(flight.meas, THETA_HARD)


def _cold(win):
    return jnp.tile(win.xbar, (N + 1, 1)), jnp.zeros((N, 6))


@pytest.mark.slow
@pytest.mark.parametrize("k", [17, 33])
def test_single_window_matches_fd_and_implicit(run_hard, k):
    win = take(run_hard[1][6], k)
    win = win._replace(X_bar=jnp.zeros_like(win.X_bar))  # a fixed prior: no chaining here
    sol = solve(win, THETA_HARD, *_cold(win))
    X = sensitivity(win, THETA_HARD, sol.x, sol.w, sol.lam)
    fd = finite_differences(win, THETA_HARD, sol)
    imp = implicit(win, THETA_HARD, sol.x, sol.w, sol.lam)
    for name, err in block_errors(X, fd).items():
        assert err < 1e-5, (name, err)
    for name, err in block_errors(X, imp).items():
        assert err < 1e-6, (name, err)


@pytest.mark.slow
def test_arrival_cost_derivative_enters_as_a_prior(run_hard):
    """A window with a theta-dependent prior (X_bar != 0): -P X_bar in L^x theta at k = 0."""
    win = take(run_hard[1][6], 25)
    rng = np.random.default_rng(3)
    # A previous window's sensitivity has the model's block structure: a chain's states depend
    # only on the chain's weights, the rotational block only on its own.
    structure = np.zeros((12, 25))
    for i, cols in enumerate(_CHAIN_COLS):
        structure[np.ix_([i, 3 + i], cols)] = 1.0
    structure[[0, 3], 13] = 0.0  # chain x has no free R (R11 is fixed)
    structure[np.ix_(range(6, 12), _ROT_COLS)] = 1.0
    X_bar = rng.normal(size=(12, 25)) * 1e-3 / np.asarray(THETA_HARD)[None, :] * structure
    X_bar = jnp.asarray(X_bar)
    win = win._replace(X_bar=X_bar)
    sol = solve(win, THETA_HARD, *_cold(win))
    X = sensitivity(win, THETA_HARD, sol.x, sol.w, sol.lam)
    imp = implicit(win, THETA_HARD, sol.x, sol.w, sol.lam)
    for name, err in block_errors(X, imp).items():
        assert err < 1e-6, (name, err)
    X0 = sensitivity(win._replace(X_bar=jnp.zeros_like(X_bar)), THETA_HARD, sol.x, sol.w, sol.lam)
    assert max(block_errors(X0, imp).values()) > 1e-2  # the prior's derivative matters here


@pytest.mark.slow
def test_window_sequence_matches_fd(flight, run_hard):
    """Through 41 windows the chained X_bar makes the newest window's X the total derivative."""
    X = run_hard[1][5][-1]
    rel = 1e-5
    cols = []
    for i in range(25):
        h = rel * float(THETA_HARD[i])
        e = jnp.zeros(25).at[i].set(h)
        xp = run_flight(flight.meas, THETA_HARD + e)[1][4][-1]
        xm = run_flight(flight.meas, THETA_HARD - e)[1][4][-1]
        cols.append((xp - xm) / (2 * h))
    fd = jnp.stack(cols, -1)
    assert bool(jnp.all(run_hard[1][3][N + 1:]))  # every window converged
    for name, err in block_errors(X, fd).items():
        assert err < 1e-5, (name, err)
    # Without the previous window's sensitivity (X_bar = 0) the derivative is far off.
    win = take(run_hard[1][6], 40)
    xhat = run_hard[1][4][-1]
    sol = solve(win, THETA_HARD, xhat, jnp.zeros((N, 6)))
    X0 = sensitivity(win._replace(X_bar=jnp.zeros_like(win.X_bar)), THETA_HARD, sol.x, sol.w,
                     sol.lam)
    assert max(block_errors(X0, fd).values()) > 1e-2


@pytest.mark.slow
def test_flipped_costate_sign_breaks_agreement(run_hard):
    """The lambda^T d2f term has teeth: with the costates' sign flipped the check fails."""
    win = take(run_hard[1][6], 33)
    win = win._replace(X_bar=jnp.zeros_like(win.X_bar))
    sol = solve(win, THETA_HARD, *_cold(win))
    imp = implicit(win, THETA_HARD, sol.x, sol.w, sol.lam)
    good = block_errors(sensitivity(win, THETA_HARD, sol.x, sol.w, sol.lam), imp)
    bad = block_errors(sensitivity(win, THETA_HARD, sol.x, sol.w, -sol.lam), imp)
    assert max(good.values()) < 1e-6
    assert max(bad.values()) > 1e-4, bad
