"""max_ape.png, after the paper's Fig. 6: maximum APE of the square and figure-8 flights in each
environment (six cases), one bar per method with its 95 % interval, plus the mean over the six
cases beside the paper's averages (0.62 / 0.59 / 0.47 m)."""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from cnmhe.report._aggregate import MAX_APE_CASES, aggregate, mean_over_cells
from cnmhe.report._figures import method_colors, new_figure, save_figure
from cnmhe.report._paper import PAPER_MAX_APE_MEAN, resolve_roles
from cnmhe.report._results import EvalResults
from cnmhe.report._table1 import ENV_WORDS, TRAJ_WORDS


def plot_max_ape(results: EvalResults, path: str | os.PathLike, roles=None) -> Path:
    """Grouped bars of the max-APE cell means (m) with interval whiskers; crashed flights are
    counted above their bar ("1/5 crashed"), never drawn as a number.

    The last group is each method's mean over the six cases (over the cases every method has,
    when some crashed out), with the paper's averages as black diamonds.
    """
    cells = aggregate(results, "max_ape")
    methods = results.methods
    colors = method_colors(methods)
    means, used = mean_over_cells(cells, methods, MAX_APE_CASES)
    groups = [f"Env {ENV_WORDS[e]}\n{TRAJ_WORDS[t]}" for e, t in MAX_APE_CASES]
    groups.append(f"mean of {len(used)}\ncases")
    fig = new_figure((10, 4.2))
    ax = fig.add_subplot()
    width = 0.8 / len(methods)
    x0 = np.arange(len(groups))
    top = 0.0
    for k, m in enumerate(methods):
        x = x0 + (k - (len(methods) - 1) / 2) * width
        vals = [cells[(m, *c)].mean for c in MAX_APE_CASES] + [means[m]]
        lo = [cells[(m, *c)].lo for c in MAX_APE_CASES] + [math.nan]
        hi = [cells[(m, *c)].hi for c in MAX_APE_CASES] + [math.nan]
        v = np.asarray(vals, float)
        ax.bar(x, np.nan_to_num(v), width, color=colors[m], label=results.label(m))
        err = np.array([np.nan_to_num(v - np.asarray(lo)), np.nan_to_num(np.asarray(hi) - v)])
        ok = np.isfinite(lo) & np.isfinite(v)
        if ok.any():
            ax.errorbar(x[ok], v[ok], yerr=err[:, ok], fmt="none", ecolor="k", capsize=2, lw=0.8)
        top = max(top, float(np.nanmax(np.r_[v, hi, 0.0])))
        for j, c in enumerate(MAX_APE_CASES):
            cell = cells[(m, *c)]
            if cell.n_crashed:
                y = 0.0 if not cell.finite else float(np.nanmax([cell.mean, cell.hi]))
                ax.text(x[j], y, f"{cell.n_crashed}/{cell.n_flights}\ncrashed", ha="center",
                        va="bottom", fontsize=6, color="darkred")
    keys = resolve_roles(results, roles)
    first = True
    for role, value in PAPER_MAX_APE_MEAN.items():
        if role not in keys:
            continue
        k = methods.index(keys[role])
        x = x0[-1] + (k - (len(methods) - 1) / 2) * width
        ax.plot([x], [value], "D", color="k", ms=5,
                label="paper's average (real flights)" if first else None)
        first = False
        top = max(top, value)
    ax.set_xticks(x0, groups, fontsize=8)
    ax.axvline(x0[-1] - 0.5, color="k", lw=0.6, ls=":")
    ax.set_ylabel("maximum APE [m]")
    ax.set_ylim(0, 1.2 * top if top > 0 else 1.0)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncols=min(3, len(methods) + 1), loc="upper left")
    ax.set_title("Maximum APE, square and figure-8 (bars: mean over seeds, whiskers: 95 % "
                 "interval, t on the log scale)", fontsize=9)
    return save_figure(fig, path)
