"""selection.png (the selector's view at every step of Algorithm 1) and budget.png (coverage
loss against the budget K, every selector against random, k-median, oracle greedy and brute
force) from the contextual layer's results."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from cnmhe.report._figures import new_figure, save_figure
from cnmhe.report._flight_plots import short_name
from cnmhe.world import CONTEXT_NAMES, context_by_name


def context_labels(names) -> list[str]:
    """Short tick labels: the world's contexts as 'LCW-high' etc., other names unchanged."""
    return [short_name(context_by_name(s)) if s in CONTEXT_NAMES else str(s) for s in names]


def _default_names(n: int) -> list[str]:
    return list(CONTEXT_NAMES) if n == len(CONTEXT_NAMES) else [f"c{i}" for i in range(n)]


def plot_selection(trace, path: str | os.PathLike, names=None) -> Path:
    """One row per selection step: left the posterior mu +- sigma of each context's own loss
    (crosses: the trained models' own losses), right the acquisition (Eq. 7, or the transfer
    selector's expected coverage gain); the context picked at that step in red.

    Args:
        trace: a cnmhe.contextual.SelectionTrace.
        path: PNG to write.
        names: (n,) context names of the trace's space (default: the world's 13 contexts when
            n = 13, else c0..c{n-1}).
    """
    K, n = trace.mu.shape
    names = _default_names(n) if names is None else list(names)
    if len(names) != n:
        raise ValueError(f"plot_selection: names has {len(names)} entries; the trace has "
                         f"{n} contexts")
    labels = context_labels(names)
    x = np.arange(n)
    sense = "loss" if trace.config.sense == "loss" else "performance"
    fig = new_figure((11, 1.9 * K + 0.8))
    for k in range(K):
        pick = trace.order[k]
        left = fig.add_subplot(K, 2, 2 * k + 1)
        right = fig.add_subplot(K, 2, 2 * k + 2)
        if k == 0 or not np.any(np.isfinite(trace.mu[k])):
            for ax in (left, right):
                rule = "centre" if getattr(trace.config, "first", "centre") == "centre" \
                    else "1-median"
                ax.text(0.5, 0.5, f"step 1: {rule} pick {labels[pick]} (no model yet: no "
                        "posterior, no acquisition)", ha="center", va="center",
                        transform=ax.transAxes, fontsize=8)
                ax.set_yticks([])
        else:
            mu, sigma = trace.mu[k], trace.sigma[k]
            left.errorbar(x, mu, yerr=sigma, fmt="o", ms=3, color="tab:blue", capsize=2,
                          lw=0.8, label="GP mu ± sigma")
            trained = list(trace.order[:k])
            own = trace.rows[np.arange(k), trained]
            left.plot(trained, own, "x", color="k", ms=6, label=f"trained: own {sense}")
            left.plot([pick], [mu[pick]], "o", color="tab:red", ms=6, label="picked")
            left.set_ylabel(sense, fontsize=7)
            acq = np.asarray(trace.acquisition[k], float)
            colors = ["tab:red" if i == pick else "tab:gray" for i in range(n)]
            right.bar(x, np.nan_to_num(acq), color=colors)
            for i in trained:
                right.text(i, 0, "trained", rotation=90, ha="center", va="bottom", fontsize=6)
            right.set_ylabel("acquisition", fontsize=7)
            if k == 1:
                left.legend(fontsize=6, loc="upper right")
        for ax in (left, right):
            ax.set_xticks(x, labels if k == K - 1 else [], rotation=60, fontsize=7)
            ax.set_xlim(-0.6, n - 0.4)
            ax.tick_params(axis="y", labelsize=6)
            ax.grid(alpha=0.3)
        left.set_title(f"step {k + 1}: picked {labels[pick]}", fontsize=8, loc="left")
    selector = getattr(trace.config, "selector", "paper")
    fig.suptitle(f"Context selection ({selector}): posterior (left) and acquisition (right) "
                 "per step", fontsize=10)
    return save_figure(fig, path)


_BUDGET_LINES = (("gp_paper", "Eq. 7, paper alpha (paper)", "tab:red", "-o"),
                 ("gp_fitted", "Eq. 7, fitted alpha (fitted)", "tab:purple", "-s"),
                 ("transfer", "transfer model, expected gain (transfer)", "tab:orange", "-v"),
                 ("kmedian", "k-median (embedding only)", "tab:brown", "-^"),
                 ("oracle_greedy", "oracle greedy (full V)", "tab:green", "-D"),
                 ("brute_force", "brute force (best subset)", "k", "--"))


def plot_budget(study, path: str | os.PathLike, ylabel: str = "mean coverage loss (Eq. 5)"
                ) -> Path:
    """Coverage loss after K picks (Eq. 5: mean over contexts of the best trained model) for
    each budget in study.ks, from a cnmhe.contextual.StudyResult: every selector of `cnmhe
    select --selector` against random (mean and 5-95 % band), k-median, oracle greedy and brute
    force."""
    ks = np.asarray(study.ks)
    tr = study.traces
    fig = new_figure((7, 4))
    ax = fig.add_subplot()
    if "random_p5" in tr and "random_p95" in tr:
        ax.fill_between(ks, tr["random_p5"], tr["random_p95"], color="tab:blue", alpha=0.15,
                        label="random, 5-95 %")
    if "random_mean" in tr:
        ax.plot(ks, tr["random_mean"], "-", color="tab:blue", label="random, mean")
    for key, label, color, style in _BUDGET_LINES:
        if key in tr:
            ax.plot(ks, tr[key], style, color=color, ms=4, lw=1.2, label=label)
    ax.set_xlabel("budget K (models trained)")
    ax.set_ylabel(ylabel)
    ax.set_xticks(ks)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    ax.set_title("Context selection against the budget", fontsize=10)
    return save_figure(fig, path)
