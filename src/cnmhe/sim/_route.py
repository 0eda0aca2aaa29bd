"""The cross route (trajectories.cross) as a training scenario: one context's jet met from four
sides, in the lab's training space, labelled with that context."""

from __future__ import annotations

import numpy as np

from cnmhe.sim._loop_types import Scenario
from cnmhe.sim._scenario import n_frames_for, scenario
from cnmhe.trajectories import Move, Trajectory, cross
from cnmhe.world import Lab, default_lab

_WINDOW_FRAMES = 100  # 2 s at 50 Hz: training cuts flights into windows of this many frames


def route_trajectory(lab: Lab | None = None, **route_kw) -> Trajectory:
    """The cross route of `lab` (default the paper's lab), inside its training space.

    Centred on the training line's middle (where every training context's jet is aimed) at the
    line's speed, rising from the training space's floor at the lab's climb speed; `route_kw`
    overrides any argument of `cross` (centre, half_length, speed, hover_s, ...). ValueError if a
    leg leaves the training space.
    """
    lab = lab or default_lab()
    line = lab.training_line
    lo, hi = (np.asarray(b, float) for b in lab.training_bounds)
    kw = {"centre": line.middle, "speed": line.speed, "ground_z": float(lo[2]),
          "climb_speed": lab.paths.climb_speed, **route_kw}
    traj = cross(**kw)
    # Straight legs stay inside the box of their end points, so the end points decide.
    for seg in traj.segments:
        if not isinstance(seg, Move):
            continue
        for point in (seg.p0, seg.p1):
            if np.any(np.asarray(point) < lo) or np.any(np.asarray(point) > hi):
                raise ValueError(f"route leg {seg.label!r} reaches {point}, outside the training "
                                 f"space lo = {lo.tolist()}, hi = {hi.tolist()}; lower "
                                 "half_length or move the centre")
    return traj


def route_scenario(context: str, *, lab: Lab | None = None, n_frames: int | None = None,
                   params=None, **route_kw) -> Scenario:
    """The cross route of `lab` flown through the training flow of `context`.

    As `training_scenario`, with the route in place of the straight line: the training space's
    bounds, every frame labelled with the context's index, the lab's contexts as the label set.

    Args:
        context: a training context's name (lab.context_by_name).
        lab: the lab (default the paper's). n_frames: frames (default the route plus a short
            tail; ROUTE_FRAMES for the default route in whole 2 s windows).
        params: VehicleParams to check the route's thrust and tilt against (optional).
        route_kw: arguments of `trajectories.cross`, overriding the lab's (see route_trajectory).
    """
    lab = lab or default_lab()
    ctx = lab.context_by_name(context)
    lo, hi = lab.training_bounds
    traj = route_trajectory(lab, **route_kw)
    if params is not None:
        traj.check(lo, hi, params)
    return scenario(traj, ctx.field, (lo, hi), fixed_context=ctx.index, contexts=lab.contexts,
                    n_frames=n_frames)


# The default route's frames rounded up to whole windows, so batches of routes cut evenly.
ROUTE_FRAMES = -(-n_frames_for(route_trajectory()) // _WINDOW_FRAMES) * _WINDOW_FRAMES
