"""The acquisition of Eq. 7 (MBTL's marginal generalisation gain) and the gap slope of Eq. 6.

Loss form (this project minimises a loss L; the notes' convention):
    a(c) = mean over c' of [ Lhat(c') - ( mu_L(c) - sqrt(beta) sigma_L(c) + alpha ||c - c'|| ) ]_+
with Lhat(c') = min over trained models i of V[i, c'] (Eq. 4, the observed table). The
performance form (the paper's, J = -L) is
    a(c) = mean over c' of [ mu_J(c) + sqrt(beta) sigma_J(c) - alpha ||c - c'|| - Jhat(c') ]_+
and equals the loss form term by term when J = -L. With the true own-context loss as mu, sigma = 0
and a table that obeys Eq. 6 exactly, a(c) is the exact greedy gain of the coverage objective
(Eq. 5): mean over c' of [Lhat(c') - V[c, c']]_+.
"""

from __future__ import annotations

import math

import numpy as np
from jaxtyping import Float

from cnmhe.contextual._space import pairwise_distances

BETA_PAPER = 1.0  # the paper's exploration trade-off
ALPHA_PAPER = 1e-3  # the paper's slope of the generalisation gap (Eq. 6)

# Before any model is trained nothing is covered: Lhat = +inf makes every gain infinite, which is
# why the first pick is the centre of the space (no acquisition is formed at step 0).
UNTRAINED_LOSS = math.inf


def _check(beta: float, alpha: float) -> None:
    if not (math.isfinite(beta) and beta >= 0):
        raise ValueError(f"beta must be a finite number >= 0, got {beta!r}")
    if not (math.isfinite(alpha) and alpha >= 0):
        raise ValueError(f"alpha must be a finite number >= 0, got {alpha!r}")


def observed_best_loss(rows: Float[np.ndarray, "k n"], n: int,
                       untrained: float = UNTRAINED_LOSS) -> Float[np.ndarray, " n"]:
    """Lhat(c') = min over the trained models' rows of V (Eq. 4); `untrained` when k = 0."""
    rows = np.asarray(rows, float).reshape(-1, n)
    if rows.shape[0] == 0:
        return np.full(n, float(untrained))
    return rows.min(axis=0)


def acquisition_loss(mu: Float[np.ndarray, " m"], sigma: Float[np.ndarray, " m"],
                     lhat: Float[np.ndarray, " n"], distances: Float[np.ndarray, "m n"],
                     beta: float = BETA_PAPER, alpha: float = ALPHA_PAPER
                     ) -> Float[np.ndarray, " m"]:
    """Eq. 7 in loss form for m candidates against n evaluation contexts (NumPy).

    Args:
        mu, sigma: (m,) GP mean and std of each candidate's own-context loss.
        lhat: (n,) best observed loss per context (Eq. 4); +inf entries give +inf.
        distances: (m, n) ||c - c'|| in the embedding (the Eq. 6 distance).
        beta: exploration weight (optimism: the loss is taken sqrt(beta) sigma lower).
        alpha: gap slope, loss units per embedding unit.
    Returns:
        (m,) mean predicted improvement; larger is a better next context.
    """
    _check(beta, alpha)
    optimistic = np.asarray(mu, float) - math.sqrt(beta) * np.asarray(sigma, float)
    transfer = optimistic[:, None] + alpha * np.asarray(distances, float)
    return np.mean(np.maximum(np.asarray(lhat, float)[None, :] - transfer, 0.0), axis=1)


def acquisition_performance(mu: Float[np.ndarray, " m"], sigma: Float[np.ndarray, " m"],
                            jhat: Float[np.ndarray, " n"], distances: Float[np.ndarray, "m n"],
                            beta: float = BETA_PAPER, alpha: float = ALPHA_PAPER
                            ) -> Float[np.ndarray, " m"]:
    """Eq. 7 as printed (maximise a performance J): mu, sigma of J, jhat = max over models."""
    _check(beta, alpha)
    optimistic = np.asarray(mu, float) + math.sqrt(beta) * np.asarray(sigma, float)
    transfer = optimistic[:, None] - alpha * np.asarray(distances, float)
    return np.mean(np.maximum(transfer - np.asarray(jhat, float)[None, :], 0.0), axis=1)


def fit_alpha(V_rows: Float[np.ndarray, "k n"], trained_idx, embedding: Float[np.ndarray, "n d"]
              ) -> float:
    """Least-squares slope of the generalisation gap (Eq. 6) from observed rows of V.

    Fits V[i, c'] - V[i, c_i] = alpha ||c_i - c'|| through the origin over every observed pair:
    alpha = sum(gap * dist) / sum(dist^2), clipped at >= 0 (0 when all distances vanish). The
    rows are computed anyway, so this costs nothing; the notes measured that the paper's 1e-3 makes
    the gap term vanish for contexts O(1) apart.

    Args:
        V_rows: (k, n) losses of the k trained models on all n contexts.
        trained_idx: (k,) the context each model was trained on.
        embedding: (n, d) embedded contexts.
    """
    V_rows = np.atleast_2d(np.asarray(V_rows, float))
    idx = np.asarray(trained_idx, int).reshape(-1)
    emb = np.asarray(embedding, float)
    if V_rows.shape != (idx.size, emb.shape[0]):
        raise ValueError(f"fit_alpha: V_rows must have shape (k, n) = ({idx.size}, "
                         f"{emb.shape[0]}), got {V_rows.shape}")
    if not np.all(np.isfinite(V_rows)):
        raise ValueError("fit_alpha: V_rows must be finite")
    gap = V_rows - V_rows[np.arange(idx.size), idx][:, None]
    dist = pairwise_distances(emb[idx], emb)
    denom = float(np.sum(dist**2))
    if denom == 0.0:
        return 0.0
    return max(float(np.sum(gap * dist)) / denom, 0.0)
