"""The MHE of Eqs. 1-2 over one window, solved by Gauss-Newton through a Kalman smoother.

For the window's N + 1 points k = 0..N and N transitions,

    J = 1/2 |x_0 - xbar|^2_P + 1/2 sum_{k=0}^{N} m_k |y_k - H x_k|^2_{R_k}
        + 1/2 sum_{k=0}^{N-1} |w_k|^2_{Q_k},    s.t.  x_{k+1} = f(x_k, u_k, w_k),

with m_k in {0, 1} masking missing measurements. Lagrangian and costate sign convention:

    Lagr = J + sum_{k=0}^{N-1} lam_k^T (x_{k+1} - f(x_k, u_k, w_k)),

so that the stationarity conditions read Q_k w_k = G_k^T lam_k, lam_{N-1} = -m_N H^T R_N (H x_N
- y_N) and lam_{k-1} = F_k^T lam_k - m_k H^T R_k (H x_k - y_k) (per step this is the notes'
L_k = J_k - lam_k^T f_k + lam_{k-1}^T x_k). The gradient (`_mhe_grad.py`) relies on this sign.

Each Gauss-Newton iteration linearises f at the current (x, w) (multiple shooting: the defects
c_k = f(x_k, w_k) - x_{k+1} are allowed and closed by the step), keeps the cost exact (it is
quadratic) and solves the linear-quadratic step by `smoother_rw` (`_mhe_kalman.py`). The
problem splits exactly into three linear translational chains and one rotational block (see
`_mhe_model.py`): the chains are solved once (one step is exact for a linear-quadratic
problem), the rotational block by the Gauss-Newton iterations. The only nonlinearity is
omega x J omega, so a warm-started window converges to float64 precision in 2-3 iterations.
The solver runs a fixed number of iterations (static) and reports the step history and the KKT
residual; it never raises or loops on data.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.dynamics import GRAVITY
from cnmhe.estimation._mhe_kalman import smoother_rw
from cnmhe.estimation._mhe_linalg import mT, mv
from cnmhe.estimation._mhe_model import (
    ModelParams,
    TransitionInputs,
    measure,
    merge_noise,
    merge_state,
    split_noise,
    split_state,
    step,
    trans_jacobians,
)
from cnmhe.estimation._mhe_rot import rot_jacobians, rot_step
from cnmhe.estimation._weights import MHEWeights


class MHEWindow(NamedTuple):
    """The data of one MHE problem.

    Attributes:
        y: (N+1, 6) measurements [v_w, omega_b] (finite; masked rows are ignored).
        mask: (N+1,) 1.0 where the measurement is used, 0.0 where missing.
        u: transition inputs, leading axis N (see `TransitionInputs`).
        xbar: (12,) prior of the first point (the arrival cost's centre).
        X_bar: (12, 25) d xbar / d theta (the previous window's sensitivity; zeros if none).
    """

    y: Float[Array, "n1 6"]
    mask: Float[Array, " n1"]
    u: TransitionInputs
    xbar: Float[Array, "12"]
    X_bar: Float[Array, "12 25"]


class SolverResult(NamedTuple):
    """Output of `solve_window`.

    Attributes:
        x: (N+1, 12) estimated states.
        w: (N, 6) estimated process noise.
        lam: (N, 12) costates of the dynamics constraints (sign: see the module docstring).
        steps: (iterations,) infinity norm of each Gauss-Newton step (x and w together).
        kkt: () infinity norm of the KKT residual at the returned point (stationarity of the
            Lagrangian in x and w, and the dynamics defects).
        kkt_scale: () the largest term of the stationarity conditions (|P (x_0 - xbar)|,
            |m R (H x - y)|, |Q w|, |lam|), so that kkt / (1 + kkt_scale) is scale-free.
    """

    x: Float[Array, "n1 12"]
    w: Float[Array, "n 6"]
    lam: Float[Array, "n 12"]
    steps: Float[Array, " it"]
    kkt: Float[Array, ""]
    kkt_scale: Float[Array, ""]


def lagrangian(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
               x: Float[Array, "n1 12"], w: Float[Array, "n 6"], lam: Float[Array, "n 12"]
               ) -> Float[Array, ""]:
    """The Lagrangian J + sum lam_k^T (x_{k+1} - f(x_k, u_k, w_k)) (written directly, no solver)."""
    e0 = x[0] - window.xbar
    r = measure(x) - window.y
    xn = jax.vmap(step, (None, 0, 0, 0, None))(params, x[:-1], window.u, w, dt)
    return (0.5 * jnp.sum(weights.P * e0 * e0)
            + 0.5 * jnp.sum(window.mask[:, None] * weights.R * r * r)
            + 0.5 * jnp.sum(weights.Q * w * w)
            + jnp.sum(lam * (x[1:] - xn)))


def kkt_residual(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
                 x: Float[Array, "n1 12"], w: Float[Array, "n 6"], lam: Float[Array, "n 12"]
                 ) -> Float[Array, ""]:
    """Infinity norm of (dLagr/dx, dLagr/dw, defects) at (x, w, lam), by autodiff of `lagrangian`.

    The reference definition (used by the tests); the solver uses the cheaper `_kkt_fast`.
    """
    gx, gw = jax.grad(lagrangian, argnums=(4, 5))(params, dt, window, weights, x, w, lam)
    xn = jax.vmap(step, (None, 0, 0, 0, None))(params, x[:-1], window.u, w, dt)
    return jnp.maximum(jnp.maximum(jnp.max(jnp.abs(gx)), jnp.max(jnp.abs(gw))),
                       jnp.max(jnp.abs(xn - x[1:])))


def _kkt_fast(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
              x: Float[Array, "n1 12"], w: Float[Array, "n 6"], lam: Float[Array, "n 12"]
              ) -> Float[Array, ""]:
    """`kkt_residual` by blocks: dLagr/dx_k = [k=0] P (x_0 - xbar) + m_k H^T R_k (H x_k - y_k)
    + lam_{k-1} - F_k^T lam_k and dLagr/dw_k = Q_k w_k - G_k^T lam_k, with the rotational
    F^T lam, G^T lam by one reverse pass of its step (cheaper than its Jacobians)."""
    u = window.u
    xt, xr = split_state(x)
    wt, wr = split_noise(w)
    lt, lr = split_state(lam)
    F_t, G_t = jax.vmap(trans_jacobians, (None, 0, None))(params, u.active, dt)

    def rot_vjp(z, uk, wk, lk):
        xn, pull = jax.vjp(lambda z, wk: rot_step(params, z, uk, wk, dt), z, wk)
        return (xn, *pull(lk))

    xn_r, FtL_r, GtL_r = jax.vmap(rot_vjp)(xr[:-1], u, wr, lr)
    FtL = merge_state(mv(mT(F_t), lt), FtL_r)
    GtL = merge_noise(mv(mT(G_t), lt), GtL_r)
    r = window.mask[:, None] * weights.R * (measure(x) - window.y)
    zero = jnp.zeros_like(r[:, :3])
    gx = jnp.concatenate([r[:, :3], zero, r[:, 3:], zero], -1)
    gx = gx.at[0].add(weights.P * (x[0] - window.xbar))
    gx = gx.at[1:].add(lam).at[:-1].add(-FtL)
    gw = weights.Q * w - GtL
    xn_t = _trans_step(params, dt, u, xt[:, :-1], wt)
    defect = merge_state(xn_t - xt[:, 1:], xn_r - xr[1:])
    return jnp.max(jnp.abs(jnp.concatenate([gx.ravel(), gw.ravel(), defect.ravel()])))


def _trans_inputs(window: MHEWindow, weights: MHEWeights, x, w):
    """The chains' data, chains first: states (3, N+1, 2), noises (3, N, 1), Q (3, N, 1), prior
    covariance and offset (3, 2), measurement weights and linear terms of v_i (3, N+1, 1)."""
    mR = window.mask[:, None] * weights.R[:, :3]
    a = mR * (x[:, :3] - window.y[:, :3])
    xt, wt = split_state(x)[0], split_noise(w)[0]
    Qt, Pt = split_noise(weights.Q)[0], split_state(1.0 / weights.P)[0]
    et = split_state(window.xbar - x[0])[0]
    return xt, wt, Qt, Pt, et, mR.T[..., None], a.T[..., None]


def _rot_inputs(window: MHEWindow, weights: MHEWeights, xr, wr):
    """The rotational block's data: measurement weights and linear terms of omega (N+1, 3)."""
    mR = window.mask[:, None] * weights.R[:, 3:]
    return mR, mR * (xr[:, :3] - window.y[:, 3:])


def _trans_step(params: ModelParams, dt: float, u: TransitionInputs, xt, wt):
    """The chains' transitions (3, N, 2) from (3, N, 2) states and (3, N, 1) noises (exact)."""
    h = u.active * dt
    acc = u.f[:, None] * u.R_wb[:, :, 2] / params.mass - jnp.array([0.0, 0.0, GRAVITY])  # (N, 3)
    v, df = xt[..., 0], xt[..., 1]
    v_next = v + h * (acc.T + df / params.mass) + h * dt / (2.0 * params.mass) * wt[..., 0]
    return jnp.stack([v_next, df + h * wt[..., 0]], -1)


def gauss_newton_trans(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
                       x: Float[Array, "n1 12"], w: Float[Array, "n 6"]):
    """Exact solution of the translational chains from (x, w): (xt, wt, lam_t), chains first."""
    xt, wt, Qt, Pt, et, s_t, a_t = _trans_inputs(window, weights, x, w)
    F, G = jax.vmap(trans_jacobians, (None, 0, None))(params, window.u.active, dt)
    c = _trans_step(params, dt, window.u, xt[:, :-1], wt) - xt[:, 1:]
    h = window.u.active * dt
    solve = jax.vmap(smoother_rw, (0, 0, 0, 0, None, None, None, None, 0, 0, 0))
    dx, dw, lam = solve(Pt, et, s_t, a_t, F[:, :1, :1], F[:, :1, 1:], G[:, :1], h, Qt,
                        Qt * wt, c)
    return xt + dx, wt + dw, lam


def gauss_newton_rot(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
                     xr: Float[Array, "n1 6"], wr: Float[Array, "n 3"]):
    """One Gauss-Newton step of the rotational block from (omega, d_t) (N+1, 6) and w_t (N, 3):
    (xr, wr, lam_r)."""
    s_r, a_r = _rot_inputs(window, weights, xr, wr)
    Qr = weights.Q[:, 3:]
    F, G = jax.vmap(rot_jacobians, (None, 0, 0, 0, None))(params, xr[:-1], window.u, wr, dt)
    xn = jax.vmap(rot_step, (None, 0, 0, 0, None))(params, xr[:-1], window.u, wr, dt)
    h = window.u.active * dt
    dx, dw, lam = smoother_rw(1.0 / weights.P[6:], window.xbar[6:] - xr[0], s_r, a_r,
                              F[:, :3, :3], F[:, :3, 3:], G[:, :3], h, Qr, Qr * wr, xn - xr[1:])
    return xr + dx, wr + dw, lam


def solve_window(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
                 x_init: Float[Array, "n1 12"], w_init: Float[Array, "n 6"],
                 iterations: int = 3) -> SolverResult:
    """Solve one window by `iterations` (static, >= 1) Gauss-Newton steps from (x_init, w_init).

    Args:
        params: mass and inertia of the model.
        dt: sample interval, s.
        window: measurements, masks, inputs and prior.
        weights: per-sample weights (from `weight_schedule`).
        x_init, w_init: (N+1, 12), (N, 6) the starting trajectory (the shifted previous solution
            for a warm start); it need not satisfy the dynamics.
        iterations: number of Gauss-Newton steps of the rotational block (the translational
            chains are linear: their one step is exact).
    """
    xt, wt, lam_t = gauss_newton_trans(params, dt, window, weights, x_init, w_init)

    def body(carry, _):
        xr, wr, _lam = carry
        xr_new, wr_new, lam_r = gauss_newton_rot(params, dt, window, weights, xr, wr)
        size = jnp.maximum(jnp.max(jnp.abs(xr_new - xr)), jnp.max(jnp.abs(wr_new - wr)))
        return (xr_new, wr_new, lam_r), size

    lam0 = jnp.zeros((w_init.shape[0], 6), x_init.dtype)
    (xr, wr, lam_r), steps = jax.lax.scan(body, (x_init[:, 6:], w_init[:, 3:], lam0), None,
                                          length=iterations)
    x = merge_state(xt, xr)
    w = merge_noise(wt, wr)
    # The chains' exact step counts in the first iteration's size.
    first = jnp.maximum(jnp.max(jnp.abs(x[:, :6] - x_init[:, :6])),
                        jnp.max(jnp.abs(w[:, :3] - w_init[:, :3])))
    steps = steps.at[0].max(first)
    lam = merge_state(lam_t, lam_r)
    kkt = _kkt_fast(params, dt, window, weights, x, w, lam)
    r = window.mask[:, None] * weights.R * (measure(x) - window.y)
    scale = jnp.max(jnp.stack([jnp.max(jnp.abs(weights.P * (x[0] - window.xbar))),
                               jnp.max(jnp.abs(r)), jnp.max(jnp.abs(weights.Q * w)),
                               jnp.max(jnp.abs(lam))]))
    return SolverResult(x, w, lam, steps, kkt, scale)
