"""Expected gain in coverage (Eq. 5's objective) of training one more context, and the first
pick under the prior.

Coverage loss of a bank S: G(S) = mean over c' of Lhat(c'), Lhat(c') = min over i in S of
V[i, c'] (Eqs. 4-5). Adding a model trained on c lowers it by
    gain(c) = mean over c' of [Lhat(c') - V(c, c')]_+ .
With V(c, c') ~ N(mu, sigma^2) (the transfer model's marginal prediction), the expectation of
each term is the expected improvement
    E[(L - V)_+] = (L - mu) Phi(u) + sigma phi(u),  u = (L - mu) / sigma,
and the expectation of the mean is the mean of the expectations (linearity: no joint needed).
With sigma = 0 it is the exact greedy gain on the true table.
"""

from __future__ import annotations

import math

import numpy as np
from jaxtyping import Float
from scipy.special import ndtr

from cnmhe.contextual._space import pairwise_distances

_SQRT_2PI = math.sqrt(2 * math.pi)


def expected_improvement(mu, sigma, best) -> np.ndarray:
    """E[(best - V)_+] for V ~ N(mu, sigma^2), elementwise (broadcast); sigma = 0 gives
    (best - mu)_+, best = +inf gives +inf."""
    mu, sigma, best = np.broadcast_arrays(*(np.asarray(a, float) for a in (mu, sigma, best)))
    shape = mu.shape
    mu, sigma, best = (a.reshape(-1) for a in (mu, sigma, best))
    out = np.maximum(best - mu, 0.0)
    pos = (sigma > 0) & np.isfinite(best)
    u = (best[pos] - mu[pos]) / sigma[pos]
    out[pos] = (best[pos] - mu[pos]) * ndtr(u) + sigma[pos] * np.exp(-0.5 * u**2) / _SQRT_2PI
    return out.reshape(shape)


def expected_gain(mu: Float[np.ndarray, "m n"], sigma: Float[np.ndarray, "m n"],
                  lhat: Float[np.ndarray, " n"], kappa: float = 0.0) -> Float[np.ndarray, " m"]:
    """Expected drop of the coverage loss (Eq. 5) from adding each of m candidate models.

    Args:
        mu, sigma: (m, n) predicted loss of each candidate's model on every context, and its
            standard deviation (loss units).
        lhat: (n,) the bank's best loss per context (Eq. 4).
        kappa: optimism: the entries are taken kappa * sigma lower first (0 = plain
            expectation).
    Returns:
        (m,) expected gain, loss units; larger is a better next context.
    """
    if not (math.isfinite(kappa) and kappa >= 0):
        raise ValueError(f"expected_gain: kappa must be a finite number >= 0, got {kappa!r}")
    mu, sigma = np.asarray(mu, float), np.asarray(sigma, float)
    return expected_improvement(mu - kappa * sigma, sigma, np.asarray(lhat, float)[None, :]
                                ).mean(axis=1)


def prior_first_pick(embedding: Float[np.ndarray, "n d"]) -> int:
    """First pick under the prior: the 1-median of the space (lowest index on ties).

    Before any model exists every gain is infinite (Lhat = +inf), so the rule becomes: minimise
    the expected coverage loss of a single model, E[mean over c' of V(c, c')]. In the transfer
    model the effects a, b, g have prior mean zero, so this is b0 + E[alpha] mean over c' of
    ||c - c'||. Eq. 6 assumes alpha > 0 (the fit's Gaussian prior on alpha is centred at 0 only
    to let the data set its size), and for any positive E[alpha] the minimiser is the context
    with the smallest mean distance to the others. The space's centre is that point when the
    contexts sit symmetrically around it (the paper's 13 wind contexts, in either embedding).
    """
    emb = np.asarray(embedding, float)
    dist = pairwise_distances(emb, emb).mean(axis=1)
    return int(np.flatnonzero(dist <= dist.min() + 1e-12)[0])
