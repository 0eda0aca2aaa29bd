"""The window's solve as a differentiable function whose derivative is the KKT recursion.

`solve_mhe` returns what `solve_window` returns; under `jax.grad` (a closed-loop loss
differentiated through the estimator) its custom VJP never differentiates the Gauss-Newton
iterations. At the optimum z* = (x, w, lam) the KKT conditions g(z*, p) = 0 hold, with
g = dLagr/dz and p the problem's data (theta, the measurements y, the transition inputs u and
the arrival prior xbar). For a cotangent xbar_c of x:

- theta, y, u, xbar: implicit differentiation by one adjoint solve. K = dg/dz (the
  Lagrangian's Hessian, symmetric) gives dz/dp = -K^-1 dg/dp, so the cotangent of p is
  -mu^T dg/dp with K mu = (xbar_c, 0, 0). K mu = rhs is the KKT system of the same
  linear-quadratic problem as the paper's auxiliary MHE (Eqs. 10-16) with the linear term
  a = -xbar_c: one right-hand column instead of the 25 of X = dx/dtheta, solved by the same
  recursion (`auxiliary_mhe`) on the three chains and the rotational block, so each step's
  matrices are factorised once for all of the data's cotangents. mu^T dg/dp = d/dp
  <dLagr/dz (z*, p), mu> is one forward-over-reverse derivative of the Lagrangian
  (`lagrangian`), cheap because it is written directly.
- theta by the sensitivity (`theta_route="sensitivity"`): xbar_c . X with X the auxiliary
  MHE's dx/dtheta (`window_sensitivity`, 25 columns) taken with X_bar = 0, since the previous
  window's part of d xbar/dtheta reaches theta through xbar's own cotangent. It is the same
  number (a test checks) at 1.8-2.2 times the cost batched (`benchmarks/bench_mhe.py`); it was
  the route until 2026-12 and is kept as the cross-check and the benchmark's "before".

Dropped, on purpose: the cotangents of w, lam and the solver's diagnostics (w reaches only the
next step's warm start and lam only the sensitivity, neither of which moves the optimum), and
the cotangents of the warm start (x_init, w_init): the optimum does not depend on where the
iterations began. The derivative is therefore exact at a converged solve; a window whose solve
was not finite passes no derivative at all (zeros, never NaN).
"""

from __future__ import annotations

from functools import partial
from typing import Literal, cast

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.estimation._mhe_grad import window_sensitivity
from cnmhe.estimation._mhe_kalman import auxiliary_mhe
from cnmhe.estimation._mhe_model import (
    ModelParams,
    TransitionInputs,
    merge_state,
    split_state,
    trans_jacobians,
)
from cnmhe.estimation._mhe_rot import rot_costate_hessian, rot_jacobians
from cnmhe.estimation._mhe_solver import MHEWindow, SolverResult, lagrangian, solve_window
from cnmhe.estimation._weights import MHEWeights, weight_schedule

_diag = jnp.vectorize(jnp.diag, signature="(n)->(n,n)")


def kkt_adjoint(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
                x: Float[Array, "n1 12"], w: Float[Array, "n 6"], lam: Float[Array, "n 12"],
                rhs: Float[Array, "n1 12"]):
    """mu = K^-1 (rhs, 0, 0) at the converged solution (x, w, lam): (mu_x, mu_w, mu_lam).

    The linear-quadratic problem with the Lagrangian's Hessian and the linear term -rhs on x,
    no term on w and a zero prior mean, solved chain by chain and on the rotational block by
    `auxiliary_mhe` with one right-hand column.
    """
    u = window.u
    N = w.shape[0]
    mR = window.mask[:, None] * weights.R
    # Translational chains: L^xx = diag(m R on v_i, 0), no second-order terms, L^ww = Q.
    F_t, G_t = jax.vmap(trans_jacobians, (None, 0, None))(params, u.active, dt)
    s_t = mR[:, :3].T[..., None] * jnp.array([1.0, 0.0])  # (3, N+1, 2)
    a_t = -split_state(rhs, axis=1)[0][..., None]  # (3, N+1, 2, 1)
    cov_t = _diag(1.0 / split_state(weights.P)[0])  # (3, 2, 2)
    Q_t = weights.Q[:, :3].T[..., None, None]  # (3, N, 1, 1)
    zeros_t = (jnp.zeros((3, 2, 1)), jnp.zeros((3, N, 2, 1)), jnp.zeros((3, N, 1, 1)))
    aux_t = jax.vmap(auxiliary_mhe, (0, 0, 0, 0, 0, 0, 0, None, None))
    X_t, W_t, L_t = aux_t(cov_t, zeros_t[0], _diag(s_t), zeros_t[1], Q_t, a_t, zeros_t[2],
                          F_t, G_t)
    # Rotational block: L^zz = diag(m R, 0) + d(prior) - d2(lam^T f)/dz2.
    xr, wr, lr = x[:, 6:], w[:, 3:], lam[:, 6:]
    F_r, G_r = jax.vmap(rot_jacobians, (None, 0, 0, 0, None))(params, xr[:-1], u, wr, dt)
    hess = jax.vmap(rot_costate_hessian, (None, 0, 0, 0, 0, None))(params, xr[:-1], u, wr, lr,
                                                                    dt)
    s_r = jnp.concatenate([mR[:, 3:], jnp.zeros_like(mR[:, 3:])], -1)
    A_r = _diag(s_r).at[:-1].add(-hess[:, :6, :6])
    D_r = _diag(weights.Q[:, 3:]) - hess[:, 6:, 6:]
    X_r, W_r, L_r = auxiliary_mhe(jnp.diag(1.0 / weights.P[6:]), jnp.zeros((6, 1)), A_r,
                                  -hess[:, :6, 6:], D_r, -rhs[:, 6:, None],
                                  jnp.zeros((N, 3, 1)), F_r, G_r)
    mu_x = merge_state(X_t[..., 0], X_r[..., 0], axis=1)
    mu_lam = merge_state(L_t[..., 0], L_r[..., 0], axis=1)
    mu_w = jnp.concatenate([W_t[:, :, 0, 0].T, W_r[..., 0]], -1)
    return mu_x, mu_w, mu_lam


def _data_pullback(params, dt, horizon, r11, eps, theta, y, mask, u, xbar, z, mu):
    """-(dg/dp)^T mu for p = (theta, y, u, xbar): minus the gradient of <dLagr/dz, mu>."""
    def phi(theta, y, u, xbar):
        weights = weight_schedule(theta, horizon, r11, eps)
        window = MHEWindow(y, mask, u, xbar, jnp.zeros((12, theta.shape[0]), y.dtype))
        lagr = lambda x, w, lam: lagrangian(params, dt, window, weights, x, w, lam)
        return jax.jvp(lagr, z, mu)[1]

    grads = jax.grad(phi, argnums=(0, 1, 2, 3))(theta, y, u, xbar)
    return jax.tree.map(jnp.negative, grads)


ThetaRoute = Literal["adjoint", "sensitivity"]
THETA_ROUTES: tuple[ThetaRoute, ...] = ("adjoint", "sensitivity")


@partial(jax.custom_vjp, nondiff_argnums=(0, 1, 2, 3, 4, 5))
def _solve(dt: float, horizon: int, r11: float, eps: float, iterations: int, route: ThetaRoute,
           params: ModelParams, theta, y, mask, u: TransitionInputs, xbar, x_init, w_init
           ) -> SolverResult:
    weights = weight_schedule(theta, horizon, r11, eps)
    window = MHEWindow(y, mask, u, xbar, jnp.zeros((12, theta.shape[0]), y.dtype))
    return solve_window(params, dt, window, weights, x_init, w_init, iterations)


def _solve_fwd(dt, horizon, r11, eps, iterations, route, params, theta, y, mask, u, xbar,
               x_init, w_init):
    res = cast(SolverResult, _solve(dt, horizon, r11, eps, iterations, route, params, theta, y,
                                     mask, u, xbar, x_init, w_init))
    return res, (params, theta, y, mask, u, xbar, x_init, w_init, res.x, res.w, res.lam)


def _solve_bwd(dt, horizon, r11, eps, iterations, route, saved, ct: SolverResult):
    params, theta, y, mask, u, xbar, x_init, w_init, x, w, lam = saved
    finite = (jnp.all(jnp.isfinite(x)) & jnp.all(jnp.isfinite(w))
              & jnp.all(jnp.isfinite(lam)))
    x_c = jnp.where(finite, ct.x, 0.0)
    x, w, lam = (jnp.where(finite, a, 0.0) for a in (x, w, lam))
    weights = weight_schedule(theta, horizon, r11, eps)
    window = MHEWindow(y, mask, u, xbar, jnp.zeros((12, theta.shape[0]), y.dtype))
    # One adjoint solve, then -(dg/dp)^T mu for theta and the data together.
    mu = kkt_adjoint(params, dt, window, weights, x, w, lam, x_c)
    theta_c, y_c, u_c, xbar_c = _data_pullback(params, dt, horizon, r11, eps, theta, y, mask,
                                               u, xbar, (x, w, lam), mu)
    if route == "sensitivity":  # the auxiliary MHE's X, prior sensitivity zero (docstring)
        X = window_sensitivity(params, dt, window, theta, x, w, lam, horizon, r11, eps)
        theta_c = jnp.einsum("ki,kij->j", x_c, X)
    guard = lambda a: jnp.where(finite & jnp.all(jnp.isfinite(a)), a, 0.0)
    zeros = lambda t: jax.tree.map(jnp.zeros_like, t)
    return (zeros(params), guard(theta_c), guard(y_c), jnp.zeros_like(mask),
            jax.tree.map(guard, u_c), guard(xbar_c), jnp.zeros_like(x_init),
            jnp.zeros_like(w_init))


_solve.defvjp(_solve_fwd, _solve_bwd)


def solve_mhe(params: ModelParams, dt: float, window: MHEWindow, theta: Float[Array, "25"],
              x_init: Float[Array, "n1 12"], w_init: Float[Array, "n 6"], *, horizon: int,
              r11: float, eps: float, iterations: int, theta_route: ThetaRoute = "adjoint"
              ) -> SolverResult:
    """`solve_window` with the weights of theta, differentiable in theta, y, u and xbar.

    Forward it is exactly `solve_window(params, dt, window, weight_schedule(theta, ...), ...)`
    (window.X_bar is not used by the solve); its derivative is the KKT recursion (module
    docstring), not the iterations'. `theta_route` (static) picks how the backward pass gets
    theta's cotangent: "adjoint" (one column, the default) or "sensitivity" (the auxiliary
    MHE's 25 columns, the same number: a cross-check).
    """
    if theta_route not in THETA_ROUTES:
        raise ValueError(f"theta_route must be one of {THETA_ROUTES}, not {theta_route!r}")
    return cast(SolverResult, _solve(dt, horizon, r11, eps, iterations, theta_route, params,
                                     theta, window.y, window.mask, window.u, window.xbar,
                                     x_init, w_init))

