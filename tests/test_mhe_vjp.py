"""The MHE solve's custom derivative (`_mhe_vjp.py`) against central finite differences of the
tight solver, for theta and every input of the window, and the two routes to the theta cotangent
(the one-column adjoint, the auxiliary MHE's 25-column X) against each other."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation._mhe_vjp import solve_mhe
from test_mhe_data import CFG, DT, MODEL, THETA, N, fly, quick_jit, run_flight, solve, take

THETA_HARD = THETA.at[12].set(0.5).at[18].set(0.6)
FIELDS = ("theta", "y", "f", "M_b", "R_wb", "xbar")


@pytest.fixture(scope="module")
def problem():
    fl = fly(40, [0.02, -0.015, 0.01], [2e-6, -1e-6, 1e-6], seed=1, sigma_v=0.05,
             sigma_omega=0.05, excite=2.0)
    _, out = run_flight(fl.meas, THETA_HARD)
    win = take(out[6], 30)._replace(X_bar=jnp.zeros((12, 25)))
    sol = solve(win, THETA_HARD, take(out[4], 30), jnp.zeros((N, 6)))
    cot = jax.random.normal(jax.random.PRNGKey(3), (N + 1, 12))
    return win, sol, cot


def _args(win):
    return (THETA_HARD, win.y, win.u.f, win.u.M_b, win.u.R_wb, win.xbar)


def _window(win, y, f, M_b, R_wb, xbar):
    return win._replace(y=y, u=win.u._replace(f=f, M_b=M_b, R_wb=R_wb), xbar=xbar)


def _grads(problem, route):
    win, sol, cot = problem

    @quick_jit
    def grads(*args):
        def f(theta, *data):
            r = solve_mhe(MODEL, DT, _window(win, *data), theta, sol.x, sol.w, horizon=N,
                          r11=CFG.r11, eps=CFG.eps, iterations=3, theta_route=route)
            return jnp.sum(r.x * cot)
        return jax.grad(f, argnums=tuple(range(6)))(*args)

    return grads(*_args(win))


@pytest.fixture(scope="module")
def vjp(problem):
    return _grads(problem, "adjoint")


@pytest.mark.slow
@pytest.mark.parametrize("i", range(6), ids=FIELDS)
def test_vjp_matches_finite_differences(problem, vjp, i):
    """Every cotangent within 1e-6 relative of central differences of the 8-iteration solve
    (12 sampled entries per field; the R_wb perturbation leaves SO(3), hence its looser 1e-5)."""
    win, sol, cot = problem
    args = _args(win)

    def value(*a):
        return float(jnp.sum(solve(_window(win, *a[1:]), a[0], sol.x, sol.w).x * cot))

    a = np.asarray(args[i])
    picks = np.random.default_rng(i).choice(a.size, size=min(12, a.size), replace=False)
    got = np.asarray(vjp[i]).ravel()[picks]
    fd = []
    for j in picks:
        h = 1e-6 * max(abs(a.flat[j]), 1e-3)
        e = np.zeros(a.size)
        e[j] = h
        plus, minus = list(args), list(args)
        plus[i], minus[i] = a + e.reshape(a.shape), a - e.reshape(a.shape)
        fd.append((value(*plus) - value(*minus)) / (2 * h))
    fd = np.asarray(fd)
    tol = 1e-5 if FIELDS[i] == "R_wb" else 1e-6
    assert np.linalg.norm(got - fd) <= tol * np.linalg.norm(fd)
    assert np.linalg.norm(fd) > 0


@pytest.mark.slow
def test_theta_cotangent_two_routes_agree(problem, vjp):
    """-mu^T dg/dtheta (one adjoint column, the default) equals x_bar . X (the auxiliary MHE's
    Eqs. 10-16, 25 columns); the data's cotangents do not depend on the route."""
    sens = _grads(problem, "sensitivity")
    scale = float(jnp.max(jnp.abs(sens[0])))
    assert scale > 0
    np.testing.assert_allclose(np.asarray(vjp[0]), np.asarray(sens[0]), rtol=1e-9,
                               atol=1e-12 * scale)
    for got, ref in zip(vjp[1:], sens[1:], strict=True):
        np.testing.assert_array_equal(np.asarray(got), np.asarray(ref))


@pytest.mark.slow
def test_forward_is_the_solver(problem):
    """Forward, solve_mhe is solve_window with the same schedule (to rounding: another
    compiled program)."""
    win, sol, _ = problem
    r = solve_mhe(MODEL, DT, win, THETA_HARD, sol.x, sol.w, horizon=N, r11=CFG.r11,
                  eps=CFG.eps, iterations=8)
    ref = solve(win, THETA_HARD, sol.x, sol.w)
    np.testing.assert_allclose(np.asarray(r.x), np.asarray(ref.x), rtol=1e-12, atol=1e-15)
