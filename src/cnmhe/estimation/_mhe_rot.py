"""The rotational block of the MHE model and its exact first and second derivatives.

z = (omega_b, d_t) (6,), noise w_t (3,), one RK4 step with inputs and noise held:

    omega' = g(omega, d_t) = J^-1 (M + d_t) + k * q(omega),   d_t' = w_t,
    q(omega) = (omega_y omega_z, omega_z omega_x, omega_x omega_y),
    k = ((J_y - J_z) / J_x, (J_z - J_x) / J_y, (J_x - J_y) / J_z),

the diagonal-inertia form of J^-1 (M + d_t - omega x J omega) (J is diagonal: principal axes).
The only nonlinearity is the quadratic q, so the derivatives are written out by hand, with
zeta = (omega, d_t, w_t) (9,):
- `rot_jacobians`: the tangents of each RK4 stage follow the stage (forward mode);
- `rot_costate_hessian`: d2(lam^T f)/dzeta2 = sum_i Dw_i^T Q(mu_i) Dw_i over the four stages,
  with Dw_i = d(omega_i)/dzeta the stage inputs' tangents, mu_i = d(lam^T f)/dg_i the stages'
  adjoints (reverse mode) and Q(mu) = sum_j mu_j k_j d2q_j/domega2 (every other operation is
  linear, so these are the only second-order terms).
Tests check both against autodiff of the 12-state RK4 of `_mhe_model.py`; written out they are
several times cheaper batched than jax.jacfwd / jax.hessian and compile faster.
"""

import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.estimation._mhe_model import ModelParams, TransitionInputs


def gyro_coeffs(params: ModelParams) -> Float[Array, "3"]:
    """k with J^-1 (omega x J omega) = -k * q(omega) for a diagonal J."""
    J1, J2, J3 = params.inertia[0], params.inertia[1], params.inertia[2]
    return jnp.stack([(J2 - J3) / J1, (J3 - J1) / J2, (J1 - J2) / J3])


def _q(o):
    return jnp.stack([o[1] * o[2], o[2] * o[0], o[0] * o[1]])


def rot_step(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
             wt: Float[Array, "3"], dt: float) -> Float[Array, "6"]:
    """z+ = f_rot(z, u, w_t): the rotational rows of `_mhe_model.step` (the same RK4)."""
    Jinv = 1.0 / params.inertia
    k = gyro_coeffs(params)
    m_acc = u.M_b * Jinv
    om, tau = z[:3], z[3:]
    t2 = tau + 0.5 * dt * wt
    g1 = m_acc + tau * Jinv + k * _q(om)
    g2 = m_acc + t2 * Jinv + k * _q(om + 0.5 * dt * g1)
    g3 = m_acc + t2 * Jinv + k * _q(om + 0.5 * dt * g2)
    g4 = m_acc + (tau + dt * wt) * Jinv + k * _q(om + dt * g3)
    d_om = (dt / 6.0) * (g1 + 2.0 * g2 + 2.0 * g3 + g4)
    return z + u.active * jnp.concatenate([d_om, dt * wt])


def _stages(params: ModelParams, z, u: TransitionInputs, wt, dt: float):
    """Stage inputs o_i (3,), their tangents Do_i (3, 9) and the stage tangents G_i (3, 9)."""
    Jinv = 1.0 / params.inertia
    k = gyro_coeffs(params)
    m_acc = u.M_b * Jinv
    eye3 = jnp.eye(3, dtype=z.dtype)
    zero3 = jnp.zeros((3, 3), z.dtype)

    def tangent(o, Do, Dt):
        # dg = J^-1 d(d_t) + k * dq, dq_1 = omega_z d(omega_y) + omega_y d(omega_z), ...
        dq = jnp.stack([o[2] * Do[1] + o[1] * Do[2], o[0] * Do[2] + o[2] * Do[0],
                        o[1] * Do[0] + o[0] * Do[1]])
        return Dt * Jinv[:, None] + k[:, None] * dq

    om, tau = z[:3], z[3:]
    t2 = tau + 0.5 * dt * wt
    Do1 = jnp.concatenate([eye3, zero3, zero3], 1)
    Dt1 = jnp.concatenate([zero3, eye3, zero3], 1)
    Dt2 = jnp.concatenate([zero3, eye3, 0.5 * dt * eye3], 1)
    Dt4 = jnp.concatenate([zero3, eye3, dt * eye3], 1)
    g1, G1 = m_acc + tau * Jinv + k * _q(om), tangent(om, Do1, Dt1)
    o2, Do2 = om + 0.5 * dt * g1, Do1 + 0.5 * dt * G1
    g2, G2 = m_acc + t2 * Jinv + k * _q(o2), tangent(o2, Do2, Dt2)
    o3, Do3 = om + 0.5 * dt * g2, Do1 + 0.5 * dt * G2
    g3, G3 = m_acc + t2 * Jinv + k * _q(o3), tangent(o3, Do3, Dt2)
    o4, Do4 = om + dt * g3, Do1 + dt * G3
    G4 = tangent(o4, Do4, Dt4)
    return (om, o2, o3, o4), (Do1, Do2, Do3, Do4), (G1, G2, G3, G4), (Dt1, Dt4)


def rot_jacobians(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
                  wt: Float[Array, "3"], dt: float
                  ) -> tuple[Float[Array, "6 6"], Float[Array, "6 3"]]:
    """F = df_rot/dz (6, 6) and G = df_rot/dw_t (6, 3)."""
    _, _, (G1, G2, G3, G4), (Dt1, Dt4) = _stages(params, z, u, wt, dt)
    D_om = (dt / 6.0) * (G1 + 2.0 * G2 + 2.0 * G3 + G4)  # d(omega+ - omega)/dzeta
    D = jnp.concatenate([D_om, Dt4 - Dt1], 0) * u.active  # rows of d(z+ - z)/dzeta
    return jnp.eye(6, dtype=z.dtype) + D[:, :6], D[:, 6:]


def rot_costate_hessian(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
                        wt: Float[Array, "3"], lam: Float[Array, "6"], dt: float
                        ) -> Float[Array, "9 9"]:
    """d2(lam^T f_rot)/dzeta2 (9, 9), zeta = (omega_b, d_t, w_t): the lambda^T d2f term."""
    k = gyro_coeffs(params)
    (o1, o2, o3, o4), Dos, _, _ = _stages(params, z, u, wt, dt)
    lw = lam[:3]  # d_t+ is linear in zeta: only the omega rows are curved

    def dq_T(o, mu):
        # (k * dq/domega)^T mu at o: the adjoint of one stage through its omega input.
        km = k * mu
        return jnp.stack([o[2] * km[1] + o[1] * km[2], o[2] * km[0] + o[0] * km[2],
                          o[1] * km[0] + o[0] * km[1]])

    # Adjoints of the stages g_i (reverse through omega_{i+1} = omega + c_i dt g_i).
    mu4 = (dt / 6.0) * lw
    mu3 = (dt / 3.0) * lw + dt * dq_T(o4, mu4)
    mu2 = (dt / 3.0) * lw + 0.5 * dt * dq_T(o3, mu3)
    mu1 = (dt / 6.0) * lw + 0.5 * dt * dq_T(o2, mu2)

    def curvature(mu, Do):
        # Do^T Q(mu) Do with Q(mu) = sum_j mu_j k_j d2q_j/domega2 (symmetric, zero diagonal).
        km = k * mu
        Q = jnp.stack([jnp.stack([0.0 * km[0], km[2], km[1]]),
                       jnp.stack([km[2], 0.0 * km[0], km[0]]),
                       jnp.stack([km[1], km[0], 0.0 * km[0]])])
        return Do.T @ Q @ Do

    H = sum(curvature(mu, Do) for mu, Do in zip((mu1, mu2, mu3, mu4), Dos, strict=True))
    return u.active * H
