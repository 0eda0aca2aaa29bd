"""Gains of the Lee geometric controller, with the Crazyflie firmware's defaults.

Source of the defaults: bitcraze/crazyflie-firmware, src/modules/src/controller/controller_lee.c
(the 2024 version by K. Wahba): Kpos_P = 7, Kpos_D = 4 per unit mass (the firmware multiplies the
desired acceleration by the mass), KR = (0.007, 0.007, 0.008) N m/rad, Komega = (0.00115, 0.00115,
0.002) N m s/rad. The firmware's integral terms (Kpos_I = 0, KI = 0.03) are not part of Lee's law
and are left out: the disturbance terms F_dist and tau_dist play their role here.

Other vehicles (`LeeGains.from_params`): the firmware's gains are those of a 29 g vehicle of
inertia J_fw = (16.57, 16.66, 29.26) x 1e-6 kg m^2 (the inertia its controller_lee.c holds). Lee
et al. write the law as f = (-k_x e_x - k_v e_v + m g e3 + m a_d) . R e3 and M = -k_R e_R -
k_W e_W + ...: the closed loop's natural frequencies and damping are sqrt(k_x / m), k_v / m,
sqrt(k_R / J), k_W / J. Keeping them those of the Crazyflie means position gains times the mass
(k_x = 7 m, k_v = 4 m) and attitude gains times the inertia per axis (k_R = KR J / J_fw, k_W =
Komega J / J_fw), which is the rule here. A Crazyflie 2.1 gets factors of exactly 1, the
firmware's numbers. Without the inertia factor a 2.6 kg quadrotor (J about 450 J_fw) gets
attitude gains 450 times too soft for its inertia and leaves a line by more than a metre.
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
# The inertia the firmware's attitude gains are tuned for (kg m^2; crazyflie21()'s, a test checks
# they agree), plain floats so that importing cnmhe creates no JAX array.
FW_INERTIA = (16.57e-6, 16.66e-6, 29.26e-6)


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
        """The Crazyflie firmware's gains carried to `params` (the module docstring's rule):
        position gains times the mass, attitude gains times the inertia over the firmware's
        J_fw per axis, so every vehicle's loop has the Crazyflie's natural frequencies and
        damping; a Crazyflie 2.1 gets the firmware's numbers exactly."""
        m = params.mass
        r = jnp.asarray(params.inertia) / jnp.asarray(FW_INERTIA)  # may be traced
        return cls(k_x=FW_KPOS_P * m, k_v=FW_KPOS_D * m, k_R=jnp.asarray(FW_KR) * r,
                   k_W=jnp.asarray(FW_KOMEGA) * r)
