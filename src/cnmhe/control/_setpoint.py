"""The controller's setpoint: a flat-output reference sample.

Defined here so that control/ does not depend on trajectories/; a `cnmhe.trajectories.Reference`
can be passed wherever a `Setpoint` is expected, since the field names and meanings match.
"""

from typing import NamedTuple

from cnmhe._types import Array, Float


class Setpoint(NamedTuple):
    """Desired flat outputs and their derivatives at one instant (world frame, z up).

    Attributes:
        p: (3,) position, m.
        v: (3,) velocity, m/s.
        a: (3,) acceleration, m/s^2.
        j: (3,) jerk, m/s^3 (gives the commanded body rate by differential flatness).
        yaw: () heading, rad (angle of the desired body x axis about world z).
        yaw_rate: () rad/s.
    """

    p: Float[Array, "3"]
    v: Float[Array, "3"]
    a: Float[Array, "3"]
    j: Float[Array, "3"]
    yaw: Float[Array, ""]
    yaw_rate: Float[Array, ""]
