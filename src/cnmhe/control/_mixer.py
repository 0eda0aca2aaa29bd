"""The mixer: collective thrust and body moment to four rotor thrusts, with saturation.

Allocation comes from the shared `RotorGeometry` (the same matrix the plant uses), so the mixer
and the plant cannot disagree; it works for the "x" and "plus" layouts alike.

Saturation priority (most important first), the usual choice for multirotors because roll and
pitch keep the vehicle upright and steer it, while a yaw error is harmless for a while:
1. roll/pitch moment: kept exactly when its thrust spread fits in [thrust_min, thrust_max];
   otherwise scaled down as a whole (its direction is kept);
2. collective thrust: the requested f is shifted (along the pure-collective thrust pattern) into
   the interval that leaves the roll/pitch part inside the bounds;
3. yaw moment: scaled down by the largest factor in [0, 1] that keeps every rotor in bounds;
4. a final clip, which only removes rounding.
"""

import jax.numpy as jnp

from cnmhe._types import Array, Float, Scalar, Vec3
from cnmhe.dynamics import RotorGeometry, VehicleParams


def _safe_div(num: Array, den: Array, where_zero: float) -> Array:
    ok = den != 0
    return jnp.where(ok, num / jnp.where(ok, den, 1.0), where_zero)


def mix(geom: RotorGeometry, params: VehicleParams, f: Scalar, M_b: Vec3) -> Float[Array, "4"]:
    """Rotor thrusts that realise (f, M_b), saturated to [thrust_min, thrust_max].

    Args:
        geom: rotor geometry (allocation matrix A with [f, Mx, My, Mz] = A @ T).
        params: vehicle (thrust_min, thrust_max per rotor, N).
        f: () collective thrust, N.
        M_b: (3,) body moment, N m.
    Returns:
        (4,) rotor thrusts, N, each in [thrust_min, thrust_max]. Without saturation
        A @ thrusts == (f, M_b) exactly (to rounding).
    """
    lo, hi = params.thrust_min, params.thrust_max
    A_inv = geom.allocation_inv
    u = A_inv[:, 0]  # thrusts of one newton of pure collective (1/4 each for these layouts)
    T_rp = A_inv[:, 1:3] @ M_b[:2]
    T_yaw = A_inv[:, 3] * M_b[2]

    # 1. roll/pitch: shrink the whole pattern if its spread exceeds the thrust range.
    spread = jnp.max(T_rp) - jnp.min(T_rp)
    T_rp = T_rp * jnp.minimum(1.0, _safe_div(jnp.asarray(hi - lo), spread, 1.0))

    # 2. collective: the interval of f for which T_rp + f u stays in bounds (u > 0).
    f_lo = jnp.max((lo - T_rp) / u)
    f_hi = jnp.min((hi - T_rp) / u)
    f_c = jnp.clip(f, f_lo, jnp.maximum(f_lo, f_hi))
    T_base = T_rp + f_c * u

    # 3. yaw: the largest fraction of the yaw pattern that still fits on every rotor.
    room = jnp.where(T_yaw > 0, hi - T_base, T_base - lo)
    limits = _safe_div(jnp.maximum(room, 0.0), jnp.abs(T_yaw), jnp.inf)
    s_yaw = jnp.clip(jnp.min(limits), 0.0, 1.0)

    # 4. clip: removes only rounding when steps 1-3 succeeded.
    T_sat = jnp.clip(T_base + s_yaw * T_yaw, lo, hi)
    # Whatever fits as commanded is returned as commanded: the priorities above only decide
    # what to give up when it does not (the yaw pattern can pull a rotor back inside bounds
    # that roll/pitch plus collective alone would leave).
    T_full = A_inv @ jnp.concatenate([jnp.reshape(f, (1,)), M_b])
    fits = jnp.all((T_full >= lo) & (T_full <= hi))
    return jnp.where(fits, T_full, T_sat)


def thrust_to_omega(params: VehicleParams, T: Float[Array, "4"]) -> Float[Array, "4"]:
    """Rotor speed command omega = sqrt(T / k_thrust), rad/s (zero for T <= 0).

    Args:
        params: vehicle (k_thrust, N/(rad/s)^2).
        T: (4,) rotor thrusts, N.
    """
    pos = T > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, T, 1.0) / params.k_thrust), 0.0)
