"""The rotational block of the MHE model and its exact first and second derivatives.

z = (omega_b, d_t) (6,), noise w_t (3,), one RK4 step with inputs and noise held:

    omega' = g(omega, d_t) = J^-1 (M + d_t) + k * q(omega),   d_t' = w_t,
    q(omega) = (omega_y omega_z, omega_z omega_x, omega_x omega_y),
    k = ((J_y - J_z) / J_x, (J_z - J_x) / J_y, (J_x - J_y) / J_z),

the diagonal-inertia form of J^-1 (M + d_t - omega x J omega) (J is diagonal: principal axes).
The only nonlinearity is the quadratic q, so the derivatives are written out by hand, with
zeta = (omega, d_t, w_t) (9,):
- `rot_jacobians`: the tangents of each RK4 stage follow the stage (forward mode, entry by
  entry: see `_stages`);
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


def _add(*terms):
    """Sum of the entries that are not structural zeros (None); None if all are."""
    terms = [t for t in terms if t is not None]
    if not terms:
        return None
    out = terms[0]
    for t in terms[1:]:
        out = out + t
    return out


def _mul(a, b):
    return None if a is None or b is None else a * b


def _dense(rows, like):
    """A nested list of entries (None = 0) as one array (rows, cols)."""
    zero = jnp.zeros_like(like)
    return jnp.stack([jnp.stack([zero if e is None else e for e in r], -1) for r in rows], -2)


def _stages(params: ModelParams, z, u: TransitionInputs, wt, dt: float):
    """Stage inputs o_i and the tangents Do_i = d(omega_i)/dzeta, G_i = dg_i/dzeta (3 x 9).

    Entry by entry (lists of scalars, None for a structural zero): vmap then batches every
    entry as one contiguous vector, which XLA:CPU runs about twice as fast as the same algebra
    on (batch, 3, 9) arrays, and the zeros of the first stage cost nothing.
    """
    Jinv = 1.0 / params.inertia
    kv = gyro_coeffs(params)
    Ji, k = [Jinv[i] for i in range(3)], [kv[i] for i in range(3)]
    m_acc = [u.M_b[i] * Ji[i] for i in range(3)]
    om, tau, w = [z[i] for i in range(3)], [z[3 + i] for i in range(3)], [wt[i] for i in range(3)]
    pairs = ((1, 2), (2, 0), (0, 1))  # q_i = omega_a omega_b

    def g(o, t):
        return [m_acc[i] + t[i] * Ji[i] + k[i] * o[a] * o[b] for i, (a, b) in enumerate(pairs)]

    def tangent(o, Do, Dt):
        # dg_i = J_i^-1 d(d_t)_i + k_i (omega_b d(omega_a) + omega_a d(omega_b)).
        return [[_add(_mul(Dt[i][j], Ji[i]),
                      _mul(k[i], _add(_mul(o[b], Do[a][j]), _mul(o[a], Do[b][j]))))
                 for j in range(9)] for i, (a, b) in enumerate(pairs)]

    def shifted(Do, G, c):  # Do1 + c dt G
        return [[_add(Do[i][j], _mul(c * dt, G[i][j])) for j in range(9)] for i in range(3)]

    one = jnp.ones_like(z[0])
    Do1 = [[one if j == i else None for j in range(9)] for i in range(3)]
    Dt = {c: [[one if j == 3 + i else (c * dt * one if c and j == 6 + i else None)
               for j in range(9)] for i in range(3)] for c in (0.0, 0.5, 1.0)}
    t2 = [tau[i] + 0.5 * dt * w[i] for i in range(3)]
    g1, G1 = g(om, tau), tangent(om, Do1, Dt[0.0])
    o2 = [om[i] + 0.5 * dt * g1[i] for i in range(3)]
    Do2 = shifted(Do1, G1, 0.5)
    g2, G2 = g(o2, t2), tangent(o2, Do2, Dt[0.5])
    o3 = [om[i] + 0.5 * dt * g2[i] for i in range(3)]
    Do3 = shifted(Do1, G2, 0.5)
    g3, G3 = g(o3, t2), tangent(o3, Do3, Dt[0.5])
    o4 = [om[i] + dt * g3[i] for i in range(3)]
    Do4 = shifted(Do1, G3, 1.0)
    G4 = tangent(o4, Do4, Dt[1.0])
    return (om, o2, o3, o4), (Do1, Do2, Do3, Do4), (G1, G2, G3, G4), k


def rot_jacobians(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
                  wt: Float[Array, "3"], dt: float
                  ) -> tuple[Float[Array, "6 6"], Float[Array, "6 3"]]:
    """F = df_rot/dz (6, 6) and G = df_rot/dw_t (6, 3)."""
    _, _, (G1, G2, G3, G4), _ = _stages(params, z, u, wt, dt)
    D_om = [[_mul(dt / 6.0, _add(G1[i][j], _mul(2.0, G2[i][j]), _mul(2.0, G3[i][j]),
                                 G4[i][j])) for j in range(9)] for i in range(3)]
    D_om = _dense(D_om, z[0]) * u.active  # d(omega+ - omega)/dzeta (3, 9)
    eye3 = jnp.eye(3, dtype=z.dtype)
    F = jnp.eye(6, dtype=z.dtype).at[:3].add(D_om[:, :6])
    G = jnp.concatenate([D_om[:, 6:], (u.active * dt) * eye3], 0)
    return F, G


def rot_costate_hessian(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
                        wt: Float[Array, "3"], lam: Float[Array, "6"], dt: float
                        ) -> Float[Array, "9 9"]:
    """d2(lam^T f_rot)/dzeta2 (9, 9), zeta = (omega_b, d_t, w_t): the lambda^T d2f term."""
    (o1, o2, o3, o4), Dos, _, k = _stages(params, z, u, wt, dt)
    lw = [lam[i] for i in range(3)]  # d_t+ is linear in zeta: only the omega rows are curved

    def dq_T(o, mu):
        # (k * dq/domega)^T mu at o: the adjoint of one stage through its omega input.
        km = [k[i] * mu[i] for i in range(3)]
        return [o[2] * km[1] + o[1] * km[2], o[2] * km[0] + o[0] * km[2],
                o[1] * km[0] + o[0] * km[1]]

    # Adjoints of the stages g_i (reverse through omega_{i+1} = omega + c_i dt g_i).
    mu4 = [(dt / 6.0) * l for l in lw]
    mu3 = [(dt / 3.0) * l + dt * d for l, d in zip(lw, dq_T(o4, mu4), strict=True)]
    mu2 = [(dt / 3.0) * l + 0.5 * dt * d for l, d in zip(lw, dq_T(o3, mu3), strict=True)]
    mu1 = [(dt / 6.0) * l + 0.5 * dt * d for l, d in zip(lw, dq_T(o2, mu2), strict=True)]

    H = [[None] * 9 for _ in range(9)]
    for mu, Do in zip((mu1, mu2, mu3, mu4), Dos, strict=True):
        # Do^T Q(mu) Do, Q(mu) = sum_j mu_j k_j d2q_j/domega2: symmetric, zero diagonal, with
        # Q_01 = (k mu)_2, Q_02 = (k mu)_1, Q_12 = (k mu)_0.
        km = [k[i] * mu[i] for i in range(3)]
        Q = [[None, km[2], km[1]], [km[2], None, km[0]], [km[1], km[0], None]]
        QDo = [[_add(*(_mul(Q[r][c], Do[c][j]) for c in range(3))) for j in range(9)]
               for r in range(3)]
        for a in range(9):
            for b in range(a, 9):
                H[a][b] = _add(H[a][b], *(_mul(Do[r][a], QDo[r][b]) for r in range(3)))
    H = [[H[a][b] if b >= a else H[b][a] for b in range(9)] for a in range(9)]
    return _dense(H, z[0]) * u.active
