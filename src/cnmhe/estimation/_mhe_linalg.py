"""Small dense linear algebra (n <= 6) written out entry by entry.

vmap turns `A @ B` and `jnp.linalg.solve` on tiny matrices into one GEMM or LAPACK call per
matrix on XLA:CPU, which costs microseconds each; a batch of 256 windows then spends most of its
time in call overhead. Written out with static loops, the same algebra fuses into a few
vectorised loops (5-20 times faster batched, no slower single). Factorisations are Cholesky
(the MHE's matrices are symmetric positive definite at a minimum); no inverse is ever formed.
"""

import jax.numpy as jnp

from cnmhe._types import Array, Float


def mm(A: Float[Array, "... i j"], B: Float[Array, "... j k"]) -> Float[Array, "... i k"]:
    """A @ B as a sum of outer products."""
    out = A[..., :, 0, None] * B[..., None, 0, :]
    for j in range(1, A.shape[-1]):
        out = out + A[..., :, j, None] * B[..., None, j, :]
    return out


def mv(A: Float[Array, "... i j"], x: Float[Array, "... j"]) -> Float[Array, "... i"]:
    """A @ x (unrolled: XLA:CPU runs a small reduction as a slow library call)."""
    out = A[..., :, 0] * x[..., 0, None]
    for j in range(1, A.shape[-1]):
        out = out + A[..., :, j] * x[..., j, None]
    return out


def mT(A: Float[Array, "... i j"]) -> Float[Array, "... j i"]:
    return jnp.swapaxes(A, -1, -2)


def cholesky(A: Float[Array, "... n n"]) -> Float[Array, "... n n"]:
    """Lower Cholesky factor L (A = L L^T) of a symmetric positive definite A.

    A matrix that is not positive definite gives NaN (sqrt of a negative pivot), which the
    callers' finiteness checks catch.
    """
    n = A.shape[-1]
    L: dict[tuple[int, int], Array] = {}  # (i, j) -> entry, filled column by column, j <= i
    zero = jnp.zeros_like(A[..., 0, 0])
    for j in range(n):
        d = A[..., j, j]
        for k in range(j):
            d = d - L[j, k] * L[j, k]
        L[j, j] = jnp.sqrt(d)
        for i in range(j + 1, n):
            e = A[..., i, j]
            for k in range(j):
                e = e - L[i, k] * L[j, k]
            L[i, j] = e / L[j, j]
    rows = [jnp.stack([L[i, j] if j <= i else zero for j in range(n)], -1) for i in range(n)]
    return jnp.stack(rows, -2)


def solve_lower(L: Float[Array, "... n n"],
                B: Float[Array, "... n m"]) -> Float[Array, "... n m"]:
    """Y with L Y = B (forward substitution, L lower triangular)."""
    n = L.shape[-1]
    Y = []
    for i in range(n):
        r = B[..., i, :]
        for k in range(i):
            r = r - L[..., i, k, None] * Y[k]
        Y.append(r / L[..., i, i, None])
    return jnp.stack(Y, -2)


def solve_upper_t(L: Float[Array, "... n n"],
                  Y: Float[Array, "... n m"]) -> Float[Array, "... n m"]:
    """X with L^T X = Y (back substitution with the transpose of a lower-triangular L)."""
    n = L.shape[-1]
    X: dict[int, Array] = {}  # row -> solution, filled from the last row up
    for i in reversed(range(n)):
        r = Y[..., i, :]
        for k in range(i + 1, n):
            r = r - L[..., k, i, None] * X[k]
        X[i] = r / L[..., i, i, None]
    return jnp.stack([X[i] for i in range(n)], -2)


def spd_solve(A: Float[Array, "... n n"],
              B: Float[Array, "... n m"]) -> Float[Array, "... n m"]:
    """A^-1 B for symmetric positive definite A, by Cholesky."""
    L = cholesky(A)
    return solve_upper_t(L, solve_lower(L, B))
