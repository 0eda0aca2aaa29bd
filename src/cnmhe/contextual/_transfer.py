"""A GP over pairs (training context c, evaluation context c'): a model of the whole table V.

The paper's GP (Eq. 7) sees only the diagonal V[c_i, c_i] of the observed rows, and the slope of
Eq. 6 is a single number. Every trained model is evaluated on every context anyway, so each pick
yields n observations, not one. This model uses all of them:

    V(c, c') = b0 + alpha ||c - c'|| + a(c) + b(c') + g(c' - c) + eps,

    b0          the intercept (flat prior, generalised least squares);
    alpha       the generalisation-gap slope of Eq. 6, a random effect alpha ~ N(0, s_alpha^2)
                (covariance s_alpha^2 ||c1 - c1'|| ||c2 - c2'||): fitted to the rows, not fixed
                at the paper's 1e-3, and uncertain while few rows exist;
    a(c)        how good a model trained on c is overall (RBF, scale s_a, length l_a);
    b(c')       how hard context c' is for every model (RBF, s_b, l_b): shared by all rows, so
                it is learned from the first row and no longer confuses the own-context values;
    g(c' - c)   the shape of the transfer loss as a function of the displacement (RBF with one
                length per dimension, s_g, l_g): anisotropy and curvature that ||c - c'|| misses;
    eps         independent noise (s_n).

Hyper-parameters (the log of s_a, l_a, s_b, l_b, s_g, l_g..., s_alpha, s_n) are fitted to the
observed rows by maximising the restricted marginal likelihood (REML: b0 integrated out under a
flat prior) plus a weak log-normal prior, with analytic gradients. The targets are standardised
by the observed mean and std (floored like the diagonal GP's, see GPConfig). Prediction is
universal kriging: the mean's coefficient uncertainty enters the predictive variance.

NumPy and SciPy; it runs between training runs. Cost O((k n)^3) for k rows of n contexts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, NamedTuple, overload

import numpy as np
from jaxtyping import Float
from scipy.linalg import cho_factor, cho_solve
from scipy.optimize import minimize
from threadpoolctl import threadpool_limits

TRANSFER_MAX_CONTEXTS = 200  # k n pairs enter one Cholesky: keep k n in the low thousands

# Prior medians and log-spreads of the hyper-parameters, in standardised target units and
# embedding units (contexts in [0, 1]^d). Weak: they only matter while a handful of rows exist.
_PRIOR_A = (None, 0.5)  # s_a: median from TransferConfig.quality_prior, log-spread
_PRIOR_B = (0.5, 1.0)  # s_b
_PRIOR_G = (0.5, 1.0)  # s_g
_PRIOR_LENGTH = (1.0, 0.75)  # l_a, l_b, l_g per dimension: the paper's RBF length scale 1.0
_PRIOR_SLOPE = (0.5, 1.0)  # s_alpha: prior std of the slope alpha, per embedding unit
_PRIOR_NOISE = (0.05, 1.5)  # s_n
_BOUNDS_SCALE = (1e-3, 10.0)
_BOUNDS_LENGTH = (0.05, 5.0)
_BOUNDS_NOISE = (1e-3, 1.0)


@dataclass(frozen=True)
class TransferConfig:
    """Options of the transfer selector (GP over pairs plus the expected coverage gain).

    Attributes:
        kappa: optimism of the expected gain: each predicted entry is taken kappa * sigma lower
            before the expectation (0 = the plain expected gain, which already rewards
            uncertainty; the role of beta in Eq. 7).
        std_floor: relative floor of the target scale, as GPConfig.std_floor.
        quality_prior: prior median of s_a, how much a model's overall loss varies with the
            context it was trained on, as a fraction of the mean loss (0.1: the assumption
            GPConfig.std_floor makes for the own-context losses). One row cannot measure it.
        restarts: extra optimiser starts beside the prior medians and the previous fit.
    """

    kappa: float = 0.0
    std_floor: float = 0.1
    quality_prior: float = 0.1
    restarts: int = 1

    def __post_init__(self):
        for name in ("kappa", "std_floor", "quality_prior"):
            value = getattr(self, name)
            low = 0.0 if name == "kappa" else 1e-12  # the other two scale a log-normal prior
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= low):
                raise ValueError(f"TransferConfig.{name} must be a finite number "
                                 f"{'>= 0' if low == 0 else '> 0'}, got {value!r}")
        if isinstance(self.restarts, bool) or not isinstance(self.restarts, int) \
                or self.restarts < 0:
            raise ValueError(f"TransferConfig.restarts must be an integer >= 0, got "
                             f"{self.restarts!r}")


class TransferFit(NamedTuple):
    """A fitted pair GP (standardised units inside; `predict_rows` returns loss units).

    Attributes:
        log_theta: (7 + d,) log of s_a, l_a, s_b, l_b, s_g, l_g (d of them), s_alpha, s_n.
        coef: (1,) b0 of the mean, standardised units.
        mean, scale: target standardisation y_std = (V - mean) / scale.
        x, z: (N, d) training and evaluation contexts of the N observed pairs.
        chol: Cholesky factor of the (N, N) covariance; resid: K^-1 (y - H coef), (N,).
        kinv_h: (N, 1) K^-1 H; a_inv: (1, 1) (H^T K^-1 H)^-1.
        nll: negative log restricted likelihood plus prior at the optimum.
    """

    log_theta: np.ndarray
    coef: np.ndarray
    mean: float
    scale: float
    x: np.ndarray
    z: np.ndarray
    chol: tuple
    resid: np.ndarray
    kinv_h: np.ndarray
    a_inv: np.ndarray
    nll: float

    @property
    def alpha(self) -> float:
        """Posterior mean of the generalisation-gap slope of Eq. 6, loss units per embedding
        unit."""
        s_alpha2 = math.exp(2 * self.log_theta[-2])
        dist = np.linalg.norm(self.z - self.x, axis=1)
        return float(s_alpha2 * (dist @ self.resid) * self.scale)


def _prior(d: int, s_a: float
           ) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float]]]:
    """(medians of log theta, log spreads, bounds) in the layout of TransferFit.log_theta;
    `s_a` the median of the model-quality scale (standardised units)."""
    ell, lls = _PRIOR_LENGTH
    med = [s_a, ell, _PRIOR_B[0], ell, _PRIOR_G[0], *([ell] * d), _PRIOR_SLOPE[0],
           _PRIOR_NOISE[0]]
    spread = [_PRIOR_A[1], lls, _PRIOR_B[1], lls, _PRIOR_G[1], *([lls] * d), _PRIOR_SLOPE[1],
              _PRIOR_NOISE[1]]
    bounds = ([_BOUNDS_SCALE, _BOUNDS_LENGTH] * 2 + [_BOUNDS_SCALE]
              + [_BOUNDS_LENGTH] * d + [_BOUNDS_SCALE, _BOUNDS_NOISE])
    logb = [(math.log(lo), math.log(hi)) for lo, hi in bounds]
    return np.log(med), np.asarray(spread, float), logb


def _basis(x: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(N, 1) the mean's basis: the intercept b0 (flat prior)."""
    return np.ones((len(x), 1))


def _sq(u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(N, M, d) squared coordinate differences."""
    return (u[:, None, :] - v[None, :, :]) ** 2


def _geometry(x, z, x2, z2) -> tuple[np.ndarray, ...]:
    """Squared distances between pairs: training contexts (N, M), evaluation contexts (N, M),
    displacements c' - c per dimension (N, M, d); and the products of the pairs' Eq. 6
    distances ||c - c'|| (N, M)."""
    dd = np.outer(np.linalg.norm(z - x, axis=1), np.linalg.norm(z2 - x2, axis=1))
    return _sq(x, x2).sum(-1), _sq(z, z2).sum(-1), _sq(z - x, z2 - x2), dd


@overload
def _cov(log_theta: np.ndarray, geometry, grad: Literal[False] = False) -> np.ndarray: ...
@overload
def _cov(log_theta: np.ndarray, geometry, grad: Literal[True]
         ) -> tuple[np.ndarray, list[np.ndarray]]: ...
def _cov(log_theta: np.ndarray, geometry, grad: bool = False
         ) -> np.ndarray | tuple[np.ndarray, list[np.ndarray]]:
    """Covariance between two sets of pairs (from their `_geometry`) without the noise; with
    grad also the list of its derivatives by each log hyper-parameter except the noise's."""
    da, db, dg, dd = geometry
    d = dg.shape[-1]
    th = np.exp(log_theta)
    s_a, l_a, s_b, l_b, s_g = th[:5]
    l_g, s_alpha = th[5:5 + d], th[5 + d]
    ka = s_a**2 * np.exp(-0.5 * da / l_a**2)
    kb = s_b**2 * np.exp(-0.5 * db / l_b**2)
    kg = s_g**2 * np.exp(-0.5 * (dg @ (1.0 / l_g**2)))
    kl = s_alpha**2 * dd  # alpha ~ N(0, s_alpha^2): the slope of Eq. 6 as a random effect
    total = ka + kb + kg + kl
    if not grad:
        return total
    parts = [2 * ka, ka * da / l_a**2, 2 * kb, kb * db / l_b**2, 2 * kg]
    parts += [kg * dg[..., m] / l_g[m] ** 2 for m in range(d)]
    return total, [*parts, 2 * kl]


def _nll(log_theta, geometry, y, H, mu0, sd0):
    """Negative log restricted likelihood plus prior, and its gradient by log theta."""
    N = len(y)
    s_n2 = math.exp(2 * log_theta[-1])
    Kf, parts = _cov(log_theta, geometry, grad=True)
    K = Kf + (s_n2 + 1e-8) * np.eye(N)
    try:
        c = cho_factor(K, lower=True, check_finite=False)
    except np.linalg.LinAlgError:
        return 1e10, np.zeros_like(log_theta)
    kinv = cho_solve(c, np.eye(N), check_finite=False)
    kinv_y, kinv_h = kinv @ y, kinv @ H
    A = H.T @ kinv_h + 1e-10 * np.eye(H.shape[1])
    a_inv = np.linalg.inv(A)
    coef = a_inv @ (H.T @ kinv_y)
    py = kinv_y - kinv_h @ coef  # P y, P = K^-1 - K^-1 H A^-1 H^T K^-1
    P = kinv - kinv_h @ a_inv @ kinv_h.T
    logdet = 2 * np.sum(np.log(np.diag(c[0]))) + np.linalg.slogdet(A)[1]
    value = 0.5 * float(y @ py) + 0.5 * logdet
    # d nll / d theta = 0.5 tr(P dK) - 0.5 (Py)^T dK (Py): one contraction for every part
    W = P - np.outer(py, py)
    g = np.array([0.5 * np.vdot(W, dK) for dK in parts] + [s_n2 * float(np.trace(W))])
    dev = (log_theta - mu0) / sd0
    return value + 0.5 * float(dev @ dev), g + dev / sd0


def _pairs(rows, trained, embedding):
    rows = np.atleast_2d(np.asarray(rows, float))
    idx = np.asarray(trained, int).reshape(-1)
    emb = np.asarray(embedding, float)
    n = emb.shape[0]
    if rows.shape != (idx.size, n) or idx.size == 0:
        raise ValueError(f"transfer model: rows must have shape (k, n) = ({idx.size}, {n}) with "
                         f"k >= 1, got {rows.shape}")
    if not np.all(np.isfinite(rows)):
        raise ValueError("transfer model: the observed rows of V must be finite")
    if np.any(idx < 0) or np.any(idx >= n) or len(set(idx.tolist())) != idx.size:
        raise ValueError(f"transfer model: trained indices {idx.tolist()} must be distinct "
                         f"contexts in 0..{n - 1}")
    x = np.repeat(emb[idx], n, axis=0)
    z = np.tile(emb, (idx.size, 1))
    return x, z, rows.reshape(-1)


def fit_transfer(rows: Float[np.ndarray, "k n"], trained, embedding: Float[np.ndarray, "n d"],
                 config: TransferConfig = TransferConfig(),
                 start: np.ndarray | None = None) -> TransferFit:
    """Fit the pair GP to the k observed rows of V.

    Args:
        rows: (k, n) losses of the k trained models on all n contexts (rows of V).
        trained: (k,) the context each model was trained on.
        embedding: (n, d) embedded contexts in [0, 1]^d.
        config: TransferConfig (restarts, std floor).
        start: log hyper-parameters to start from (e.g. the previous step's fit).
    Returns:
        TransferFit at the best optimum found (deterministic: fixed starts, L-BFGS-B).
    """
    # The matrices are small (k n <= a few hundred): one BLAS thread is many times faster than
    # a pool that competes for busy cores.
    with threadpool_limits(1):
        return _fit(rows, trained, embedding, config, start)


def _fit(rows, trained, embedding, config: TransferConfig, start) -> TransferFit:
    x, z, v = _pairs(rows, trained, embedding)
    d = x.shape[1]
    mean = float(np.mean(v))
    scale = max(float(np.std(v)), config.std_floor * float(np.mean(np.abs(v))), 1e-12)
    y = (v - mean) / scale
    H = _basis(x, z)
    # the model-quality scale s_a is not identified by one row: its prior median is a stated
    # fraction of the loss level, in standardised units
    s_a = max(config.quality_prior * float(np.mean(np.abs(v))) / scale, _BOUNDS_SCALE[0])
    mu0, sd0, bounds = _prior(d, s_a)
    geo = _geometry(x, z, x, z)
    starts = [mu0]
    if start is not None and np.shape(start) == mu0.shape:
        starts.append(np.clip(start, [b[0] for b in bounds], [b[1] for b in bounds]))
    rng = np.random.default_rng(0)
    starts += [mu0 + 0.5 * sd0 * rng.standard_normal(mu0.size) for _ in range(config.restarts)]
    fits = [minimize(_nll, s0, args=(geo, y, H, mu0, sd0), jac=True, method="L-BFGS-B",
                     bounds=bounds, options={"maxiter": 200}) for s0 in starts]
    best = min(fits, key=lambda res: res.fun)  # the first of the lowest, as a loop with <
    th = np.asarray(best.x, float)
    K = _cov(th, geo) + (math.exp(2 * th[-1]) + 1e-8) * np.eye(len(y))
    c = cho_factor(K, lower=True)
    kinv_h = cho_solve(c, H)
    a_inv = np.linalg.inv(H.T @ kinv_h + 1e-10 * np.eye(H.shape[1]))
    coef = a_inv @ (H.T @ cho_solve(c, y))
    resid = cho_solve(c, y - H @ coef)
    return TransferFit(th, coef, mean, scale, x, z, c, resid, kinv_h, a_inv, float(best.fun))


def predict_rows(fit: TransferFit, candidates, embedding: Float[np.ndarray, "n d"],
                 noise: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Predicted rows of V for models trained on `candidates`: (mu, sigma), each (m, n).

    Args:
        fit: a TransferFit.
        candidates: (m,) context indices of the models to predict.
        embedding: (n, d) the embedded contexts (the same space as the fit).
        noise: include the noise variance s_n^2 (predict a measured entry of V, default) or not
            (the smooth part only).
    Returns:
        mu, sigma in loss units; rows of trained contexts are predicted too (near the data).
    """
    with threadpool_limits(1):
        return _predict(fit, candidates, embedding, noise)


def _predict(fit: TransferFit, candidates, embedding, noise: bool):
    emb = np.asarray(embedding, float)
    idx = np.asarray(candidates, int).reshape(-1)
    m, n = idx.size, emb.shape[0]
    xq = np.repeat(emb[idx], n, axis=0)
    zq = np.tile(emb, (m, 1))
    th = fit.log_theta
    kq = _cov(th, _geometry(xq, zq, fit.x, fit.z))  # (m n, N)
    hq = _basis(xq, zq)
    mu = hq @ fit.coef + kq @ fit.resid
    kinv_kq = cho_solve(fit.chol, kq.T)  # (N, m n)
    # k(p, p): s^2 of each RBF term plus s_alpha^2 ||c - c'||^2 of the slope
    prior = float(np.sum(np.exp(2 * th[[0, 2, 4]]))) + math.exp(2 * th[-2]) * np.sum(
        (zq - xq) ** 2, axis=1)
    if noise:
        prior += math.exp(2 * th[-1])
    r = hq - kq @ fit.kinv_h  # (m n, 2): the mean-coefficient part of universal kriging
    var = prior - np.sum(kq * kinv_kq.T, axis=1) + np.sum((r @ fit.a_inv) * r, axis=1)
    sigma = np.sqrt(np.maximum(var, 0.0))
    return ((fit.mean + fit.scale * mu).reshape(m, n),
            (fit.scale * sigma).reshape(m, n))
