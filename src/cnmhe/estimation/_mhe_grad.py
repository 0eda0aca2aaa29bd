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
checks this). The LQ problem is solved by `auxiliary_mhe` (Eqs. 10-16) separately on the
model's three translational chains and its rotational block (every cross second derivative is
zero, see `_mhe_model.py`), so the factorisations are at most 6 x 6.
"""

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.estimation._mhe_kalman import auxiliary_mhe
from cnmhe.estimation._mhe_model import (
    ModelParams,
    measure,
    merge_noise,
    merge_state,
    rot_costate_hessian,
    rot_jacobians,
    split_noise,
    split_state,
    trans_jacobians,
)
from cnmhe.estimation._mhe_solver import MHEWindow
from cnmhe.estimation._weights import weight_schedule

_diag = jnp.vectorize(jnp.diag, signature="(n)->(n,n)")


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

    # L^x theta (N+1, 12, 25): measurement terms at v and omega, the arrival cost at k = 0.
    r = window.mask[:, None] * (measure(x) - window.y)  # (N+1, 6)
    a_meas = r[:, :, None] * dwts.R  # (N+1, 6, 25) in measurement order [v, omega]
    a_zero = jnp.zeros_like(a_meas[:, :3])
    a = jnp.concatenate([a_meas[:, :3], a_zero, a_meas[:, 3:], a_zero], 1)
    a = a.at[0].add((x[0] - window.xbar)[:, None] * dwts.P)
    b = w[:, :, None] * dwts.Q  # L^w theta (N, 6, 25)
    a_t, a_r = split_state(a, 1)
    b_t, b_r = split_noise(b, 1)
    Xbar_t, Xbar_r = split_state(window.X_bar, 0)
    cov_t, cov_r = split_state(1.0 / wts.P)
    Q_t, Q_r = split_noise(wts.Q)
    mR = window.mask[:, None] * wts.R
    zero = jnp.zeros_like(mR[:, :3])

    # Translational chains (linear): no second-order terms, L^xw = 0, L^ww = Q.
    F_t, G_t = jax.vmap(trans_jacobians, (None, 0, None))(params, u.active, dt)
    A_t = _diag(jnp.stack([mR[:, :3].T, zero.T], -1))
    B_t = jnp.zeros(G_t.shape[:-2] + (2, 1), x.dtype)
    aux_t = jax.vmap(auxiliary_mhe, (0, 0, 0, None, 0, 0, 0, None, None))
    X_t, W_t, L_t = aux_t(_diag(cov_t), Xbar_t, A_t, B_t, Q_t[..., None], a_t, b_t, F_t, G_t)

    # Rotational block: L^zz_k = diag(m R, Q) - d2(lam^T f)/dz2 (the lambda^T d2f term).
    xr, wr, lr = x[:, 6:], w[:, 3:], lam[:, 6:]
    F_r, G_r = jax.vmap(rot_jacobians, (None, 0, 0, 0, None))(params, xr[:-1], u, wr, dt)
    hess = jax.vmap(rot_costate_hessian, (None, 0, 0, 0, 0, None))(params, xr[:-1], u, wr, lr,
                                                                    dt)
    A_r = _diag(jnp.concatenate([mR[:, 3:], zero], -1)).at[:-1].add(-hess[:, :6, :6])
    B_r = -hess[:, :6, 6:]
    D_r = _diag(Q_r) - hess[:, 6:, 6:]
    X_r, W_r, L_r = auxiliary_mhe(_diag(cov_r), Xbar_r, A_r, B_r, D_r, a_r, b_r, F_r, G_r)

    X = merge_state(X_t, X_r, 1)
    if not full:
        return X
    return X, merge_noise(W_t, W_r, 1), merge_state(L_t, L_r, 1)
