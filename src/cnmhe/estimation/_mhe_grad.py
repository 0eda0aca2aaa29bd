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
checks this). The model decouples exactly (see `_mhe_model.py`): each translational chain
(v_i, d_f,i) depends only on its own weights (P of its two states, gamma_r, R of v_i, gamma_q,
Q of d_f,i) and the rotational block (omega, d_t) only on its 14; every other derivative is
exactly zero. So `auxiliary_mhe` (Eqs. 10-16) runs on the three chains (2 x 2, 6 columns) and
the rotational block (6 x 6, 14 columns) instead of 12 x 12 with 25 columns, and the columns
are scattered back into X (N+1, 12, 25).
"""

from typing import Literal, overload

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.estimation._mhe_kalman import auxiliary_mhe
from cnmhe.estimation._mhe_model import (
    ModelParams,
    measure,
    merge_state,
    split_state,
    trans_jacobians,
)
from cnmhe.estimation._mhe_rot import rot_costate_hessian, rot_jacobians
from cnmhe.estimation._mhe_solver import MHEWindow
from cnmhe.estimation._weights import schedule_jacobian, weight_schedule

_diag = jnp.vectorize(jnp.diag, signature="(n)->(n,n)")
# Columns of theta that move each block (layout: `_weights.py`). Chain 0 (v_x) has no free R
# (R11 is fixed); it gets R[v_y]'s column, whose derivative is exactly zero there.
_CHAIN_COLS = tuple((i, 3 + i, 12, 13 + max(i - 1, 0), 18, 19 + i) for i in range(3))
_ROT_COLS = (6, 7, 8, 9, 10, 11, 12, 15, 16, 17, 18, 22, 23, 24)


def _cols(m: Array, cols: tuple[int, ...]) -> Array:
    """m[..., cols] for static cols, by slices rather than a gather (and `_spread` rather
    than a scatter), which XLA:CPU runs as loops over their indices: the batched gradient
    is about 7 % faster so, with the same numbers to the bit."""
    return jnp.stack([m[..., c] for c in cols], -1)


def _spread(m: Array, cols: tuple[int, ...], n: int) -> Array:
    """The (..., n) array with m's last axis in columns `cols` (distinct) and zeros elsewhere."""
    zero = jnp.zeros_like(m[..., 0])
    return jnp.stack([m[..., cols.index(c)] if c in cols else zero for c in range(n)], -1)


Sensitivity = Float[Array, "n1 12 25"]
# With full=True, also the rotational block's dw_t/dtheta and its costates' derivative.
SensitivityParts = tuple[Sensitivity, Float[Array, "n 3 14"], Float[Array, "n 6 14"]]


@overload
def window_sensitivity(params: ModelParams, dt: float, window: MHEWindow,
                       theta: Float[Array, "25"], x: Float[Array, "n1 12"],
                       w: Float[Array, "n 6"], lam: Float[Array, "n 12"], horizon: int,
                       r11: float, eps: float, full: Literal[False] = False) -> Sensitivity: ...
@overload
def window_sensitivity(params: ModelParams, dt: float, window: MHEWindow,
                       theta: Float[Array, "25"], x: Float[Array, "n1 12"],
                       w: Float[Array, "n 6"], lam: Float[Array, "n 12"], horizon: int,
                       r11: float, eps: float, full: Literal[True]) -> SensitivityParts: ...
def window_sensitivity(params: ModelParams, dt: float, window: MHEWindow,
                       theta: Float[Array, "25"], x: Float[Array, "n1 12"],
                       w: Float[Array, "n 6"], lam: Float[Array, "n 12"], horizon: int,
                       r11: float, eps: float, full: bool = False
                       ) -> Sensitivity | SensitivityParts:
    """dx_k/dtheta (N+1, 12, 25) at the solution (x, w, lam) of `window` for weights theta.

    Args:
        params, dt: the model (as for the solver).
        window: the problem data, including X_bar = d xbar / dtheta (12, 25), a previous
            window's output of this function: it has the block structure (a chain's rows are
            zero outside the chain's columns, the rotational rows outside theirs), which is
            assumed, not checked.
        theta: (25,) the weights the window was solved with.
        x, w, lam: the solver's solution; it must be converged (the derivation assumes the KKT
            conditions hold).
        horizon, r11, eps: the weight schedule's settings (static).
        full: also return the rotational block's dw_t/dtheta (N, 3, 14) and its costates'
            derivative (N, 6, 14) (columns `_ROT_COLS`), for tests.
    """
    wts = weight_schedule(theta, horizon, r11, eps)
    dwts = schedule_jacobian(theta, horizon, r11, eps)
    u = window.u

    # L^x theta (N+1, 12, 25): measurement terms at v and omega, the arrival cost at k = 0.
    r = window.mask[:, None] * (measure(x) - window.y)  # (N+1, 6)
    a_meas = r[:, :, None] * dwts.R  # (N+1, 6, 25) in measurement order [v, omega]
    a_zero = jnp.zeros_like(a_meas[:, :3])
    a = jnp.concatenate([a_meas[:, :3], a_zero, a_meas[:, 3:], a_zero], 1)
    a = a.at[0].add((x[0] - window.xbar)[:, None] * dwts.P)
    b = w[:, :, None] * dwts.Q  # L^w theta (N, 6, 25)
    mR = window.mask[:, None] * wts.R
    s = mR[:, :3].T[..., None] * jnp.array([1.0, 0.0])  # (3, N+1, 2): weight of v_i only
    s_r = jnp.concatenate([mR[:, 3:], jnp.zeros_like(mR[:, 3:])], -1)  # (N+1, 6)

    # Translational chains (linear): no second-order terms, L^xw = 0, L^ww = Q. Each chain's
    # rows of a, b and X_bar, in its own columns.
    F_t, G_t = jax.vmap(trans_jacobians, (None, 0, None))(params, u.active, dt)
    chains = lambda m: jnp.stack([_cols(m[i], c) for i, c in enumerate(_CHAIN_COLS)])
    a_t = chains(split_state(a, axis=1)[0])  # (3, N+1, 2, 6)
    b_t = chains(jnp.moveaxis(b[:, :3, None], 1, 0))  # (3, N, 1, 6)
    Xbar_t = chains(split_state(window.X_bar, axis=0)[0])  # (3, 2, 6)
    cov_t = _diag(1.0 / split_state(wts.P)[0])  # (3, 2, 2)
    Q_t = wts.Q[:, :3].T[..., None, None]  # (3, N, 1, 1)
    B_t = jnp.zeros(G_t.shape[:-2] + (2, 1), x.dtype)
    aux_t = jax.vmap(auxiliary_mhe, (0, 0, 0, None, 0, 0, 0, None, None))
    X_t = aux_t(cov_t, Xbar_t, _diag(s), B_t, Q_t, a_t, b_t, F_t, G_t)[0]

    # Rotational block: L^zz_k = diag(m R, Q) - d2(lam^T f)/dz2 (the lambda^T d2f term).
    xr, wr, lr = x[:, 6:], w[:, 3:], lam[:, 6:]
    F_r, G_r = jax.vmap(rot_jacobians, (None, 0, 0, 0, None))(params, xr[:-1], u, wr, dt)
    hess = jax.vmap(rot_costate_hessian, (None, 0, 0, 0, 0, None))(params, xr[:-1], u, wr, lr,
                                                                    dt)
    A_r = _diag(s_r).at[:-1].add(-hess[:, :6, :6])
    D_r = _diag(wts.Q[:, 3:]) - hess[:, 6:, 6:]
    X_r, W_r, L_r = auxiliary_mhe(jnp.diag(1.0 / wts.P[6:]), _cols(window.X_bar[6:], _ROT_COLS),
                                  A_r, -hess[:, :6, 6:], D_r, _cols(a[:, 6:], _ROT_COLS),
                                  _cols(b[:, 3:], _ROT_COLS), F_r, G_r)

    n = theta.shape[0]
    X_t = jnp.stack([_spread(X_t[i], c, n) for i, c in enumerate(_CHAIN_COLS)])
    X = merge_state(X_t, _spread(X_r, _ROT_COLS, n), axis=1)
    if not full:
        return X
    return X, W_r, L_r
