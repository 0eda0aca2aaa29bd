"""Pictures of a flight: the 3D path against the reference, and APE over time with the active
contexts shaded (blue: low wind, red: high wind, black lines: context switches), after the
paper's Fig. 7."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from cnmhe.report._figures import save_figure  # noqa: E402

_SHORT = {"left_crosswind": "LCW", "right_crosswind": "RCW", "headwind": "HW",
          "tailwind": "TW", "updraft": "UD", "downdraft": "DD", "none": "NW"}
_SHADE = {"low": "tab:blue", "high": "tab:red"}


def short_name(ctx) -> str:
    """'LCW-high' style label of a world Context."""
    if ctx.level == "none":
        return "NW"
    return f"{_SHORT.get(ctx.direction, ctx.direction)}-{ctx.level}"


def _segments(ctx_idx: np.ndarray):
    """(start, stop, value) runs of a per-frame label array."""
    change = np.flatnonzero(np.diff(ctx_idx)) + 1
    starts = np.r_[0, change]
    stops = np.r_[change, len(ctx_idx)]
    return [(a, b, int(ctx_idx[a])) for a, b in zip(starts, stops, strict=True)]


def shade_contexts(ax, t, ctx_idx, contexts, label_runs: bool = True):
    """Shade the axes by context level and mark switches."""
    for a, b, c in _segments(np.asarray(ctx_idx)):
        ctx = contexts[c]
        t0, t1 = t[a], t[min(b, len(t) - 1)]
        color = _SHADE.get(ctx.level)
        if color:
            ax.axvspan(t0, t1, color=color, alpha=0.15, lw=0)
        if a > 0:
            ax.axvline(t0, color="k", lw=0.8)
        if label_runs and t1 - t0 > 0.04 * (t[-1] - t[0]):
            ax.text(0.5 * (t0 + t1), 1.0, short_name(ctx), transform=ax.get_xaxis_transform(),
                    ha="center", va="bottom", fontsize=7)


def plot_ape_over_time(records: dict, contexts, path: str | Path, title: str = "") -> Path:
    """APE over time of one or more methods flown on the same scenario.

    Args:
        records: method name -> FlightRecord (single flight, NumPy arrays).
        contexts: the world's context list (to name and shade the labels).
        path: PNG to write.
    """
    first = next(iter(records.values()))
    t = np.asarray(first.t)
    # Methods that report a recognised context, with the colour of their APE line (C0, C1, ...).
    tagged = {n: (r, f"C{i}") for i, (n, r) in enumerate(records.items())
              if hasattr(r, "est_tag") and np.any(np.asarray(r.est_tag) >= 0)}
    if tagged:
        fig, (ax, ax_c) = plt.subplots(2, 1, figsize=(9, 4.4), sharex=True,
                                       gridspec_kw={"height_ratios": [3, 1.4]})
        _context_strip(ax_c, t, np.asarray(first.context), tagged, contexts)
    else:
        fig, ax = plt.subplots(figsize=(9, 3.2))
    shade_contexts(ax, t, np.asarray(first.context), contexts)
    for name, rec in records.items():
        e = np.linalg.norm(np.asarray(rec.p_w) - np.asarray(rec.p_ref), axis=-1)
        crashed = np.asarray(rec.crashed)
        if crashed.any():
            e = np.where(crashed, np.nan, e)
            name = f"{name} (crashed at {t[np.argmax(crashed)]:.1f} s)"
        ax.plot(t, e, lw=1.2, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("APE [m]")
    ax.set_xlim(t[0], t[-1])
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left")
    if title:
        ax.set_title(title, fontsize=10, pad=14)
    fig.tight_layout()
    return _save(fig, path)


def _context_strip(ax, t, true_ctx, tagged: dict, contexts):
    """True context against the context each method chose its weights for (est_tag)."""
    shown = sorted(set(true_ctx.tolist()) | {int(c) for r, _ in tagged.values()
                                             for c in np.asarray(r.est_tag) if c >= 0})
    row = {c: i for i, c in enumerate(shown)}
    ax.step(t, [row[int(c)] for c in true_ctx], where="post", color="k", lw=2.0, label="true")
    for name, (rec, color) in tagged.items():
        tag = np.asarray(rec.est_tag)
        ax.step(t, [row.get(int(c), np.nan) for c in tag], where="post", lw=1.2, color=color,
                label=f"{name} (context its weights follow)")
    ax.set_yticks(range(len(shown)), [short_name(contexts[c]) for c in shown], fontsize=7)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("context", fontsize=8)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")


def plot_path_3d(records: dict, path: str | Path, bounds=None, fans=None, title: str = "") -> Path:
    """3D path of each method (solid) against the reference (dotted)."""
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(111, projection="3d")
    first = next(iter(records.values()))
    ref = np.asarray(first.p_ref)
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], ":", color="tab:blue", lw=1.5, label="reference")
    colors = ["tab:red", "tab:green", "tab:orange", "tab:purple", "tab:brown"]
    for (name, rec), c in zip(records.items(), colors, strict=False):
        p = np.asarray(rec.p_w)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], "-", color=c, lw=1.2, label=name)
    if fans is not None:
        for pos, d in fans:
            ax.quiver(*pos, *(0.3 * np.asarray(d)), color="k", lw=1.5)
            ax.scatter(*pos, color="k", s=20)
    if bounds is not None:
        lo, hi = map(np.asarray, bounds)
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_zlim(lo[2], hi[2])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    return _save(fig, path)


def _save(fig, path) -> Path:
    """Write a pyplot figure atomically (`save_figure`), then release it."""
    try:
        return save_figure(fig, path, dpi=120)
    finally:
        plt.close(fig)
