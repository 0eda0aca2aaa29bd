"""A training route through one jet: four crossings at speed, two hovers inside, in and out.

The straight training line crosses a context's jet once, in one heading. This route, centred on
the point the jet is aimed at, crosses it in all four horizontal headings at cruise speed, hovers
in it twice (stopping in it and starting from rest in it) and leaves it, so one flight meets the
jet from four sides and in the transients of entering, stopping and leaving.
"""

from __future__ import annotations

import numpy as np

from cnmhe.trajectories._library import _check_common
from cnmhe.trajectories._segments import Hold, Move
from cnmhe.trajectories._trajectory import Trajectory
from cnmhe.trajectories._validate import as_point, check_range

_END_HOLD_S = 1.0  # s at the end point: the reference settles before the flight is cut


def cross(centre, half_length: float = 0.6, speed: float = 0.3, *, ground_z: float = 0.0,
          hover_s: float = 2.0, climb_speed: float = 0.25, ramp_s: float = 1.0,
          yaw: float = 0.0) -> Trajectory:
    """Rise beside `centre`, cross it along +x, -x, -y and +y at `speed`, hover there twice, leave.

    With C = centre, h = half_length and A = C - (h, 0, 0), the legs are, in order:
    "rise" from (A_x, A_y, ground_z) to A; "cross_+x" A -> C + (h, 0, 0) and "cross_-x" back to A
    (through C both ways); "enter_+x" A -> C and "hover_1" for `hover_s`; "exit_+y" C ->
    C + (0, h, 0), "cross_-y" to C - (0, h, 0) and "cross_+y" back (through C both ways);
    "enter_-y" to C and "hover_2"; "leave_-x" C -> A and "hold" 1 s. Every leg starts and ends at
    rest; a crossing leg is 2h long, so with h >= speed * ramp_s / 2 it passes C in its cruise,
    at exactly `speed`.

    A move long enough to cruise lasts ramp_s + length / speed, so the whole route lasts
    ramp_s + (C_z - ground_z) / climb_speed (the rise) + 8 ramp_s + 12 h / speed + 2 hover_s + 1;
    with the defaults (h = 0.6 m, 0.3 m/s, 1 s ramps, 2 s hovers) and C_z - ground_z = 0.5 m that
    is 3 + 32 + 4 + 1 = 40 s.

    Args:
        centre: (3,) the jet's aim point, m; the route flies at its height.
        half_length: h, how far each leg reaches past the centre, m (> 0).
        speed: horizontal cruise speed, m/s. ground_z: floor height below A, m (< C_z).
        hover_s: each hover at the centre, s (>= 0).
        climb_speed: vertical cruise speed of the rise, m/s. ramp_s: ramp time of every move, s.
        yaw: constant yaw, rad.
    Returns:
        A "custom" Trajectory named "cross".
    """
    _check_common(speed, climb_speed, ramp_s, yaw)
    check_range("half_length", half_length, 0.0, np.inf, high_open=True)
    check_range("hover_s", hover_s, 0.0, 3600.0, low_open=False)
    c = np.asarray(as_point(centre, "centre"))
    check_range("ground_z", ground_z, -np.inf, float(c[2]), high_open=True)
    ex, ey = np.array([half_length, 0.0, 0.0]), np.array([0.0, half_length, 0.0])
    a = c - ex
    # (label, end point) of each horizontal leg; each starts where the last one ended.
    legs = (("cross_+x", c + ex), ("cross_-x", a), ("enter_+x", c), ("hover_1", None),
            ("exit_+y", c + ey), ("cross_-y", c - ey), ("cross_+y", c + ey), ("enter_-y", c),
            ("hover_2", None), ("leave_-x", a))
    segments: list[Move | Hold] = [
        Move.at_speed((a[0], a[1], float(ground_z)), a, climb_speed, ramp_s, "rise")]
    here = a
    for label, end in legs:
        if end is None:  # a hover at the current point (the centre)
            segments.append(Hold(as_point(here, label), float(hover_s), label))
            continue
        segments.append(Move.at_speed(here, end, speed, ramp_s, label))
        here = end
    segments.append(Hold(as_point(a, "hold"), _END_HOLD_S))
    return Trajectory("cross", "custom", tuple(segments), float(yaw))
