"""environments.png, after the paper's Figs. 4-5: the three test environments from above (top
row) and in 3D (bottom row).

Top view: the 1.5 m x 1.5 m flight space, each quadrant labelled with its context (LCW-high
style), the fans as arrows (red strong, blue weak, as in the paper), the four hover corners
(magenta), the square (start red) and figure-8 (start orange) paths, over a faint heat map of
the mean wind speed at the flight height.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from matplotlib.patches import Rectangle

from cnmhe.report._figures import new_figure, save_figure
from cnmhe.report._flight_plots import short_name
from cnmhe.trajectories import figure8, hover, square
from cnmhe.world import CONTEXTS, ENVIRONMENTS, mean_wind

FLIGHT_HEIGHT = 0.5  # m above the floor, the trajectories' default `height`
_GRID = 61  # heat-map points per axis
_ARROW = 0.35  # m, drawn fan arrow length
_MARGIN = 0.3  # m shown around the flight space (the box fans stand 0.1 m outside)


def _fan_colors(field) -> list[str]:
    speed = np.asarray(field.fans.outlet_speed, float)
    return ["tab:red" if s == speed.max() and speed.min() < s else "tab:blue" for s in speed]


def _paths(lo, hi):
    """(hover corner starts (4, 3), square path (T, 3), figure-8 path (T, 3)), m."""
    corners = np.stack([hover(c, lo, hi, height=FLIGHT_HEIGHT).start for c in range(4)])
    out = []
    for traj in (square(lo, hi, height=FLIGHT_HEIGHT), figure8(lo, hi, height=FLIGHT_HEIGHT)):
        out.append(traj.sample(traj.times(0.05)).p)
    return corners, out[0], out[1]


def _speed_map(field, lo, hi, z):
    """Mean wind speed (m/s) on a _GRID x _GRID grid at height z, and the imshow extent."""
    xs = np.linspace(lo[0] - _MARGIN, hi[0] + _MARGIN, _GRID)
    ys = np.linspace(lo[1] - _MARGIN, hi[1] + _MARGIN, _GRID)
    X, Y = np.meshgrid(xs, ys)
    pts = np.stack([X, Y, np.full_like(X, z)], axis=-1)
    speed = np.linalg.norm(np.asarray(mean_wind(field, pts)), axis=-1)
    return speed, (xs[0], xs[-1], ys[0], ys[-1])


def _quadrant_centres(lo, hi):
    mid = 0.5 * (lo + hi)
    qx = (0.5 * (lo[0] + mid[0]), 0.5 * (mid[0] + hi[0]))
    qy = (0.5 * (lo[1] + mid[1]), 0.5 * (mid[1] + hi[1]))
    # quadrant order of cnmhe.world: (x lo, y lo), (x hi, y lo), (x hi, y hi), (x lo, y hi)
    return [(qx[0], qy[0]), (qx[1], qy[0]), (qx[1], qy[1]), (qx[0], qy[1])], mid


def _top_view(ax, env, contexts, vmax):
    lo, hi = np.asarray(env.bounds_lo, float), np.asarray(env.bounds_hi, float)
    z = lo[2] + FLIGHT_HEIGHT
    speed, extent = _speed_map(env.field, lo, hi, z)
    image = ax.imshow(speed, origin="lower", extent=extent, cmap="Greys", alpha=0.45, vmin=0,
                      vmax=vmax)
    ax.add_patch(_rectangle(lo, hi))
    centres, mid = _quadrant_centres(lo, hi)
    ax.axvline(mid[0], color="k", lw=0.5, ls=":")
    ax.axhline(mid[1], color="k", lw=0.5, ls=":")
    for (cx, cy), idx in zip(centres, env.quadrant_contexts, strict=True):
        ax.text(cx, cy, short_name(contexts[idx]), ha="center", va="center", fontsize=9,
                fontweight="bold", bbox={"boxstyle": "round", "fc": "white", "alpha": 0.7})
    corners, sq, f8 = _paths(lo, hi)
    ax.plot(sq[:, 0], sq[:, 1], "-", color="tab:green", lw=1.0, label="square")
    ax.plot(f8[:, 0], f8[:, 1], "-", color="tab:orange", lw=1.0, label="figure-8")
    ax.plot(corners[:, 0], corners[:, 1], "s", color="magenta", ms=6, mfc="none",
            label="hover corners")
    ax.plot(*sq[0, :2], "s", color="red", ms=4, label="square start")
    ax.plot(*f8[0, :2], "s", color="orange", ms=4, label="figure-8 start")
    fans = env.field.fans
    for pos, d, c in zip(np.asarray(fans.position_w), np.asarray(fans.direction_w),
                         _fan_colors(env.field), strict=True):
        ax.annotate("", xy=(pos[0] + _ARROW * d[0], pos[1] + _ARROW * d[1]),
                    xytext=(pos[0], pos[1]),
                    arrowprops={"arrowstyle": "-|>", "color": c, "lw": 2.0})
        ax.plot(pos[0], pos[1], "o", color=c, ms=6)
        # the outlet height, written behind the fan so it never sits on the arrow
        back = -d[:2] / max(float(np.linalg.norm(d[:2])), 1e-9)
        ax.text(pos[0] + 0.12 * back[0], pos[1] + 0.12 * back[1], f"z={pos[2]:.2f}",
                fontsize=6, color=c, ha="center", va="center")
    ax.set_xlim(extent[0], extent[1])
    ax.set_ylim(extent[2], extent[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(f"Environment {env.index} (from above, wind at z = {z:.1f} m)", fontsize=9)
    return image


def _rectangle(lo, hi):
    return Rectangle((lo[0], lo[1]), hi[0] - lo[0], hi[1] - lo[1], fill=False, ec="k", lw=1.2)


def _box_edges(lo, hi):
    xs, ys, zs = zip(lo, hi, strict=True)
    pts = np.array([[x, y, z] for x in xs for y in ys for z in zs])
    return [(pts[i], pts[j]) for i in range(8) for j in range(i + 1, 8)
            if np.sum(pts[i] != pts[j]) == 1]


def _view_3d(ax, env, contexts):
    lo, hi = np.asarray(env.bounds_lo, float), np.asarray(env.bounds_hi, float)
    for a, b in _box_edges(lo, hi):
        ax.plot(*zip(a, b, strict=True), color="k", lw=0.6)
    centres, _ = _quadrant_centres(lo, hi)
    for (cx, cy), idx in zip(centres, env.quadrant_contexts, strict=True):
        ax.text(cx, cy, lo[2], short_name(contexts[idx]), ha="center", fontsize=7)
    corners, sq, f8 = _paths(lo, hi)
    ax.plot(sq[:, 0], sq[:, 1], sq[:, 2], color="tab:green", lw=1.0)
    ax.plot(f8[:, 0], f8[:, 1], f8[:, 2], color="tab:orange", lw=1.0)
    ax.scatter(corners[:, 0], corners[:, 1], corners[:, 2], marker="s", color="magenta", s=15)
    fans = env.field.fans
    for pos, d, c in zip(np.asarray(fans.position_w), np.asarray(fans.direction_w),
                         _fan_colors(env.field), strict=True):
        ax.quiver(*pos, *(_ARROW * d), color=c, lw=2.0, arrow_length_ratio=0.3)
        ax.scatter(*pos, color=c, s=25)
        ax.plot([pos[0], pos[0]], [pos[1], pos[1]], [lo[2], pos[2]], color=c, lw=0.8, ls="--")
    ax.set_xlim(lo[0] - _MARGIN, hi[0] + _MARGIN)
    ax.set_ylim(lo[1] - _MARGIN, hi[1] + _MARGIN)
    ax.set_zlim(lo[2], hi[2])
    ax.set_xlabel("x [m]", fontsize=7)
    ax.set_ylabel("y [m]", fontsize=7)
    ax.set_zlabel("z [m]", fontsize=7)
    ax.tick_params(labelsize=6)
    ax.set_title(f"Environment {env.index} (3D; dashed: fan stand)", fontsize=9)


def plot_environments(path: str | os.PathLike, environments=None, contexts=None) -> Path:
    """Write environments.png.

    Args:
        path: PNG to write.
        environments: sequence of cnmhe.world.Environment (default: the paper's three).
        contexts: the context list their quadrant_contexts index (default cnmhe.world.CONTEXTS).
    """
    envs = tuple(ENVIRONMENTS if environments is None else environments)
    contexts = CONTEXTS if contexts is None else contexts
    if not envs:
        raise ValueError("plot_environments: environments is empty; give at least one")
    vmax = max(float(np.max(_speed_map(e.field, np.asarray(e.bounds_lo, float),
                                       np.asarray(e.bounds_hi, float),
                                       e.bounds_lo[2] + FLIGHT_HEIGHT)[0])) for e in envs)
    fig = new_figure((4.6 * len(envs), 9.0))
    images = []
    for k, env in enumerate(envs):
        images.append(_top_view(fig.add_subplot(2, len(envs), k + 1), env, contexts, vmax))
        _view_3d(fig.add_subplot(2, len(envs), len(envs) + k + 1, projection="3d"), env,
                 contexts)
    axes = fig.axes
    handles, names = axes[0].get_legend_handles_labels()
    fig.legend(handles, names, loc="outside lower center", ncols=len(names), fontsize=8)
    fig.colorbar(images[-1], ax=[a for a in axes if a.name != "3d"], shrink=0.8,
                 label="mean wind speed at flight height [m/s]")
    fig.suptitle("Test environments (red arrow: strong fan, blue: weak fan)", fontsize=10)
    return save_figure(fig, path)
