"""The navigation state: what the on-board estimator hands to the controller."""

from typing import NamedTuple

from cnmhe._types import Array, Float


class NavState(NamedTuple):
    """Estimated rigid-body state of the vehicle (the controller's only view of it).

    Attributes:
        p_w: (3,) position, world frame (z up), m.
        v_w: (3,) velocity, world frame, m/s.
        q_wb: (4,) attitude quaternion (w, x, y, z), body to world.
        omega_b: (3,) body angular rate, body frame, rad/s.
    """

    p_w: Float[Array, "3"]
    v_w: Float[Array, "3"]
    q_wb: Float[Array, "4"]
    omega_b: Float[Array, "3"]
