"""The reference a trajectory hands the controller: position and three derivatives, plus yaw."""

from typing import NamedTuple

import numpy as np


class Reference(NamedTuple):
    """Reference at one or more times (NumPy float64; a pytree, so jnp.asarray maps over it).

    Attributes:
        p: [..., 3] position, world frame, m.
        v: [..., 3] velocity, m/s.
        a: [..., 3] acceleration, m/s^2.
        j: [..., 3] jerk, m/s^3.
        yaw: [...] yaw angle, rad.
        yaw_rate: [...] yaw rate, rad/s.
    """

    p: np.ndarray
    v: np.ndarray
    a: np.ndarray
    j: np.ndarray
    yaw: np.ndarray
    yaw_rate: np.ndarray
