"""Per-cell statistics of the evaluation: mean and 95 % Student-t interval over seeds.

A cell is (method, env, trajectory), as in Table I. The replication unit is the seed:
    square, figure-8  one flight per seed;
    hover             the four corner flights of a seed are averaged first ("the different hover
                      trajectories are aggregated together", Table I caption).
Crashes are counts, never numbers: a crashed flight adds to `n_crashed` and its seed is left out
of the mean (for hover: a seed enters only if none of its corner flights crashed, so every
seed's value averages the same kind of corner set). The interval is
mean +- t_{(1 + confidence) / 2, n - 1} s / sqrt(n), s the sample standard deviation (ddof 1).
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
from scipy import stats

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
        lo, hi: the Student-t interval (NaN if fewer than two seeds).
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
    def half_width(self) -> float:
        return 0.5 * (self.hi - self.lo)

    @property
    def finite(self) -> bool:
        return math.isfinite(self.mean)

    def format(self, digits: int = 3) -> str:
        """'0.231 ± 0.010 (1/5 crashed)'; '0.231 (n = 1)'; 'crashed (5/5)'; '—' when empty."""
        if self.n_flights == 0:
            return "—"
        crash = f" ({self.n_crashed}/{self.n_flights} crashed)" if self.n_crashed else ""
        if not self.finite:
            return f"crashed ({self.n_crashed}/{self.n_flights})" if self.n_crashed else "—"
        if self.n < 2:
            return f"{self.mean:.{digits}f} (n = {self.n}){crash}"
        return f"{self.mean:.{digits}f} ± {self.half_width:.{digits}f}{crash}"


def mean_t_interval(values, confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean, lo, hi) with a two-sided Student-t interval, n - 1 degrees of freedom.

    NaN for an empty list; lo = hi = NaN for a single value (no spread to estimate).
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence = {confidence!r}; allowed: a number in (0, 1)")
    x = np.asarray(values, float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    m = float(x.mean())
    if x.size < 2:
        return m, math.nan, math.nan
    h = float(stats.t.ppf(0.5 + confidence / 2, x.size - 1) * x.std(ddof=1) / math.sqrt(x.size))
    return m, m - h, m + h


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
            m, lo, hi = mean_t_interval(values, confidence)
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
