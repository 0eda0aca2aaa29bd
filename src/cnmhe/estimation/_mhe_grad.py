"""Analytic sensitivity dxhat_k/dtheta of the MHE solution: the auxiliary MHE (Eqs. 10-16).

Differentiating the KKT conditions of the window (sign convention of `_mhe_solver.py`:
Lagr = J + sum lam_k^T (x_{k+1} - f_k)) with respect to theta gives the KKT conditions of a
linear-quadratic problem in X_k = dx_k/dtheta (12, 25) and W_k = dw_k/dtheta (6, 25), with the
second derivatives of the per-step Lagrangian L_k = J_k - lam_k^T f_k + lam_{k-1}^T x_k at the
solution:

    L^xx_k = m_k H^T R_k H - d2(lam_k^T f_k)/dx2,    L^xx_N = m_N H^T R_N H,
    L^xw_k = -d2(lam_k^T f_k)/dx dw,                 L^ww_k = Q_k - d2(lam_k^T f_k)/dw2,
    L^x theta_k = m_k H^T diag(H x_k - y_k) dR_k/dtheta,   L^w theta_k = diag(w_k) dQ_k/dtheta,

and the arrival cost: at k = 0, 1/2 |x_0 - xbar|_P^2 adds P to L^xx_0 and
diag(x_0 - xbar) dP/dtheta - P X_bar to L^x theta_0, where X_bar = d xbar/dtheta is the previous
window's sensitivity at this window's first point. The P and -P X_bar parts are the Gaussian
prior of the paper's Eq. 10 (covariance P^-1, mean X_bar), so they enter there rather than in
L^xx_0 and L^x theta_0. The lam^T d2f terms come only from omega x J omega; with the costate sign
flipped they would enter with the wrong sign and the gradient would be silently wrong (a test
checks this). The LQ problem is solved by `auxiliary_mhe` (Eqs. 10-16) on the model's two
decoupled 6-state blocks at once (every cross-block second derivative is zero, see
`_mhe_model.py`), so the linear solves are 6 x 6 and 3 x 3.
"""

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.estimation._mhe_kalman import auxiliary_mhe
from cnmhe.estimation._mhe_model import (
    BX,
    ModelParams,
    as_blocks,
    block_costate_hessian,
    block_jacobians,
    from_blocks,
    measure,
)
from cnmhe.estimation._mhe_solver import MHEWindow
from cnmhe.estimation._weights import weight_schedule


def window_sensitivity(params: ModelParams, dt: float, window: MHEWindow,
                       theta: Float[Array, "25"], x: Float[Array, "n1 12"],
                       w: Float[Array, "n 6"], lam: Float[Array, "n 12"], horizon: int,
                       r11: float, eps: float, full: bool = False):
    """dx_k/dtheta (N+1, 12, 25) at the solution (x, w, lam) of `window` for weights theta.

    Args:
        params, dt: the model (as for the solver).
        window: the problem data, including X_bar = d xbar / dtheta (12, 25).
        theta: (25,) the weights the window was solved with.
        x, w, lam: the solver's solution; it must be converged (the derivation assumes the KKT
            conditions hold).
        horizon, r11, eps: the weight schedule's settings (static).
        full: also return W = dw/dtheta (N, 6, 25) and the costates' derivative (N, 12, 25).
    """
    wts = weight_schedule(theta, horizon, r11, eps)
    dwts = jax.jacfwd(weight_schedule)(theta, horizon, r11, eps)
    u = window.u

    # Per block (leading axis 2): F (N, 6, 6), G (N, 6, 3), lam^T d2f (N, 9, 9).
    F, G = jax.vmap(block_jacobians, (None, 0, 0, 0, None))(params, x[:-1], u, w, dt)
    hess = jax.vmap(block_costate_hessian, (None, 0, 0, 0, 0, None))(params, x[:-1], u, w, lam,
                                                                      dt)
    F, G, hess = (jnp.moveaxis(t, 1, 0) for t in (F, G, hess))

    mR = window.mask[:, None] * wts.R  # (N+1, 6): the v and omega weights
    zeros = jnp.zeros(mR.shape[:-1] + (BX // 2,), x.dtype)
    s = jnp.stack([jnp.concatenate([mR[:, :3], zeros], -1),
                   jnp.concatenate([mR[:, 3:], zeros], -1)])
    A = jax.vmap(jax.vmap(jnp.diag))(s).at[:, :-1].add(-hess[:, :, :BX, :BX])
    B = -hess[:, :, :BX, BX:]
    D = jax.vmap(jax.vmap(jnp.diag))(as_blocks(wts.Q)) - hess[:, :, BX:, BX:]

    # L^x theta (N+1, 12, 25): measurement terms at v and omega, the arrival cost at k = 0.
    r = window.mask[:, None] * (measure(x) - window.y)  # (N+1, 6)
    a_meas = r[:, :, None] * dwts.R  # (N+1, 6, 25) in measurement order [v, omega]
    a_zero = jnp.zeros_like(a_meas[:, :3])
    a = jnp.concatenate([a_meas[:, :3], a_zero, a_meas[:, 3:], a_zero], 1)
    a = a.at[0].add((x[0] - window.xbar)[:, None] * dwts.P)
    b = w[:, :, None] * dwts.Q  # L^w theta (N, 6, 25)

    prior_cov = jax.vmap(jnp.diag)(as_blocks(1.0 / wts.P))
    X, W, Lam = jax.vmap(auxiliary_mhe)(prior_cov, as_blocks(window.X_bar, 0), A, B, D,
                                        as_blocks(a, 1), as_blocks(b, 1), F, G)
    X = from_blocks(X, 1)
    return (X, from_blocks(W, 1), from_blocks(Lam, 1)) if full else X
