"""Selection baselines and the coverage objective (Eq. 5), plus a synthetic selection study.

Coverage loss of a set S of trained models: G(S) = mean over c' of min over i in S of V[i, c'],
the expected best loss under uniform contexts (Eqs. 4-5). M - G(S), with M >= every entry, is
monotone submodular (facility location), so oracle greedy is within (1 - 1/e) of the best subset.
Rows of V are models, columns contexts; model i was trained on context i wherever V is square.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from jaxtyping import Float, Int

from cnmhe.contextual._selection import SelectionConfig, select_contexts
from cnmhe.contextual._space import ContextSpace, pairwise_distances


def _table(V) -> np.ndarray:
    V = np.asarray(V, float)
    if V.ndim != 2 or V.shape[0] == 0 or not np.all(np.isfinite(V)):
        raise ValueError(f"V must be a finite (models, contexts) table, got shape {V.shape}")
    return V


def coverage_loss(V: Float[np.ndarray, "m n"], subset: Sequence[int]) -> float:
    """Mean over contexts of the best loss among the models in `subset` (Eq. 5's objective)."""
    V = _table(V)
    subset = list(subset)
    if not subset:
        raise ValueError("coverage_loss: subset is empty; give at least one model index")
    return float(V[subset].min(axis=0).mean())


def budget_trace(V: Float[np.ndarray, "m n"], order: Sequence[int] | Int[np.ndarray, " k"]
                 ) -> Float[np.ndarray, " k"]:
    """Coverage loss of the first k picks of `order`, for k = 1..len(order)."""
    V = _table(V)
    return np.minimum.accumulate(V[list(order)], axis=0).mean(axis=1)


def random_order(n: int, seed: int) -> tuple[int, ...]:
    """A uniformly random order of the n contexts (NumPy Generator seeded by `seed`)."""
    return tuple(int(i) for i in np.random.default_rng(seed).permutation(n))


def _greedy(cost: np.ndarray, budget: int | None, start: Sequence[int]) -> tuple[int, ...]:
    """Greedy minimisation of mean_c' min_{i in S} cost[i, c'] (ties: lowest index)."""
    m = cost.shape[0]
    k = m if budget is None else budget
    if not 1 <= k <= m:
        raise ValueError(f"budget must be in 1..{m}, got {k}")
    order = [int(i) for i in start]
    best = cost[order].min(axis=0) if order else np.full(cost.shape[1], np.inf)
    while len(order) < k:
        value = np.minimum(best[None, :], cost).mean(axis=1)
        value[order] = np.inf
        pick = int(np.argmin(value))
        order.append(pick)
        best = np.minimum(best, cost[pick])
    return tuple(order)


def oracle_greedy(V: Float[np.ndarray, "m n"], budget: int | None = None,
                  start: Sequence[int] = ()) -> tuple[int, ...]:
    """Greedy on the full table: each step adds the model with the largest coverage gain.

    `start` lists models already picked (e.g. the centre, to compare with the GP rule).
    """
    return _greedy(_table(V), budget, start)


def kmedian_greedy(embedding: Float[np.ndarray, "n d"], budget: int | None = None
                   ) -> tuple[int, ...]:
    """Geometric coverage: greedy k-median on the embedding (needs no table at all).

    The notes found it as good as the GP rule where the generalisation gap dominates.
    """
    emb = np.asarray(embedding, float)
    return _greedy(pairwise_distances(emb, emb), budget, ())


def brute_force(V: Float[np.ndarray, "m n"], k: int) -> tuple[tuple[int, ...], float]:
    """The exact best subset of k models and its coverage loss (fine for 13 contexts)."""
    V = _table(V)
    if not 1 <= k <= V.shape[0]:
        raise ValueError(f"brute_force: k must be in 1..{V.shape[0]}, got {k}")
    best_subset, best_loss = (), np.inf
    for subset in itertools.combinations(range(V.shape[0]), k):
        loss = V[list(subset)].min(axis=0).mean()
        if loss < best_loss:  # strict: the first subset in lexicographic order wins ties
            best_subset, best_loss = subset, loss
    return best_subset, float(best_loss)


@dataclass(frozen=True, eq=False)
class StudyResult:
    """Coverage loss (Eq. 5) after k picks, for each k in `ks`, by selection method.

    Attributes:
        ks: (b,) budgets.
        traces: method -> (b,) coverage loss; methods: gp_paper, gp_fitted, transfer,
            random_mean, random_p5, random_p95, kmedian, oracle_greedy, brute_force.
        orders: method -> full pick order (gp_paper, gp_fitted, transfer, kmedian,
            oracle_greedy).
    """

    ks: tuple[int, ...]
    traces: dict[str, np.ndarray]
    orders: dict[str, tuple[int, ...]]

    def gap_closed(self, method: str) -> np.ndarray:
        """(b,) fraction of the random-mean to oracle-greedy gap a method closes (1 = oracle);
        NaN where the gap is zero."""
        rand, orac = self.traces["random_mean"], self.traces["oracle_greedy"]
        gap = rand - orac
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(gap > 0, (rand - self.traces[method]) / np.where(gap > 0, gap, 1),
                            np.nan)


def selection_study(V: Float[np.ndarray, "n n"], space: ContextSpace, ks: Sequence[int],
                    n_random: int = 200, seed: int = 0,
                    config: SelectionConfig = SelectionConfig()) -> StudyResult:
    """Compare the selectors (paper and fitted alpha, Eq. 7; the transfer model) with the
    baselines on a full loss table.

    Args:
        V: (n, n) loss table, V[i, c'] = loss of the model trained on context i on context c'.
        space: the n contexts (its embedding drives the GP, the distances and k-median).
        ks: budgets to report, each in 1..n.
        n_random: number of random orders (their mean and 5-95 % band are reported).
        seed: seed of the random orders.
        config: base SelectionConfig of the Eq. 7 variants (alpha_mode overridden); the
            transfer selector runs with SelectionConfig.from_selector("transfer").
    """
    V = _table(V)
    n = space.n
    if V.shape != (n, n):
        raise ValueError(f"selection_study: V must be (n, n) = ({n}, {n}) with model i trained "
                         f"on context i, got {V.shape}")
    ks = tuple(int(k) for k in ks)
    if not ks or any(not 1 <= k <= n for k in ks):
        raise ValueError(f"selection_study: ks must be budgets in 1..{n}, got {ks}")
    if n_random < 1:
        raise ValueError(f"selection_study: n_random must be >= 1, got {n_random}")
    K, at = max(ks), np.asarray(ks) - 1
    orders: dict[str, tuple[int, ...]] = {}
    for mode in ("paper", "fitted"):
        cfg = replace(config, alpha_mode=mode, sense="loss")
        orders[f"gp_{mode}"] = select_contexts(space, K, lambda i: V[i], cfg).order
    transfer = SelectionConfig.from_selector("transfer")
    orders["transfer"] = select_contexts(space, K, lambda i: V[i], transfer).order
    orders["kmedian"] = kmedian_greedy(space.embedding, K)
    orders["oracle_greedy"] = oracle_greedy(V, K)
    traces = {name: budget_trace(V, order)[at] for name, order in orders.items()}
    rng = np.random.default_rng(seed)
    rand = np.stack([budget_trace(V, rng.permutation(n)[:K])[at] for _ in range(n_random)])
    traces["random_mean"] = rand.mean(axis=0)
    traces["random_p5"], traces["random_p95"] = np.percentile(rand, [5, 95], axis=0)
    traces["brute_force"] = np.array([brute_force(V, k)[1] for k in ks])
    return StudyResult(ks, traces, orders)
