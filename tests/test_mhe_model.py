"""The MHE's model, its block structure, the small linear algebra and the two LQ recursions."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation._mhe_kalman import auxiliary_mhe, smoother_rw
from cnmhe.estimation._mhe_linalg import cholesky, mm, mv, solve_lower, spd_solve
from cnmhe.estimation._mhe_model import (
    TRANS,
    TransitionInputs,
    continuous_dynamics,
    costate_hessian,
    merge_noise,
    merge_state,
    split_noise,
    split_state,
    step,
    step_jacobians,
    trans_jacobians,
)
from cnmhe.estimation._mhe_rot import rot_costate_hessian, rot_jacobians, rot_step
from test_mhe_data import DT, MODEL

RNG = np.random.default_rng(7)
# Eager JAX dispatches op by op (slow for these many tiny ops): compile each function once.
step_j = jax.jit(lambda x, u, w, dt: step(MODEL, x, u, w, dt), static_argnums=3)
step_jac_j = jax.jit(lambda x, u, w: step_jacobians(MODEL, x, u, w, DT))
rot_jac_j = jax.jit(lambda z, u, w: rot_jacobians(MODEL, z, u, w, DT))
hess_j = jax.jit(lambda x, u, w, lam: costate_hessian(MODEL, x, u, w, lam, DT))
rot_hess_j = jax.jit(lambda z, u, w, lam: rot_costate_hessian(MODEL, z, u, w, lam, DT))


def _inputs(active=1.0):
    q = RNG.normal(size=4)
    q /= np.linalg.norm(q)
    from cnmhe.dynamics import quat_to_rot
    return TransitionInputs(jnp.asarray(0.3), jnp.asarray(RNG.normal(size=3) * 2e-5),
                            quat_to_rot(jnp.asarray(q)), jnp.asarray(active))


def _state():
    scale = np.r_[[1.0] * 3, [0.02] * 3, [4.0] * 3, [2e-5] * 3]
    w_scale = np.r_[[0.1] * 3, [1e-4] * 3]
    return jnp.asarray(RNG.normal(size=12) * scale), jnp.asarray(RNG.normal(size=6) * w_scale)


def test_rk4_is_fourth_order():
    """Halving dt divides the one-step error of RK4 by about 2^5 (local order 5)."""
    x, w = _state()
    u = _inputs()

    def exact(T):  # 64 fine RK4 steps as the reference
        y = x
        for _ in range(64):
            y = step_j(y, u, w, T / 64)
        return y

    errs = [float(jnp.linalg.norm(step_j(x, u, w, T) - exact(T))) for T in (0.04, 0.02)]
    assert 20 < errs[0] / errs[1] < 45


def test_blocks_reproduce_the_full_step():
    """The rotational RK4 and the exact translational update equal the 12-state RK4."""
    x, w = _state()
    u = _inputs()
    full = step_j(x, u, w, DT)
    np.testing.assert_allclose(jax.jit(rot_step, static_argnums=4)(MODEL, x[6:], u, w[3:], DT),
                               full[6:], rtol=1e-14,
                               atol=1e-16)
    F, G = trans_jacobians(MODEL, u.active, DT)
    acc = u.f * u.R_wb[:, 2] / MODEL.mass - jnp.array([0, 0, 9.81])
    for i in range(3):
        xi = jnp.array([x[i], x[3 + i]])
        expected = F @ xi + G[:, 0] * w[i] + jnp.array([DT * acc[i], 0.0])
        np.testing.assert_allclose(expected, full[jnp.array([i, 3 + i])], rtol=1e-13)


@pytest.mark.parametrize("active", [1.0, 0.0])
def test_jacobians_and_decoupling(active):
    """Closed-form block Jacobians equal autodiff of the full step; cross blocks are zero."""
    x, w = _state()
    u = _inputs(active)
    F, G = step_jac_j(x, u, w)
    Fr, Gr = rot_jac_j(x[6:], u, w[3:])
    np.testing.assert_allclose(Fr, F[6:, 6:], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(Gr, G[6:, 3:], rtol=1e-12, atol=1e-18)
    Ft, Gt = trans_jacobians(MODEL, u.active, DT)
    for i in range(3):
        idx = jnp.array([i, 3 + i])
        np.testing.assert_allclose(F[idx][:, idx], Ft, rtol=1e-13, atol=1e-16)
        np.testing.assert_allclose(G[idx, i], Gt[:, 0], rtol=1e-13, atol=1e-18)
    # Nothing couples the translational chains to each other or to the rotational block.
    mask = np.zeros((12, 12), bool)
    for i in range(3):
        mask[np.ix_([i, 3 + i], [i, 3 + i])] = True
    mask[6:, 6:] = True
    assert np.all(np.asarray(F)[~mask] == 0.0)
    if active == 0.0:
        np.testing.assert_array_equal(F, np.eye(12))
        np.testing.assert_array_equal(G, 0.0)


@pytest.mark.slow
def test_costate_hessian_lives_in_the_rotational_block():
    x, w = _state()
    u = _inputs()
    lam = jnp.asarray(RNG.normal(size=12))
    Hf = hess_j(x, u, w, lam)  # (18, 18) in (x, w)
    Hr = rot_hess_j(x[6:], u, w[3:], lam[6:])  # (9, 9) in (omega, d_t, w_t)
    rot = np.r_[6:12, 15:18]
    np.testing.assert_allclose(Hr, Hf[np.ix_(rot, rot)], rtol=1e-10, atol=1e-14)
    rest = np.ones((18, 18), bool)
    rest[np.ix_(rot, rot)] = False
    assert np.max(np.abs(np.asarray(Hf)[rest])) < 1e-12 * np.max(np.abs(Hr))
    assert np.max(np.abs(Hr)) > 1e-3  # omega x J omega really is curved


def test_continuous_model_hand_values():
    """Hover: thrust m g along e3 and no disturbance give zero acceleration."""
    x = jnp.zeros(12)
    u = TransitionInputs(jnp.asarray(MODEL.mass * 9.81), jnp.zeros(3), jnp.eye(3),
                         jnp.asarray(1.0))
    np.testing.assert_allclose(continuous_dynamics(MODEL, x, u, jnp.zeros(6)), 0.0, atol=1e-14)
    x = x.at[3].set(MODEL.mass).at[9].set(MODEL.inertia[0])  # d_f = m e1, d_t = J_xx e1
    xd = continuous_dynamics(MODEL, x, u, jnp.zeros(6))
    np.testing.assert_allclose(xd[0:3], [1.0, 0.0, 0.0], rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(xd[6:9], [1.0, 0.0, 0.0], rtol=1e-12, atol=1e-14)


def test_split_merge_round_trip():
    a = jnp.asarray(RNG.normal(size=(11, 12, 5)))
    t, r = split_state(a, 1)
    assert t.shape == (3, 11, 2, 5) and r.shape == (11, 6, 5)
    np.testing.assert_array_equal(t[1, :, 1], a[:, 4])  # chain y, d_f,y
    np.testing.assert_array_equal(merge_state(t, r, 1), a)
    for axis in (0, 1, 2):  # every chain's rows are TRANS's, whichever axis is the state
        b = jnp.moveaxis(a, 1, axis)
        t, r = split_state(b, axis)
        for i, rows in enumerate(TRANS):
            for j, row in enumerate(rows):
                np.testing.assert_array_equal(jnp.take(t[i], j, axis), jnp.take(b, row, axis))
        np.testing.assert_array_equal(merge_state(t, r, axis), b)
    w = jnp.asarray(RNG.normal(size=(10, 6)))
    t, r = split_noise(w)
    np.testing.assert_array_equal(t[2, :, 0], w[:, 2])
    np.testing.assert_array_equal(merge_noise(t, r), w)


@pytest.mark.slow
def test_small_linear_algebra():
    M = RNG.normal(size=(4, 6, 6))
    A = M @ np.swapaxes(M, -1, -2) + 6 * np.eye(6)
    B = RNG.normal(size=(4, 6, 3))
    np.testing.assert_allclose(mm(jnp.asarray(M), jnp.asarray(B)), M @ B, rtol=1e-12)
    v = RNG.normal(size=(4, 6))
    np.testing.assert_allclose(mv(jnp.asarray(M), jnp.asarray(v)), np.einsum("bij,bj->bi", M, v),
                               rtol=1e-12)
    L = jax.jit(cholesky)(jnp.asarray(A))
    np.testing.assert_allclose(L, np.linalg.cholesky(A), rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(jax.jit(solve_lower)(L, jnp.asarray(B)), np.linalg.solve(L, B),
                               rtol=1e-10)
    np.testing.assert_allclose(jax.jit(spd_solve)(jnp.asarray(A), jnp.asarray(B)),
                               np.linalg.solve(A, B), rtol=1e-10)
    assert np.isnan(np.asarray(jax.jit(cholesky)(-jnp.eye(3)))).any()  # not PD -> NaN


def _dense_lq(prior_w, xbar, A, a, B, D, b, F, G, c):
    """Solve the LQ problem of `_mhe_kalman` from its dense KKT system (NumPy)."""
    N, nx, nw = G.shape
    nz = (N + 1) * nx + N * nw
    H = np.zeros((nz, nz))
    g = np.zeros((nz, a.shape[-1]))
    H[:nx, :nx] += prior_w
    g[:nx] -= prior_w @ xbar
    for k in range(N + 1):
        sl = slice(k * nx, (k + 1) * nx)
        H[sl, sl] += A[k]
        g[sl] += a[k]
    for k in range(N):
        o = (N + 1) * nx + k * nw
        sx, sw = slice(k * nx, (k + 1) * nx), slice(o, o + nw)
        H[sw, sw] += D[k]
        H[sx, sw] += B[k]
        H[sw, sx] += B[k].T
        g[sw] += b[k]
    Aeq = np.zeros((N * nx, nz))
    for k in range(N):
        r = slice(k * nx, (k + 1) * nx)
        Aeq[r, (k + 1) * nx:(k + 2) * nx] = np.eye(nx)
        Aeq[r, k * nx:(k + 1) * nx] = -F[k]
        Aeq[r, (N + 1) * nx + k * nw:(N + 1) * nx + (k + 1) * nw] = -G[k]
    K = np.block([[H, Aeq.T], [Aeq, np.zeros((N * nx, N * nx))]])
    sol = np.linalg.solve(K, np.concatenate([-g, c.reshape(N * nx, -1)]))
    X = sol[:(N + 1) * nx].reshape(N + 1, nx, -1)
    W = sol[(N + 1) * nx:nz].reshape(N, nw, -1)
    return X, W, sol[nz:].reshape(N, nx, -1)


def test_smoother_rw_equals_dense_kkt():
    """The Gauss-Newton smoother solves its LQ problem exactly, costates included."""
    N, ny = 6, 3
    nx = 2 * ny
    Fa = np.eye(ny) + 0.1 * RNG.normal(size=(N, ny, ny))
    Fb = 0.1 * RNG.normal(size=(N, ny, ny))
    Gy = 0.1 * RNG.normal(size=(N, ny, ny))
    h = np.full(N, 0.05)
    h[0] = 0.0  # an identity (padding) transition
    F = np.zeros((N, nx, nx))
    F[:, :ny, :ny], F[:, :ny, ny:], F[:, ny:, ny:] = Fa, Fb, np.eye(ny)
    G = np.concatenate([Gy, h[:, None, None] * np.eye(ny)], 1)
    s = RNG.uniform(0.5, 2.0, (N + 1, ny))
    s[2] = 0.0  # a masked measurement
    a = RNG.normal(size=(N + 1, ny)) * (s > 0)
    d, b = RNG.uniform(0.5, 2.0, (N, ny)), RNG.normal(size=(N, ny))
    c, p, xbar = RNG.normal(size=(N, nx)), RNG.uniform(0.5, 2.0, nx), RNG.normal(size=nx)
    args = (1.0 / p, xbar, s, a, Fa, Fb, Gy, h, d, b, c)
    X, W, L = jax.jit(smoother_rw)(*(jnp.asarray(t) for t in args))
    A = np.stack([np.diag(np.r_[sk, np.zeros(ny)]) for sk in s])
    a_full = np.concatenate([a, np.zeros_like(a)], 1)[..., None]
    Xd, Wd, Ld = _dense_lq(np.diag(p), xbar[:, None], A, a_full, np.zeros((N, nx, ny)),
                           np.stack([np.diag(dk) for dk in d]), b[..., None], F, G, c)
    np.testing.assert_allclose(X, Xd[..., 0], atol=1e-11)
    np.testing.assert_allclose(W, Wd[..., 0], atol=1e-11)
    np.testing.assert_allclose(L, Ld[..., 0], atol=1e-11)


@pytest.mark.slow
def test_auxiliary_mhe_equals_dense_kkt():
    """Eqs. 10-16 (symmetric Cholesky form) solve a general LQ problem with cross terms."""
    N, nx, nw, m = 5, 6, 3, 4
    F = np.eye(nx) + 0.1 * RNG.normal(size=(N, nx, nx))
    G = 0.3 * RNG.normal(size=(N, nx, nw))
    Z = RNG.normal(size=(N + 1, nx + nw, nx + nw))
    H = 0.2 * Z @ np.swapaxes(Z, -1, -2) + np.eye(nx + nw)  # positive definite stage Hessians
    A = H[:, :nx, :nx]
    B, D = H[:-1, :nx, nx:], H[:-1, nx:, nx:]
    a, b = RNG.normal(size=(N + 1, nx, m)), RNG.normal(size=(N, nw, m))
    Pw = np.diag(RNG.uniform(0.5, 3.0, nx))
    Xbar = RNG.normal(size=(nx, m))
    X, W, L = jax.jit(auxiliary_mhe)(jnp.asarray(np.linalg.inv(Pw)), *(jnp.asarray(t) for t in
                                                             (Xbar, A, B, D, a, b, F, G)))
    Xd, Wd, Ld = _dense_lq(Pw, Xbar, A, a, B, D, b, F, G, np.zeros((N, nx, m)))
    np.testing.assert_allclose(X, Xd, atol=1e-10)
    np.testing.assert_allclose(W, Wd, atol=1e-10)
    np.testing.assert_allclose(L, Ld, atol=1e-10)


def test_rot_jacobians_vmap():
    """The closed-form Jacobians batch (vmap) to the same numbers."""
    xs = jnp.stack([_state()[0][6:] for _ in range(4)])
    ws = jnp.stack([_state()[1][3:] for _ in range(4)])
    u = _inputs()
    Fb, Gb = jax.jit(jax.vmap(rot_jac_j, (0, None, 0)))(xs, u, ws)
    F1, G1 = rot_jac_j(xs[2], u, ws[2])
    np.testing.assert_allclose(Fb[2], F1, rtol=1e-14)
    np.testing.assert_allclose(Gb[2], G1, rtol=1e-14)
