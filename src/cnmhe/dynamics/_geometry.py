"""Rotor geometry: one definition shared by the plant and the mixer, so they cannot disagree.

Body frame x forward, y left, z up. A rotor with spin s = +1 turns counter-clockwise seen from
above; its drag torque on the body is -s c_tau T about z.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Float
from cnmhe.dynamics._params import VehicleParams


class RotorGeometry(eqx.Module):
    """Hub positions, spin directions and the allocation matrix of a quadrotor.

    Attributes:
        hubs_b: (4, 3) hub positions in the body frame, m.
        spins: (4,) +1 counter-clockwise, -1 clockwise (seen from above).
        allocation: (4, 4) A with [f, Mx, My, Mz] = A @ [T1, T2, T3, T4].
        allocation_inv: (4, 4) its inverse (computed once, in NumPy).
    """

    hubs_b: Float[Array, "4 3"]
    spins: Float[Array, "4"]
    allocation: Float[Array, "4 4"]
    allocation_inv: Float[Array, "4 4"]

    @classmethod
    def from_params(cls, params: VehicleParams) -> RotorGeometry:
        d = params.arm_length
        if params.layout == "x":
            # Crazyflie numbering: M1 front-right, then clockwise seen from above.
            angles = np.deg2rad([-45.0, -135.0, 135.0, 45.0])
            spins = np.array([-1.0, 1.0, -1.0, 1.0])
        else:
            # The paper's "+" matrix (Lee et al., z down) written in our z-up frame:
            # rotor 1 front, 2 right, 3 back, 4 left; Mz = c_tau (T1 - T2 + T3 - T4).
            angles = np.deg2rad([0.0, -90.0, 180.0, 90.0])
            spins = np.array([-1.0, 1.0, -1.0, 1.0])
        hubs = np.stack([d * np.cos(angles), d * np.sin(angles), np.zeros(4)], -1)
        hubs[np.abs(hubs) < 1e-15] = 0.0
        A = np.stack([
            np.ones(4),
            hubs[:, 1],  # Mx = sum y_i T_i
            -hubs[:, 0],  # My = -sum x_i T_i
            -spins * params.c_tau,  # Mz = -sum s_i c_tau T_i
        ])
        return cls(jnp.asarray(hubs), jnp.asarray(spins), jnp.asarray(A),
                   jnp.asarray(np.linalg.inv(A)))
