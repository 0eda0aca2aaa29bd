"""Per-cell statistics of the evaluation: mean and 95 % interval over seeds.

A cell is (method, env, trajectory), as in Table I. The replication unit is the seed:
    square, figure-8  one flight per seed;
    hover             the four corner flights of a seed are averaged first ("the different hover
                      trajectories are aggregated together", Table I caption).
Crashes are counts, never numbers: a crashed flight adds to `n_crashed` and its seed is left out
of the mean (for hover: a seed enters only if none of its corner flights crashed, so every
seed's value averages the same kind of corner set). The interval is the modified Cox interval
of a lognormal mean, a t-interval on the log of the values (cnmhe._intervals: why, and its
coverage): it never goes below zero, as an RMSE cannot. Cells with fewer than three seeds say so
when printed.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np

from cnmhe._intervals import (
    FEW_CAPTION,
    few_for_interval,
    format_mean_interval,
    mean_interval,
)
from cnmhe.report._results import ENVS, EVAL_TRAJECTORIES, EvalResults

METRICS: tuple[str, ...] = ("rmse_ape", "max_ape", "force_rmse")
# Table I's nine columns and Fig. 6's six cases, as (env, trajectory).
TABLE1_COLUMNS: tuple[tuple[int, str], ...] = tuple(
    (e, t) for e in ENVS for t in EVAL_TRAJECTORIES)
MAX_APE_CASES: tuple[tuple[int, str], ...] = tuple(
    (e, t) for e in ENVS for t in ("square", "figure8"))


@dataclass(frozen=True)
class CellStats:
    """Statistics of one metric in one cell.

    Attributes:
        mean: mean over the seeds that flew without a crash (NaN if none).
        lo, hi: the interval of `mean_interval` (NaN if fewer than two seeds).
        n: seeds in the mean.
        n_flights: flights in the cell (hover: corners x seeds).
        n_crashed: flights in the cell that crashed.
        values: the per-seed values (hover: corner averages), seed order.
    """

    mean: float
    lo: float
    hi: float
    n: int
    n_flights: int
    n_crashed: int
    values: tuple[float, ...]

    @property
    def finite(self) -> bool:
        return math.isfinite(self.mean)

    def format(self, digits: int = 3) -> str:
        """'0.231 [0.221, 0.242] (1/5 crashed)'; '0.231 (n = 1: too few)' (fewer than three
        seeds, see `few_caption`); 'crashed (5/5)'; '—' when empty."""
        if self.n_flights == 0:
            return "—"
        crash = f" ({self.n_crashed}/{self.n_flights} crashed)" if self.n_crashed else ""
        if not self.finite:
            return f"crashed ({self.n_crashed}/{self.n_flights})" if self.n_crashed else "—"
        return format_mean_interval(self.mean, self.lo, self.hi, self.n, digits,
                                    short=True) + crash

    @property
    def few(self) -> bool:
        """Whether this cell's mean rests on too few seeds for an interval (n < 3)."""
        return self.finite and few_for_interval(self.n)


# How the tables and figures describe their intervals.
INTERVAL_WORDS = "mean [95 % interval] over seeds (t-interval of the log, never below 0)"


def few_caption(cells) -> str:
    """' ' + FEW_CAPTION when any of `cells` (CellStats) has too few seeds, else ''."""
    return f" {FEW_CAPTION}" if any(c.few for c in cells) else ""


def _check_metric(metric: str) -> None:
    if metric not in METRICS:
        raise ValueError(f"metric = {metric!r}; allowed: {METRICS}")


def aggregate(results: EvalResults, metric: str = "rmse_ape", confidence: float = 0.95
              ) -> dict[tuple[str, int, str], CellStats]:
    """CellStats of `metric` for every (method, env, trajectory) of the grid.

    Cells no flight reached are present with n_flights = 0. For force_rmse, flights without an
    estimate (None, not crashed) are left out like missing flights.
    """
    _check_metric(metric)
    groups: dict[tuple[str, int, str], dict[int, list]] = defaultdict(lambda: defaultdict(list))
    for r in results.rows:
        groups[(r.method, r.env, r.trajectory)][r.seed].append(r)
    out = {}
    for method in results.methods:
        for env, traj in TABLE1_COLUMNS:
            by_seed = groups.get((method, env, traj), {})
            flights = [r for rs in by_seed.values() for r in rs]
            values = []
            for seed in sorted(by_seed, key=_seed_order(results)):
                rs = by_seed[seed]
                if any(r.crashed for r in rs):
                    continue
                xs = [getattr(r, metric) for r in rs]
                if any(x is None for x in xs):
                    continue
                values.append(float(np.mean(xs)))
            m, lo, hi = mean_interval(values, confidence)
            out[(method, env, traj)] = CellStats(m, lo, hi, len(values), len(flights),
                                                 sum(r.crashed for r in flights), tuple(values))
    return out


def _seed_order(results: EvalResults):
    rank = {s: i for i, s in enumerate(results.seeds)}
    return lambda s: rank.get(s, len(rank))


def crash_counts(results: EvalResults) -> dict[tuple[str, int, str], tuple[int, int]]:
    """(crashed flights, flights) per (method, env, trajectory) cell."""
    return {k: (c.n_crashed, c.n_flights) for k, c in aggregate(results, "rmse_ape").items()}


def mean_over_cells(cells: dict[tuple[str, int, str], CellStats], methods, columns
                    ) -> tuple[dict[str, float], tuple[tuple[int, str], ...]]:
    """Mean over `columns` of each method's cell means, on the columns where every one of
    `methods` has a finite mean (so the methods are compared on the same cells).

    Returns:
        (method -> mean, the columns used); means are NaN when no column is common.
    """
    used = tuple(col for col in columns
                 if all(cells.get((m, *col)) is not None and cells[(m, *col)].finite
                        for m in methods))
    means = {m: (float(np.mean([cells[(m, *col)].mean for col in used])) if used else math.nan)
             for m in methods}
    return means, used
