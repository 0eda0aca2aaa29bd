"""Sequential context selection: the outer loop of Algorithm 1 (Eqs. 4-7).

First pick: the context nearest the centre of the embedding box (no model, no acquisition). Then,
at every step: fit the GP on (embedded trained contexts, own-context losses V[i, c_i]), form the
acquisition (Eq. 7) over every untrained candidate, pick the argmax (lowest index on ties), train
and evaluate the model (one row of V), repeat until the budget K is spent.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from cnmhe.contextual._acquisition import (
    ALPHA_PAPER,
    BETA_PAPER,
    acquisition_loss,
    acquisition_performance,
    fit_alpha,
)
from cnmhe.contextual._gp import GPConfig, gp_predict
from cnmhe.contextual._space import ContextSpace
from cnmhe.contextual._table import PerformanceTable

AlphaMode = Literal["paper", "fitted"]
ALPHA_MODES: tuple[str, ...] = ("paper", "fitted")
Sense = Literal["loss", "performance"]
SENSES: tuple[str, ...] = ("loss", "performance")


@dataclass(frozen=True)
class SelectionConfig:
    """Options of `select_contexts`.

    Attributes:
        beta: exploration weight of Eq. 7 (paper 1.0; the notes found 0 often as good).
        alpha_mode: "paper" uses `alpha` throughout; "fitted" refits the gap slope (Eq. 6) by
            `fit_alpha` on the observed rows after each model.
        alpha: the fixed slope of "paper" mode (paper 1e-3), loss units per embedding unit.
        sense: "loss" if train_and_evaluate returns losses (lower is better), "performance" if
            it returns a performance J (higher is better, Eq. 7 as printed).
        gp: the GP hyper-parameters.
    """

    beta: float = BETA_PAPER
    alpha_mode: AlphaMode = "paper"
    alpha: float = ALPHA_PAPER
    sense: Sense = "loss"
    gp: GPConfig = field(default_factory=GPConfig)

    def __post_init__(self):
        if self.alpha_mode not in ALPHA_MODES:
            raise ValueError(f"SelectionConfig.alpha_mode must be one of {ALPHA_MODES}, got "
                             f"{self.alpha_mode!r}")
        if self.sense not in SENSES:
            raise ValueError(f"SelectionConfig.sense must be one of {SENSES}, got "
                             f"{self.sense!r}")
        for name in ("beta", "alpha"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"SelectionConfig.{name} must be a finite number >= 0, got "
                                 f"{value!r}")


@dataclass(frozen=True, eq=False)
class SelectionTrace:
    """Everything the selection saw and decided (NumPy arrays, step-major).

    Attributes:
        order: (K,) context indices in the order they were picked.
        names: (K,) their names.
        rows: (K, n) row of V returned for each picked context (as returned: losses, or
            performances when config.sense == "performance").
        acquisition: (K, n) Eq. 7 over all contexts at each step; NaN at step 0 (centre pick)
            and at already-trained contexts.
        mu, sigma: (K, n) GP posterior over all contexts at each step; NaN at step 0.
        alpha: (K,) gap slope used at each step; NaN at step 0.
        best: (K, n) Lhat (or Jhat) before each step's pick; +inf (-inf) at step 0.
        config: the SelectionConfig used.
    """

    order: tuple[int, ...]
    names: tuple[str, ...]
    rows: np.ndarray
    acquisition: np.ndarray
    mu: np.ndarray
    sigma: np.ndarray
    alpha: np.ndarray
    best: np.ndarray
    config: SelectionConfig

    def to_table(self, space: ContextSpace, metric: str, seeds=(), command: str = "",
                 notes: str = "") -> PerformanceTable:
        """The K observed rows as a PerformanceTable (models named by their contexts)."""
        if self.config.sense != "loss":
            raise ValueError("SelectionTrace.to_table: the table stores losses; this trace holds "
                             "performances (sense='performance'): negate them first")
        return PerformanceTable(self.rows, self.names, space.names, metric, tuple(seeds),
                                command, notes)

    def coverage(self) -> np.ndarray:
        """(K,) mean over contexts of the best row so far (Eq. 5's objective) after each pick."""
        running = (np.minimum if self.config.sense == "loss" else np.maximum).accumulate(
            self.rows, axis=0)
        return running.mean(axis=1)


def _check_budget(budget, n: int) -> int:
    if isinstance(budget, bool) or not isinstance(budget, int | np.integer):
        raise ValueError(f"budget K must be an integer in 1..{n}, got {budget!r}")
    if not 1 <= budget <= n:
        raise ValueError(f"budget K = {budget} is outside 1..{n} (the number of contexts); "
                         "train at least one model and at most one per context")
    return int(budget)


def select_contexts(space: ContextSpace, budget: int,
                    train_and_evaluate: Callable[[int], np.ndarray],
                    config: SelectionConfig = SelectionConfig(),
                    progress: Callable[[int, int, int], None] | None = None) -> SelectionTrace:
    """Pick K contexts one at a time by the GP acquisition (Algorithm 1, outer loop).

    Args:
        space: the candidate contexts (n, embedded in [0, 1]^d).
        budget: K, the number of models to train, 1 <= K <= n.
        train_and_evaluate: index -> (n,) row of V: the new model's loss (or performance) on
            every context of `space`, in its order. Called exactly K times, never twice for one
            context.
        config: acquisition, GP and sign options.
        progress: called as progress(step, K, index) after each model (step = 1..K).
    Returns:
        SelectionTrace of the whole run.
    """
    n = space.n
    budget = _check_budget(budget, n)
    sign = 1.0 if config.sense == "loss" else -1.0  # only to fit alpha on losses
    emb, dist = space.embedding, space.distances()
    nan = np.full(n, np.nan)
    order: list[int] = []
    rows: list[np.ndarray] = []
    record: dict[str, list] = {"acquisition": [], "mu": [], "sigma": [], "alpha": [], "best": []}
    for step in range(budget):
        if step == 0:
            pick = space.centre_index()
            acq, mu, sigma, alpha = nan, nan, nan, math.nan
            best = np.full(n, math.inf * sign)
        else:
            table = np.stack(rows)
            own = table[np.arange(step), order]
            pred = gp_predict(emb[order], own, emb, config.gp)
            mu, sigma = pred.mu, pred.sigma
            alpha = (config.alpha if config.alpha_mode == "paper"
                     else fit_alpha(sign * table, order, emb))
            if config.sense == "loss":
                best = table.min(axis=0)
                acq = acquisition_loss(mu, sigma, best, dist, config.beta, alpha)
            else:
                best = table.max(axis=0)
                acq = acquisition_performance(mu, sigma, best, dist, config.beta, alpha)
            acq = acq.copy()
            acq[order] = np.nan
            pick = int(np.nanargmax(acq))  # first maximum: ties go to the lowest index
        row = np.asarray(train_and_evaluate(pick), dtype=float)
        if row.shape != (n,):
            raise ValueError(f"train_and_evaluate({pick}) returned shape {row.shape}; expected "
                             f"({n},): the model's value on every context of the space")
        if not np.all(np.isfinite(row)):
            raise ValueError(f"train_and_evaluate({pick}) ({space.names[pick]}) returned "
                             "non-finite values; every context must be evaluated")
        order.append(pick)
        rows.append(row)
        for key, value in zip(record, (acq, mu, sigma, alpha, best), strict=True):
            record[key].append(value)
        if progress is not None:
            progress(step + 1, budget, pick)
    return SelectionTrace(tuple(order), tuple(space.names[i] for i in order), np.stack(rows),
                          np.stack(record["acquisition"]), np.stack(record["mu"]),
                          np.stack(record["sigma"]), np.asarray(record["alpha"]),
                          np.stack(record["best"]), config)
