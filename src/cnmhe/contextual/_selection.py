"""Sequential context selection: the outer loop of Algorithm 1 (Eqs. 4-7).

Three selectors (SELECTORS), one loop:
- "paper": the paper's rule. First pick the context nearest the centre of the embedding box (no
  model, no acquisition); then at every step fit the GP on (embedded trained contexts,
  own-context losses V[i, c_i]), form the acquisition (Eq. 7) with the paper's alpha = 1e-3.
- "fitted": the same with alpha of Eq. 6 refitted by least squares on the observed rows.
- "transfer": a GP over pairs (training, evaluation context) fitted to every observed row of V
  (`_transfer.py`) predicts the whole row of each untrained context; the pick is the largest
  expected gain in coverage (Eq. 5's objective, `_gain.py`). First pick: the same rule under the
  prior, i.e. the 1-median of the space (`prior_first_pick`).
The pick is the argmax over untrained candidates (lowest index on ties, to rounding:
`first_max`); the picked context is trained and evaluated (one row of V), until the budget K is
spent. `first` overrides the first pick's rule of any selector ("centre" or "prior").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Literal, cast

import numpy as np

from cnmhe.contextual._acquisition import (
    ALPHA_PAPER,
    BETA_PAPER,
    acquisition_loss,
    acquisition_performance,
    fit_alpha,
)
from cnmhe.contextual._gain import expected_gain, prior_first_pick
from cnmhe.contextual._gp import GPConfig, gp_predict
from cnmhe.contextual._space import ContextSpace
from cnmhe.contextual._table import PerformanceTable
from cnmhe.contextual._transfer import (
    TRANSFER_MAX_CONTEXTS,
    TransferConfig,
    fit_transfer,
    predict_rows,
)

AlphaMode = Literal["paper", "fitted"]
ALPHA_MODES: tuple[str, ...] = ("paper", "fitted")
Sense = Literal["loss", "performance"]
SENSES: tuple[str, ...] = ("loss", "performance")
Selector = Literal["paper", "fitted", "transfer"]
SELECTORS: tuple[str, ...] = ("paper", "fitted", "transfer")
# `cnmhe select`'s default: the selector that closes the most of the gap at K = 3 on average over
# benchmarks/bench_selection.py's reported problems (--seed 0, 192): fitted 42.1 %, transfer
# 41.4 %, paper 28.4 % (a tie within the intervals; transfer is ahead at K = 4..5, fitted at K = 2
# and at the lowest transfer slope, where neither reaches the paper's rule at K = 2..3)
DEFAULT_SELECTOR: Selector = "fitted"
FirstPick = Literal["centre", "prior"]
FIRST_PICKS: tuple[str, ...] = ("centre", "prior")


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
        gp: the GP hyper-parameters (paper and fitted selectors).
        transfer: None for the paper's acquisition (Eq. 7); a TransferConfig selects by the
            transfer model and the expected coverage gain (alpha_mode, alpha, beta and gp are
            then unused).
        first: the first pick's rule: "centre" (nearest the middle of the embedding box, the
            paper's and MBTL's) or "prior" (the 1-median, the expected-gain rule under the
            prior; see `prior_first_pick`).
    """

    beta: float = BETA_PAPER
    alpha_mode: AlphaMode = "paper"
    alpha: float = ALPHA_PAPER
    sense: Sense = "loss"
    gp: GPConfig = field(default_factory=GPConfig)
    transfer: TransferConfig | None = None
    first: FirstPick = "centre"

    def __post_init__(self):
        if self.alpha_mode not in ALPHA_MODES:
            raise ValueError(f"SelectionConfig.alpha_mode must be one of {ALPHA_MODES}, got "
                             f"{self.alpha_mode!r}")
        if self.sense not in SENSES:
            raise ValueError(f"SelectionConfig.sense must be one of {SENSES}, got "
                             f"{self.sense!r}")
        if self.first not in FIRST_PICKS:
            raise ValueError(f"SelectionConfig.first must be one of {FIRST_PICKS}, got "
                             f"{self.first!r}")
        if self.transfer is not None and not isinstance(self.transfer, TransferConfig):
            raise ValueError(f"SelectionConfig.transfer must be None or a TransferConfig, got "
                             f"{type(self.transfer).__name__}")
        for name in ("beta", "alpha"):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ValueError(f"SelectionConfig.{name} must be a finite number >= 0, got "
                                 f"{value!r}")

    @property
    def selector(self) -> Selector:
        """"transfer" with a TransferConfig, else the alpha mode ("paper" or "fitted")."""
        return "transfer" if self.transfer is not None else self.alpha_mode

    @classmethod
    def from_selector(cls, selector: str, *, beta: float = BETA_PAPER,
                      first: FirstPick | None = None, sense: Sense = "loss"
                      ) -> SelectionConfig:
        """The configuration of a named selector (SELECTORS); `first` defaults to "centre" for
        the paper's acquisition and to "prior" for the transfer selector."""
        if selector not in SELECTORS:
            raise ValueError(f"selector must be one of {', '.join(SELECTORS)}, got "
                             f"{selector!r}")
        if selector == "transfer":
            return cls(beta=beta, sense=sense, transfer=TransferConfig(),
                       first=first or "prior")
        mode = cast(AlphaMode, selector)  # "paper" or "fitted": checked above
        return cls(beta=beta, alpha_mode=mode, sense=sense, first=first or "centre")

    @classmethod
    def from_manifest(cls, recorded: dict | None) -> SelectionConfig:
        """The configuration `as_dict` recorded in a bank's manifest; the paper's rule
        (SelectionConfig()) for a manifest that records none (banks written before the
        selector was recorded)."""
        if not recorded or "selector" not in recorded:
            return cls()
        r = recorded
        base = cls.from_selector(r["selector"], beta=float(r.get("beta", BETA_PAPER)),
                                 first=r.get("first"), sense=r.get("sense", "loss"))
        if base.transfer is None:
            return replace(base, alpha=float(r.get("alpha", base.alpha)))
        return replace(base, transfer=replace(base.transfer, kappa=float(r.get("kappa", 0.0))))

    def as_dict(self) -> dict:
        """The options a bank's manifest records (JSON types)."""
        d = {"selector": self.selector, "first": self.first, "sense": self.sense}
        if self.transfer is None:
            d |= {"beta": self.beta, "alpha_mode": self.alpha_mode, "alpha": self.alpha}
        else:
            d |= {"kappa": self.transfer.kappa}
        return d


@dataclass(frozen=True, eq=False)
class SelectionTrace:
    """Everything the selection saw and decided (NumPy arrays, step-major).

    Attributes:
        order: (K,) context indices in the order they were picked.
        names: (K,) their names.
        rows: (K, n) row of V returned for each picked context (as returned: losses, or
            performances when config.sense == "performance").
        acquisition: (K, n) Eq. 7 (transfer selector: the expected coverage gain, loss units)
            over all contexts at each step; NaN at step 0 (first pick) and at already-trained
            contexts.
        mu, sigma: (K, n) GP posterior of each context's own-context value at each step (the
            transfer model's prediction of V[c, c]); NaN at step 0.
        alpha: (K,) gap slope used (transfer: fitted by the pair GP) at each step; NaN at
            step 0.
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


# Acquisition values this close to the maximum are ties. After the first pick (the centre) the
# GP's posterior is symmetric, so mirrored contexts score the same up to rounding (1e-17), and
# a plain argmax then picked whichever rounding favoured: a change in the last digit of V
# changed the bank (seen: headwind_high instead of left_crosswind_high).
TIE_RTOL = 1e-9


def first_max(acq: np.ndarray, rtol: float = TIE_RTOL) -> int:
    """The lowest index whose value is within rtol (relative) of the maximum; NaN never picked."""
    top = np.nanmax(acq)
    near = np.flatnonzero(acq >= top - rtol * abs(top))
    return int(near[0])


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
    """Pick K contexts one at a time (Algorithm 1, outer loop) by the configured selector.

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
    if config.transfer is not None and n > TRANSFER_MAX_CONTEXTS:
        raise ValueError(f"selector 'transfer' models every (model, context) pair and supports "
                         f"at most {TRANSFER_MAX_CONTEXTS} contexts; this space has {n}. Use "
                         "selector 'fitted' or a coarser grid")
    sign = 1.0 if config.sense == "loss" else -1.0  # the transfer model and alpha see losses
    emb, dist = space.embedding, space.distances()
    nan = np.full(n, np.nan)
    order: list[int] = []
    rows: list[np.ndarray] = []
    record: dict[str, list] = {"acquisition": [], "mu": [], "sigma": [], "alpha": [], "best": []}
    theta = None  # the transfer model's last hyper-parameters: the next fit starts there
    for step in range(budget):
        if step == 0:
            pick = space.centre_index() if config.first == "centre" else prior_first_pick(emb)
            acq, mu, sigma, alpha = nan, nan, nan, math.nan
            best = np.full(n, math.inf * sign)
        elif config.transfer is not None:
            losses = sign * np.stack(rows)
            fit = fit_transfer(losses, order, emb, config.transfer, start=theta)
            theta = fit.log_theta
            # the measurement noise of V is no gain: rank by the smooth part of each entry
            pred_mu, pred_sigma = predict_rows(fit, np.arange(n), emb, noise=False)
            acq = expected_gain(pred_mu, pred_sigma, losses.min(axis=0), config.transfer.kappa)
            mu, sigma = sign * np.diag(pred_mu), np.diag(pred_sigma)
            alpha, best = fit.alpha, sign * losses.min(axis=0)
            acq[order] = np.nan
            pick = first_max(acq)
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
            pick = first_max(acq)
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
