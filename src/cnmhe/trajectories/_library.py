"""The paper's trajectories (section "Testing Trajectories") and the straight training line.

All start on the floor of the flight space (z = bounds_lo[2]), rise `height` m, fly, and land or
hold. Every piece starts and ends at rest along a ramp-cruise-ramp profile (see _profile.py), so
p, v, a and jerk are continuous everywhere. Corner order (as the world's quadrants):
0 (x lo, y lo), 1 (x hi, y lo), 2 (x hi, y hi), 3 (x lo, y hi), each inset by `margin` m.
"""

from __future__ import annotations

from typing import cast

import numpy as np

from cnmhe.trajectories._profile import RampProfile
from cnmhe.trajectories._segments import Figure8, Hold, Move
from cnmhe.trajectories._trajectory import TRAJECTORIES, Trajectory
from cnmhe.trajectories._validate import as_bounds, as_point, check_range

# The straight training flight along +x is defined once, with the contexts it crosses.
from cnmhe.world import TRAINING_LINE_END, TRAINING_LINE_START

DEFAULT_BOUNDS_LO = (0.0, 0.0, 0.0)  # m, the three test environments
DEFAULT_BOUNDS_HI = (1.5, 1.5, 1.0)
MAX_SPEED = 3.0  # m/s, far beyond what a Crazyflie tracks indoors


def _check_common(speed: float | None, climb_speed: float, ramp_s: float, yaw: float) -> None:
    if speed is not None:
        check_range("speed", speed, 0.0, MAX_SPEED, high_open=True)
    check_range("climb_speed", climb_speed, 0.0, MAX_SPEED, high_open=True)
    check_range("ramp_s", ramp_s, 0.0, 30.0)
    check_range("yaw", yaw, -np.pi, np.pi, low_open=False)


def _space(bounds_lo, bounds_hi, height: float, margin: float):
    """Validated bounds, the flight altitude (z, m) and the inset corners [4, 2]."""
    lo, hi = as_bounds(bounds_lo, bounds_hi)
    check_range("height", height, 0.0, float(hi[2] - lo[2]), high_open=True)
    half = float(min(hi[:2] - lo[:2])) / 2
    check_range("margin", margin, 0.0, half, low_open=False, high_open=True)
    x0, y0, x1, y1 = lo[0] + margin, lo[1] + margin, hi[0] - margin, hi[1] - margin
    corners = np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]])
    return lo, hi, float(lo[2] + height), corners


def _up_down(ground, top, climb_speed: float, ramp_s: float) -> tuple[Move, Move]:
    """Rise from `ground` to `top` and the landing back down, each rest to rest."""
    return (Move.at_speed(ground, top, climb_speed, ramp_s, "rise"),
            Move.at_speed(top, ground, climb_speed, ramp_s, "land"))


def hover(corner: int = 0, bounds_lo=DEFAULT_BOUNDS_LO, bounds_hi=DEFAULT_BOUNDS_HI,
          height: float = 0.5, hold_s: float = 5.0, *, margin: float = 0.2,
          climb_speed: float = 0.25, ramp_s: float = 1.0, yaw: float = 0.0) -> Trajectory:
    """Rise `height` m from a corner, hold `hold_s` s, land back at the start.

    Args:
        corner: 0..3 in the corner order of the module docs.
        bounds_lo, bounds_hi: (3,) flight space, m.
        height: rise above the floor, m. hold_s: hold time at the top, s.
        margin: inset of the corner from the walls, m.
        climb_speed: vertical cruise speed, m/s. ramp_s: ramp time of every move, s.
        yaw: constant yaw, rad.
    """
    if isinstance(corner, bool) or not isinstance(corner, int | np.integer) \
            or not 0 <= corner <= 3:
        raise ValueError(f"corner = {corner!r}; allowed: 0, 1, 2, 3 "
                         "((x lo, y lo), (x hi, y lo), (x hi, y hi), (x lo, y hi))")
    _check_common(None, climb_speed, ramp_s, yaw)
    check_range("hold_s", hold_s, 0.0, 3600.0, low_open=False)
    lo, _, z, corners = _space(bounds_lo, bounds_hi, height, margin)
    ground = (*corners[corner], lo[2])
    top = (*corners[corner], z)
    rise, land = _up_down(ground, top, climb_speed, ramp_s)
    return Trajectory(f"hover_c{int(corner)}", "hover",
                      (rise, Hold(as_point(top, "top"), float(hold_s)), land), float(yaw))


def square(bounds_lo=DEFAULT_BOUNDS_LO, bounds_hi=DEFAULT_BOUNDS_HI, height: float = 0.5,
           speed: float = 0.3, *, margin: float = 0.2, climb_speed: float = 0.25,
           ramp_s: float = 1.0, yaw: float = 0.0) -> Trajectory:
    """Rise at corner 0, visit the corners clockwise seen from above, land back at corner 0.

    Clockwise from (x lo, y lo): (x lo, y hi), (x hi, y hi), (x hi, y lo), (x lo, y lo); each side
    a straight move cruising at `speed` m/s that stops at the corner ("side_1" .. "side_4").
    Arguments as for `hover`; speed is the horizontal cruise speed, m/s.
    """
    _check_common(speed, climb_speed, ramp_s, yaw)
    lo, _, z, corners = _space(bounds_lo, bounds_hi, height, margin)
    route = [(*corners[k], z) for k in (0, 3, 2, 1, 0)]
    rise, land = _up_down((*corners[0], lo[2]), route[0], climb_speed, ramp_s)
    sides = tuple(Move.at_speed(a, b, speed, ramp_s, f"side_{k + 1}")
                  for k, (a, b) in enumerate(zip(route[:-1], route[1:], strict=True)))
    return Trajectory("square", "square", (rise, *sides, land), float(yaw))


def figure8(bounds_lo=DEFAULT_BOUNDS_LO, bounds_hi=DEFAULT_BOUNDS_HI, height: float = 0.5,
            speed: float = 0.3, *, margin: float = 0.15, loops: int = 1, hold_s: float = 2.0,
            climb_speed: float = 0.25, ramp_s: float = 1.0, yaw: float = 0.0) -> Trajectory:
    """Rise at the centre, fly a figure-8 filling the space, hold `hold_s` s, land.

    The figure-8 is a lemniscate of Gerono, x = cx + ax sin(phi), y = cy + ay sin(2 phi), with
    ax, ay the half extents of the space less `margin`. Its duration is set so the mean speed
    (path length / time, ramps included) is `speed` m/s; with the default 1.5 m x 1.5 m space one
    loop is about 5.66 m, about 18.9 s at 0.3 m/s.
    Args as for `hover`, plus loops: number of loops (1..10).
    """
    _check_common(speed, climb_speed, ramp_s, yaw)
    check_range("hold_s", hold_s, 0.0, 3600.0, low_open=False)
    if isinstance(loops, bool) or not isinstance(loops, int | np.integer) or not 1 <= loops <= 10:
        raise ValueError(f"loops = {loops!r}; allowed: an integer 1..10")
    lo, hi, z, _ = _space(bounds_lo, bounds_hi, height, margin)
    centre = as_point(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, z), "centre")
    ax, ay = (hi[0] - lo[0]) / 2 - margin, (hi[1] - lo[1]) / 2 - margin
    phase = 2 * np.pi * int(loops)
    shape = Figure8(centre, float(ax), float(ay), RampProfile(phase, 1.0, 1.0))
    duration = int(loops) * shape.loop_length() / speed
    if duration <= 2 * ramp_s:
        raise ValueError(f"figure8: at speed = {speed} m/s the figure-8 lasts {duration:.2f} s, "
                         f"too short for its two ramps of ramp_s = {ramp_s} s; lower the speed "
                         "or ramp_s")
    # The profile covers `phase` in ramp_s + phase / rate seconds: pick the rate that makes it
    # last exactly `duration`, so the mean speed is exact whatever the ramps.
    profile = RampProfile(phase, phase / (duration - ramp_s), float(ramp_s))
    eight = Figure8(centre, float(ax), float(ay), profile)
    ground = (centre[0], centre[1], float(lo[2]))
    rise, land = _up_down(ground, centre, climb_speed, ramp_s)
    return Trajectory("figure8", "figure8", (rise, eight, Hold(centre, float(hold_s)), land),
                      float(yaw))


def line(start=TRAINING_LINE_START, end=TRAINING_LINE_END, speed: float = 0.3, *,
         ground_z: float = 0.0, hold_s: float = 2.0, climb_speed: float = 0.25,
         ramp_s: float = 1.0, yaw: float = 0.0) -> Trajectory:
    """The straight training flight: rise from the floor below `start`, fly to `end`, hold.

    Args:
        start, end: (3,) m; the default is the paper's training line along +x at y = 0.75 m,
            z = 0.5 m (its space is larger than the test environments).
        speed: cruise speed along the line, m/s. ground_z: floor height below start, m.
        hold_s: hold at the end, s. Others as for `hover`.
    """
    _check_common(speed, climb_speed, ramp_s, yaw)
    check_range("hold_s", hold_s, 0.0, 3600.0, low_open=False)
    start, end = as_point(start, "start"), as_point(end, "end")
    check_range("ground_z", ground_z, -np.inf, start[2], high_open=True)
    if np.linalg.norm(np.subtract(end, start)) <= 1e-9:
        raise ValueError(f"end = {end} equals start; a line needs two distinct points")
    rise = Move.at_speed((start[0], start[1], float(ground_z)), start, climb_speed, ramp_s,
                         "rise")
    cruise = Move.at_speed(start, end, speed, ramp_s, "cruise")
    return Trajectory("line", "line", (rise, cruise, Hold(end, float(hold_s))), float(yaw))


def make_trajectory(name: str, bounds_lo=DEFAULT_BOUNDS_LO, bounds_hi=DEFAULT_BOUNDS_HI,
                    **kw) -> Trajectory:
    """Build a trajectory by name (one of TRAJECTORIES) in the given flight space.

    Keyword arguments go to the constructor. A "line" is defined by its end points, not by the
    space; its start and end must lie inside the bounds.
    """
    if name not in TRAJECTORIES:
        raise ValueError(f"unknown trajectory name {name!r}; allowed: {TRAJECTORIES}")
    if name == "hover":
        return hover(bounds_lo=bounds_lo, bounds_hi=bounds_hi, **kw)
    if name == "square":
        return square(bounds_lo, bounds_hi, **kw)
    if name == "figure8":
        return figure8(bounds_lo, bounds_hi, **kw)
    lo, hi = as_bounds(bounds_lo, bounds_hi)
    traj = line(**kw)
    cruise = cast(Move, traj.segments[1])  # line() lays out (rise, cruise, hold)
    for field, point in (("start", cruise.p0), ("end", cruise.p1)):
        if np.any(np.asarray(point) < lo) or np.any(np.asarray(point) > hi):
            raise ValueError(f"line {field} = {point} is outside bounds_lo = {lo.tolist()}, "
                             f"bounds_hi = {hi.tolist()}; move it inside or widen the bounds")
    return traj
