"""Name the wind a drone meets: direction and level classes, and quadrant labels of a space.

Set-up code (NumPy results, runs once, before compilation). A wind vector is read relative to a
drone flying along +x world (left = +y): its largest Cartesian component picks the direction
(-x headwind, +x tailwind, -y left crosswind, +y right crosswind, +z updraft, -z downdraft),
its speed against `speed_threshold` the level, and below CALM_SPEED it is no wind.

Quadrant labels (`derive_quadrant_contexts`): the mean wind is sampled on a grid over each
quadrant of the space at one height. The quadrant's speed is the largest sampled speed (what a
drone crossing the jet meets); its direction is that of the summed wind over the samples with at
least half that speed (the jet's core in the quadrant, not its fringe).
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from cnmhe.world._contexts import CONTEXT_NAMES
from cnmhe.world._field import WindField, _profiles, mean_wind

CALM_SPEED = 0.5  # m/s: below this a quadrant counts as no wind
LABEL_HEIGHT = 0.5  # m: the test trajectories fly at 0.5 m (section "Testing Trajectories")
_GRID = 24  # samples per side of a quadrant

# Quadrant order: (x<mid, y<mid), (x>=mid, y<mid), (x>=mid, y>=mid), (x<mid, y>=mid).
_QUADRANT_SIDES = ((0, 0), (1, 0), (1, 1), (0, 1))


def classify_wind(wind_w, speed_threshold: float, calm_speed: float = CALM_SPEED) -> int:
    """Context index (into CONTEXTS) of a wind vector for a drone flying along +x.

    Args:
        wind_w: (3,) wind velocity (air motion), world frame, m/s.
        speed_threshold: m/s; speeds at or above it are "high", below it "low".
        calm_speed: m/s; speeds below it are no wind (index 0).
    """
    w = np.asarray(wind_w, dtype=float)
    if w.shape != (3,) or not np.all(np.isfinite(w)):
        raise ValueError(f"classify_wind: wind_w must be a finite 3-vector, got {w.tolist()}")
    if not 0 <= calm_speed <= speed_threshold:
        raise ValueError(f"classify_wind: need 0 <= calm_speed ({calm_speed}) <= "
                         f"speed_threshold ({speed_threshold})")
    speed = float(np.linalg.norm(w))
    return _classify(w, speed, speed_threshold, calm_speed)


def _classify(w_dir: np.ndarray, speed: float, threshold: float, calm: float) -> int:
    """Index from a direction vector (any length) and a separately measured speed."""
    if speed < calm:
        return 0
    axis = int(np.argmax(np.abs(w_dir)))
    # (negative, positive) air motion along x, y, z for a drone flying along +x.
    names = (("headwind", "tailwind"), ("left_crosswind", "right_crosswind"),
             ("downdraft", "updraft"))[axis]
    direction = names[int(w_dir[axis] > 0)]
    level = "high" if speed >= threshold else "low"
    return CONTEXT_NAMES.index(f"{direction}_{level}")


def _grid(lo, hi, height: float, n: int) -> np.ndarray:
    """[n, n, 3] cell centres over the rectangle lo..hi (x, y) at z = height."""
    xs = lo[0] + (np.arange(n) + 0.5) / n * (hi[0] - lo[0])
    ys = lo[1] + (np.arange(n) + 0.5) / n * (hi[1] - lo[1])
    X, Y = np.meshgrid(xs, ys, indexing="ij")
    return np.stack([X, Y, np.full_like(X, height)], -1)


def fan_peak_speeds(field: WindField, bounds_lo, bounds_hi,
                    height: float = LABEL_HEIGHT) -> np.ndarray:
    """(F,) each fan's own largest mean speed over the space at z = height, m/s."""
    lo, hi = np.asarray(bounds_lo, float), np.asarray(bounds_hi, float)
    pts = jnp.asarray(_grid(lo, hi, height, 2 * _GRID))
    speed, _ = _profiles(field, pts)
    return np.asarray(jnp.max(speed, axis=(0, 1)))


def derive_quadrant_contexts(field: WindField, bounds_lo, bounds_hi,
                             height: float = LABEL_HEIGHT,
                             speed_threshold: float | None = None) -> tuple[int, int, int, int]:
    """Context index of each quadrant of the space, derived from the field's mean wind.

    Args:
        field: the wind field.
        bounds_lo, bounds_hi: (3,) corners of the flight space, m.
        height: z of the sampling plane, m.
        speed_threshold: m/s between "low" and "high". Default: halfway between the weakest
            and the strongest fan's peak speed in the plane (`fan_peak_speeds`), i.e. "low"
            is the weak fan's level and "high" the strong fan's; that needs fans of distinct
            strength.

    Returns:
        Four context indices in quadrant order (x<mid,y<mid), (x>=mid,y<mid), (x>=mid,y>=mid),
        (x<mid,y>=mid).
    """
    lo, hi = np.asarray(bounds_lo, float), np.asarray(bounds_hi, float)
    if speed_threshold is None:
        peaks = fan_peak_speeds(field, lo, hi, height)
        if peaks.max() - peaks.min() < CALM_SPEED:
            raise ValueError("derive_quadrant_contexts: the fans' peak speeds "
                             f"{np.round(peaks, 3).tolist()} m/s do not separate a weak and a "
                             "strong fan; pass speed_threshold explicitly")
        speed_threshold = 0.5 * float(peaks.min() + peaks.max())
    mid = 0.5 * (lo + hi)
    labels = []
    for sx, sy in _QUADRANT_SIDES:
        q_lo = np.where([sx, sy, 0], mid, lo)
        q_hi = np.where([sx, sy, 1], hi, mid)
        w = np.asarray(mean_wind(field, jnp.asarray(_grid(q_lo, q_hi, height, _GRID))))
        s = np.linalg.norm(w, axis=-1)
        peak = float(s.max())
        core = w[s >= 0.5 * peak].sum(axis=0)
        labels.append(_classify(core, peak, speed_threshold, CALM_SPEED))
    return tuple(labels)

