"""Kalman-filter / RTS-smoother solutions of the window's linear-quadratic problems.

Both functions solve, for points k = 0..N and transitions k = 0..N-1,

    min  1/2 |X_0 - Xbar|^2_{Pi^-1}  +  sum_k  1/2 X_k^T A_k X_k + X_k^T B_k W_k
                                              + 1/2 W_k^T D_k W_k + a_k^T X_k + b_k^T W_k
    s.t. X_{k+1} = F_k X_k + G_k W_k + c_k,

(A_N and a_N at the last point, no W_N), whose Lagrangian carries + Lam_k^T (X_{k+1} - F_k X_k
- G_k W_k - c_k). With the paper's symbols (Eqs. 10-16, L^xx = A, L^xw = B, L^ww = D,
L^x theta = a, L^w theta = b):

    S_k = B D^-1 B^T - A,   T_k = B D^-1 b - a,   Fbar_k = F - G D^-1 B^T,
    forward:   P_0 = Pi,  Xhat_{0|-1} = Xbar,
               C_k = (I - P_k S_k)^-1 P_k,   X^KF_k = (I + C_k S_k) Xhat_{k|k-1} + C_k T_k,
               Xhat_{k+1|k} = Fbar_k X^KF_k - G D^-1 b_k + c_k,
               P_{k+1} = Fbar_k C_k Fbar_k^T + G_k D_k^-1 G_k^T,
    backward:  Lam_{N-1} = S_N X^KF_N + T_N,  X_N = X^KF_N,
               X_k = X^KF_k + C_k Fbar_k^T Lam_k,   Lam_{k-1} = Fbar_k^T Lam_k + S_k X_k + T_k
               (the last is the paper's Eq. 15 once X_k is substituted),
               W_k = D^-1 (G^T Lam_k - B^T X_k - b_k).
(Derivation: X_k = Xhat_{k|k-1} + P_k Lam_{k-1} holds by induction; the stationarity in X_k
gives Lam_{k-1}, the one in W_k gives W_k.) c_k = 0 in the auxiliary MHE of the gradient.

`smoother_rw` is the Gauss-Newton case with this MHE's structure: the state is (y, d), measured
states y and random-walk disturbances d of the same size, dynamics [[Fa, Fb], [0, I]] and noise
gain [[Gy], [h I]], a diagonal measurement weight on y only, no cross term and a diagonal noise
weight. Each update folds in one measured state at a time (rank-one updates: no factorisation
at all) and the prediction uses the block structure (a third of the dense flops).
`auxiliary_mhe` is the general case with dense A, B, D and a matrix right-hand side (the 25
columns of d/dtheta). Its update computes the paper's C = (I - P S)^-1 P in the equivalent
symmetric form C = U (I + U^T M U)^-1 U^T, with M = -S and P = U U^T, by two Cholesky
factorisations and triangular solves (no inverse), and X^KF = (I + C S) Xhat + C T
= Xhat + C (T - M Xhat). Both work for any block size; the MHE calls them on its translational
chains and its rotational block.
"""

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.estimation._mhe_linalg import cholesky, mm, mT, mv, solve_lower, spd_solve


def smoother_rw(prior_cov: Float[Array, " nx"], xbar: Float[Array, " nx"],
                s: Float[Array, "n1 ny"], a: Float[Array, "n1 ny"],
                Fa: Float[Array, "n ny ny"], Fb: Float[Array, "n ny ny"],
                Gy: Float[Array, "n ny ny"], h: Float[Array, " n"],
                d: Float[Array, "n ny"], b: Float[Array, "n ny"], c: Float[Array, "n nx"]):
    """Solve the Gauss-Newton LQ problem of a (measured, random-walk disturbance) block.

    State X = (y, d) (nx = 2 ny), noise W (ny); X_{k+1} = [[Fa, Fb], [0, I]] X_k
    + [[Gy], [h I]] W_k + c_k; cost 1/2 |X_0 - xbar|^2_{Pi^-1} + sum 1/2 s_k y_k^2 + a_k y_k
    + 1/2 d_k W_k^2 + b_k W_k (elementwise weights), Pi = diag(prior_cov).
    Returns (X (N+1, nx), W (N, ny), Lam (N, nx)).
    """
    ny = Fa.shape[-1]
    dinv = 1.0 / d

    def update(Xh, Pk, sk, ak):
        # Fold in 1/2 s_j X_j^2 + a_j X_j for one measured state j at a time: with C the
        # current covariance, C' = C - s_j C e_j e_j^T C / (1 + s_j C_jj) and the mean moves by
        # -C e_j (s_j X_j + a_j) / (1 + s_j C_jj); the denominator is >= 1.
        for j in range(ny):
            cj = Pk[:, j]
            den = 1.0 + sk[j] * cj[j]
            Xh = Xh - cj * ((sk[j] * Xh[j] + ak[j]) / den)
            Pk = Pk - (sk[j] / den) * (cj[:, None] * cj[None, :])
        return Xh, Pk

    def forward(carry, inp):
        Xh, Pk = carry
        sk, ak, A, B, Gk, hk, dk, bk, ck = inp
        X, C = update(Xh, Pk, sk, ak)
        # F C F^T + G D^-1 G^T by blocks: F = [[A, B], [0, I]], G = [[Gy], [h I]].
        C11, C12, C22 = C[:ny, :ny], C[:ny, ny:], C[ny:, ny:]
        U = mm(A, C11) + mm(B, mT(C12))
        V = mm(A, C12) + mm(B, C22)
        GD = Gk * dk[None, :]
        P11 = mm(U, mT(A)) + mm(V, mT(B)) + mm(GD, mT(Gk))
        P12 = V + hk * GD
        P22 = C22 + jnp.diag(hk * hk * dk)
        P = jnp.concatenate([jnp.concatenate([P11, P12], 1),
                             jnp.concatenate([mT(P12), P22], 1)], 0)
        wb = bk * dk  # D^-1 b
        Xn = jnp.concatenate([mv(A, X[:ny]) + mv(B, X[ny:]) - mv(Gk, wb), X[ny:] - hk * wb]) + ck
        return (Xn, 0.5 * (P + mT(P))), (X, C)

    (Xh_N, P_N), (Xkf, C) = jax.lax.scan(forward, (xbar, jnp.diag(prior_cov)),
                                         (s[:-1], a[:-1], Fa, Fb, Gy, h, dinv, b, c))
    Xkf_N, _ = update(Xh_N, P_N, s[-1], a[-1])

    def backward(lam, inp):
        Xkf_k, Ck, A, B, sk, ak = inp
        Ft_lam = jnp.concatenate([mv(mT(A), lam[:ny]), mv(mT(B), lam[:ny]) + lam[ny:]])
        Xk = Xkf_k + mv(Ck, Ft_lam)
        lam_prev = Ft_lam - jnp.concatenate([sk * Xk[:ny] + ak, jnp.zeros_like(ak)])
        return lam_prev, (Xk, lam)

    lam_last = -jnp.concatenate([s[-1] * Xkf_N[:ny] + a[-1], jnp.zeros_like(a[-1])])
    _, (X, Lam) = jax.lax.scan(backward, lam_last, (Xkf, C, Fa, Fb, s[:-1], a[:-1]),
                               reverse=True)
    X = jnp.concatenate([X, Xkf_N[None]], 0)
    W = (mv(mT(Gy), Lam[:, :ny]) + h[:, None] * Lam[:, ny:] - b) * dinv
    return X, W, Lam


def auxiliary_mhe(prior_cov: Float[Array, "nx nx"], Xbar: Float[Array, "nx m"],
                  A: Float[Array, "n1 nx nx"], B: Float[Array, "n nx nw"],
                  D: Float[Array, "n nw nw"], a: Float[Array, "n1 nx m"],
                  b: Float[Array, "n nw m"], F: Float[Array, "n nx nx"],
                  G: Float[Array, "n nx nw"]):
    """Solve the general LQ problem (c = 0) by Eqs. 10-16.

    Returns (X (N+1, nx, m), W (N, nw, m), Lam (N, nx, m)).
    """
    nx = F.shape[-1]
    eye = jnp.eye(nx, dtype=F.dtype)

    # D^-1 [B^T, b, G^T] by one Cholesky of L^ww per step (symmetric positive definite at a
    # minimum: Q_k plus a small second-order term).
    Z = spd_solve(D, jnp.concatenate([mT(B), b, mT(G)], -1))
    DB, Db, DG = Z[..., :nx], Z[..., nx:-nx], Z[..., -nx:]
    S = mm(B, DB) - A[:-1]
    T = mm(B, Db) - a[:-1]
    Fbar = F - mm(G, DB)
    offset = mm(G, Db)
    noise = mm(G, DG)
    noise = 0.5 * (noise + mT(noise))
    S_N, T_N = -A[-1], -a[-1]

    def update(Xh, Pk, Sk, Tk):
        # Eqs. 13-14 in symmetric form: C = (I - P S)^-1 P = U K^-1 U^T, K = I + U^T M U.
        M = -0.5 * (Sk + mT(Sk))
        U = cholesky(Pk)
        L = cholesky(eye + mm(mm(mT(U), M), U))
        Vt = solve_lower(L, mT(U))  # V = U L^-T, so C = V V^T
        Ck = mm(mT(Vt), Vt)
        return Xh + mm(Ck, Tk - mm(M, Xh)), Ck

    def forward(carry, inp):
        Xh, Pk = carry
        Sk, Tk, Fb, off, nz = inp
        Xkf, Ck = update(Xh, Pk, Sk, Tk)
        P_next = mm(mm(Fb, Ck), mT(Fb)) + nz  # Eq. 12
        return (mm(Fb, Xkf) - off, 0.5 * (P_next + mT(P_next))), (Xkf, Ck)  # Eq. 11

    (Xh_N, P_N), (Xkf, C) = jax.lax.scan(forward, (Xbar, prior_cov), (S, T, Fbar, offset, noise))
    Xkf_N, _ = update(Xh_N, P_N, S_N, T_N)

    def backward(lam, inp):
        Xkf_k, Ck, Fb, Sk, Tk = inp
        Ft_lam = mm(mT(Fb), lam)
        Xk = Xkf_k + mm(Ck, Ft_lam)  # Eq. 16
        return Ft_lam + mm(Sk, Xk) + Tk, (Xk, lam)  # Eq. 15

    lam_last = mm(S_N, Xkf_N) + T_N
    _, (X, Lam) = jax.lax.scan(backward, lam_last, (Xkf, C, Fbar, S, T), reverse=True)
    X = jnp.concatenate([X, Xkf_N[None]], 0)
    W = mm(DG, Lam) - mm(DB, X[:-1]) - Db  # D^-1 (G^T Lam - B^T X - b)
    return X, W, Lam
