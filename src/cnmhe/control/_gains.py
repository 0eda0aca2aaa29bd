"""Gains of the Lee geometric controller, with the Crazyflie firmware's defaults.

Source of the defaults: bitcraze/crazyflie-firmware, src/modules/src/controller/controller_lee.c
(the 2024 version by K. Wahba): Kpos_P = 7, Kpos_D = 4 per unit mass (the firmware multiplies the
desired acceleration by the mass), KR = (0.007, 0.007, 0.008) N m/rad, Komega = (0.00115, 0.00115,
0.002) N m s/rad. The firmware's integral terms (Kpos_I = 0, KI = 0.03) are not part of Lee's law
and are left out: the disturbance terms F_dist and tau_dist play their role here.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Float
from cnmhe.dynamics import VehicleParams

# Firmware defaults (see the module docstring).
FW_KPOS_P = 7.0  # 1/s^2, per unit mass
FW_KPOS_D = 4.0  # 1/s, per unit mass
FW_KR = (0.007, 0.007, 0.008)  # N m/rad
FW_KOMEGA = (0.00115, 0.00115, 0.002)  # N m s/rad


def _as_gain(name: str, value) -> Float[Array, "3"]:
    """Broadcast a scalar or 3-vector to a float (3,) array; check it when it is concrete."""
    arr = jnp.broadcast_to(jnp.asarray(value, dtype=float), (3,))
    if not isinstance(arr, jax.core.Tracer):  # gains built inside jit are not checked
        vals = np.asarray(arr)
        if not np.all(np.isfinite(vals)) or np.any(vals <= 0):
            raise ValueError(f"LeeGains.{name} must be positive and finite (a scalar or three "
                             f"values), got {vals.tolist()}")
    return arr


class LeeGains(eqx.Module):
    """Diagonal gains of Lee's law (Lee, Leok, McClamroch 2010; the paper's Eqs. for f and M).

    Attributes:
        k_x: (3,) position gain, N/m.
        k_v: (3,) velocity gain, N s/m.
        k_R: (3,) attitude gain, N m/rad.
        k_W: (3,) body-rate gain, N m s/rad.
    Each may be given as a scalar (the same on every axis); all must be positive.
    """

    k_x: Float[Array, "3"]
    k_v: Float[Array, "3"]
    k_R: Float[Array, "3"]
    k_W: Float[Array, "3"]

    def __init__(self, k_x, k_v, k_R, k_W):
        self.k_x = _as_gain("k_x", k_x)
        self.k_v = _as_gain("k_v", k_v)
        self.k_R = _as_gain("k_R", k_R)
        self.k_W = _as_gain("k_W", k_W)

    @classmethod
    def from_params(cls, params: VehicleParams) -> LeeGains:
        """The Crazyflie firmware's defaults; the position gains scale with the vehicle's mass."""
        m = params.mass
        return cls(k_x=FW_KPOS_P * m, k_v=FW_KPOS_D * m, k_R=FW_KR, k_W=FW_KOMEGA)
