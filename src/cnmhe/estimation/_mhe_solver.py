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
quadratic) and solves the linear-quadratic step by `smoother_diag`. The only nonlinearity is
omega x J omega, so a warm-started window converges to float64 precision in 2-4 iterations.
The solver runs a fixed number of iterations (static) and reports the step history and the KKT
residual; it never raises or loops on data.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.estimation._mhe_kalman import smoother_diag
from cnmhe.estimation._mhe_model import (
    BX,
    NX,
    ModelParams,
    TransitionInputs,
    as_blocks,
    block_jacobians,
    from_blocks,
    measure,
    step,
)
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
    """Infinity norm of (dLagr/dx, dLagr/dw, defects) at (x, w, lam)."""
    gx, gw = jax.grad(lagrangian, argnums=(4, 5))(params, dt, window, weights, x, w, lam)
    xn = jax.vmap(step, (None, 0, 0, 0, None))(params, x[:-1], window.u, w, dt)
    return jnp.maximum(jnp.maximum(jnp.max(jnp.abs(gx)), jnp.max(jnp.abs(gw))),
                       jnp.max(jnp.abs(xn - x[1:])))


def gauss_newton_step(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
                      x: Float[Array, "n1 12"], w: Float[Array, "n 6"]):
    """One Gauss-Newton step from (x, w), both blocks at once. Returns (x_new, w_new, lam)."""
    F, G = jax.vmap(block_jacobians, (None, 0, 0, 0, None))(params, x[:-1], window.u, w, dt)
    xn = jax.vmap(step, (None, 0, 0, 0, None))(params, x[:-1], window.u, w, dt)
    mR = window.mask[:, None] * weights.R  # (N+1, 6) = [v | omega] weights
    r = measure(x) - window.y
    zeros = jnp.zeros(mR.shape[:-1] + (3,), x.dtype)
    # Per block: measured states first (v or omega), then the disturbance (d_f or d_t).
    s = jnp.stack([jnp.concatenate([mR[:, :3], zeros], -1),
                   jnp.concatenate([mR[:, 3:], zeros], -1)])
    a = jnp.stack([jnp.concatenate([mR[:, :3] * r[:, :3], zeros], -1),
                   jnp.concatenate([mR[:, 3:] * r[:, 3:], zeros], -1)])
    solve = jax.vmap(smoother_diag, (0, 0, 0, 0, 1, 1, 0, 0, 0, None))
    dx, dw, lam = solve(as_blocks(1.0 / weights.P), as_blocks(window.xbar - x[0]), s, a, F, G,
                        as_blocks(weights.Q), as_blocks(weights.Q * w), as_blocks(xn - x[1:]),
                        tuple(range(BX // 2)))
    return x + from_blocks(dx), w + from_blocks(dw), from_blocks(lam)


def solve_window(params: ModelParams, dt: float, window: MHEWindow, weights: MHEWeights,
                 x_init: Float[Array, "n1 12"], w_init: Float[Array, "n 6"],
                 iterations: int = 4) -> SolverResult:
    """Solve one window by `iterations` (static, >= 1) Gauss-Newton steps from (x_init, w_init).

    Args:
        params: mass and inertia of the model.
        dt: sample interval, s.
        window: measurements, masks, inputs and prior.
        weights: per-sample weights (from `weight_schedule`).
        x_init, w_init: (N+1, 12), (N, 6) the starting trajectory (the shifted previous solution
            for a warm start); it need not satisfy the dynamics.
        iterations: number of Gauss-Newton steps.
    """
    def body(carry, _):
        x, w, _lam = carry
        x_new, w_new, lam = gauss_newton_step(params, dt, window, weights, x, w)
        size = jnp.maximum(jnp.max(jnp.abs(x_new - x)), jnp.max(jnp.abs(w_new - w)))
        return (x_new, w_new, lam), size

    lam0 = jnp.zeros((w_init.shape[0], NX), x_init.dtype)
    (x, w, lam), steps = jax.lax.scan(body, (x_init, w_init, lam0), None, length=iterations)
    kkt = kkt_residual(params, dt, window, weights, x, w, lam)
    r = window.mask[:, None] * weights.R * (measure(x) - window.y)
    scale = jnp.max(jnp.stack([jnp.max(jnp.abs(weights.P * (x[0] - window.xbar))),
                               jnp.max(jnp.abs(r)), jnp.max(jnp.abs(weights.Q * w)),
                               jnp.max(jnp.abs(lam))]))
    return SolverResult(x, w, lam, steps, kkt, scale)
