"""The two pictures of a log replay: force estimates over time, RMSE per estimator and context.

Agg figures without pyplot (nothing global), written atomically as PNG.
"""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np

from cnmhe.report import new_figure, save_figure

_COLORS = ("tab:blue", "tab:red", "tab:green", "tab:purple", "tab:orange", "tab:cyan",
           "tab:brown", "tab:olive")
# context bands: pale colours, none of them an estimator's line colour
_BANDS = ("0.75", "khaki", "lightskyblue", "lightpink", "palegreen", "navajowhite", "plum",
          "paleturquoise")


def plot_force_estimates(prep, estimates: dict, names: list[str], path: str | Path,
                         title: str = "", tag_names: dict | None = None) -> Path:
    """Three panels (x, y, z): the reference force and each estimator's estimate, mN, over time.

    Lost packets (valid False) are shaded grey. For every estimator in `tag_names` (a
    contextual bank: name -> its context names) a strip below shows which context's model set
    the weights at each packet.
    """
    t = np.asarray(prep.info.t)
    t = t - t[0]
    F_ref = np.asarray(prep.info.F_true_w)
    lost = ~np.asarray(prep.meas.valid, bool)
    tag_names = {n: v for n, v in (tag_names or {}).items() if n in names}
    fig = new_figure((9, 6.5 + 0.9 * len(tag_names)))
    axes = fig.subplots(3 + len(tag_names), 1, sharex=True,
                        height_ratios=[3, 3, 3] + [1] * len(tag_names))
    for ax, (n, labels) in zip(axes[3:], tag_names.items(), strict=True):
        _recognised_bands(ax, t, np.asarray(estimates[n][2]), list(labels), n)
    axes = axes[:3] if tag_names else axes
    for i, ax in enumerate(axes):
        if lost.any():
            ax.fill_between(t, 0, 1, where=lost, transform=ax.get_xaxis_transform(),
                            color="0.85", lw=0, label="lost packet" if i == 0 else None)
        ax.plot(t, 1e3 * F_ref[:, i], color="k", lw=1.2,
                label=f"reference ({prep.force_source})" if i == 0 else None)
        for k, n in enumerate(names):
            ax.plot(t, 1e3 * estimates[n][0][:, i], color=_COLORS[k % len(_COLORS)], lw=0.9,
                    label=n if i == 0 else None)
        ax.set_ylabel(f"F_{'xyz'[i]} [mN]")
        ax.grid(alpha=0.3)
    fig.axes[-1].set_xlabel("time since log start [s]")
    axes[0].legend(loc="upper right", fontsize=8, ncols=min(4, len(names) + 1))
    axes[0].set_title(f"disturbance force, world frame{': ' + title if title else ''}")
    return save_figure(fig, path, dpi=110)


def _recognised_bands(ax, t, tag, labels: list[str], name: str) -> None:
    """The recognised context at each packet (its best model set the weights): one pale band
    per context, named in a legend."""
    used = [k for k in np.unique(tag) if 0 <= k < len(labels)]
    for j, k in enumerate(used):
        ax.fill_between(t, 0, 1, where=tag == k, step="mid", color=_BANDS[j % len(_BANDS)],
                        lw=0, label=labels[k])
    ax.set_yticks([])
    ax.set_ylabel(f"{name}\ncontext", rotation=0, ha="right", va="center", fontsize=8)
    ax.legend(loc="center left", bbox_to_anchor=(1.0, 0.5), fontsize=7, frameon=False)


def plot_rmse_bars(result, path: str | Path) -> Path:
    """Grouped bars: force RMSE (mN) per context label (and all flights), one bar per estimator,
    whiskers the 95 % interval over flights."""
    groups = list(result.contexts) + ["all flights"]
    stats = [result.contexts[c] for c in result.contexts] + [result.overall]
    names = result.estimators
    fig = new_figure((max(6.0, 1.4 * len(groups) + 2), 4.0))
    ax = fig.add_subplot()
    width = 0.8 / len(names)
    x0 = np.arange(len(groups))
    for k, n in enumerate(names):
        x = x0 + (k - (len(names) - 1) / 2) * width
        mean = np.array([np.nan if s[n]["mean"] is None else 1e3 * s[n]["mean"] for s in stats])
        lo = np.array([np.nan if s[n]["lo"] is None else 1e3 * s[n]["lo"] for s in stats])
        hi = np.array([np.nan if s[n]["hi"] is None else 1e3 * s[n]["hi"] for s in stats])
        ax.bar(x, np.nan_to_num(mean), width, color=_COLORS[k % len(_COLORS)], label=n)
        ok = np.isfinite(mean) & np.isfinite(lo) & (hi > lo)
        if ok.any():
            ax.errorbar(x[ok], mean[ok], yerr=[mean[ok] - lo[ok], hi[ok] - mean[ok]], fmt="none",
                        ecolor="k", capsize=2, lw=0.8)
    ax.set_xticks(x0, [textwrap.fill(g.replace("_", " "), 12) for g in groups], fontsize=8)
    ax.set_ylabel("force RMSE [mN]")
    ax.set_title("disturbance-force RMSE against the log's reference")
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return save_figure(fig, path, dpi=110)
