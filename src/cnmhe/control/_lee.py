"""The disturbance-aware Lee geometric controller, in our z-up world frame.

Lee, Leok and McClamroch, "Geometric tracking control of a quadrotor UAV on SE(3)", CDC 2010, with
the paper's disturbance terms (Sec. "Disturbance-Aware Lee Controller", Eqs. for f and M). Lee
writes z down; with z up the same law reads

    F_des = -k_x e_x - k_v e_v + m g e3 + m a_d - F_dist_w,       f = F_des . R e3,
    M = -k_R e_R - k_W e_W + W x J W - J (hat(W) R^T R_c W_c - R^T R_c dW_c) - tau_dist_b.

Passing zeros for F_dist_w and tau_dist_b gives the disturbance-unaware controller.

The commanded body rate W_c comes from differential flatness: R_c is a function of (F_des, yaw),
and along the reference dF_des/dt ~ m j_d (the feedback terms' derivatives need the unmeasured
acceleration error and are left out, as in the Crazyflie firmware). One forward-mode derivative
(`jax.jvp`) of that map gives dR_c/dt exactly, and W_c = vee(R_c^T dR_c/dt). dW_c would need the
reference snap, which a `Setpoint` does not carry, so dW_c = 0 (as in the firmware's Lee
controller); the attitude loop absorbs the small lag this leaves.
"""

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float, Mat3, Scalar, Vec3
from cnmhe.control._gains import LeeGains
from cnmhe.control._setpoint import Setpoint
from cnmhe.dynamics import GRAVITY, VehicleParams, quat_to_rot, vee

if TYPE_CHECKING:  # for the annotation only: the controller reads a NavState by its fields
    from cnmhe.estimation import NavState

# A desired force below this fraction of the weight is a free-fall command: its direction is
# meaningless, so the controller holds the current thrust axis instead of dividing by ~0.
FREE_FALL_FRACTION = 1e-2
# |b3c x b1d| below this: the thrust axis is (almost) along the desired heading, where Lee's
# construction is singular; build b1c from b2d = (-sin yaw, cos yaw, 0) instead.
_PARALLEL = 1e-6


def _safe_unit(x: Vec3, tiny: float) -> tuple[Vec3, Array]:
    """x/|x| and the flag |x| < tiny; the guarded division keeps values and gradients finite."""
    n2 = jnp.sum(x * x)
    small = n2 < tiny * tiny
    return x / jnp.sqrt(jnp.where(small, 1.0, n2)), small


def commanded_rotation(F_des_w: Vec3, yaw: Scalar, b3_fallback: Vec3, f_min: float) -> Mat3:
    """Lee's commanded attitude R_c = [b1c b2c b3c] (body to world).

    b3c = F_des/|F_des|, b1d = (cos yaw, sin yaw, 0), b2c = b3c x b1d/|.|, b1c = b2c x b3c.

    Args:
        F_des_w: (3,) desired force, world frame, N.
        yaw: () desired heading, rad.
        b3_fallback: (3,) unit thrust axis used when |F_des_w| < f_min (free-fall command).
        f_min: N, the free-fall threshold.
    Returns:
        (3, 3) rotation matrix R_c.
    """
    u, small = _safe_unit(F_des_w, f_min)
    b3 = jnp.where(small, b3_fallback, u)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    zero = jnp.zeros_like(c)
    b1d = jnp.stack([c, s, zero])
    b2d = jnp.stack([-s, c, zero])
    b2_main, degenerate = _safe_unit(jnp.cross(b3, b1d), _PARALLEL)
    # b3 (anti)parallel to b1d is perpendicular to b2d, so b2d x b3 is a unit vector there.
    b1_alt, _ = _safe_unit(jnp.cross(b2d, b3), _PARALLEL)
    b2 = jnp.where(degenerate, jnp.cross(b3, b1_alt), b2_main)
    b1 = jnp.cross(b2, b3)
    return jnp.stack([b1, b2, b3], axis=-1)


def commanded_rotation_and_rate(
    F_des_w: Vec3, dF_des_w: Vec3, yaw: Scalar, yaw_rate: Scalar, b3_fallback: Vec3, f_min: float
) -> tuple[Mat3, Vec3]:
    """R_c and the body rate W_c with dR_c/dt = R_c hat(W_c), by differential flatness.

    Args:
        F_des_w: (3,) desired force, N; dF_des_w: (3,) its time derivative, N/s.
        yaw, yaw_rate: () rad and rad/s.
        b3_fallback, f_min: as in `commanded_rotation`.
    Returns:
        R_c (3, 3) and W_c (3,) in rad/s, expressed in the commanded frame.
    """
    yaw = jnp.asarray(yaw, dtype=F_des_w.dtype)
    yaw_rate = jnp.asarray(yaw_rate, dtype=F_des_w.dtype)
    R_c, dR_c = jax.jvp(lambda F, psi: commanded_rotation(F, psi, b3_fallback, f_min),
                        (F_des_w, yaw), (dF_des_w, yaw_rate))
    return R_c, vee(R_c.T @ dR_c)


def attitude_error(R_wb: Mat3, R_c: Mat3) -> Vec3:
    """e_R = 1/2 vee(R_c^T R - R^T R_c) (Lee's Eq. 10), rad-like, body frame."""
    return 0.5 * vee(R_c.T @ R_wb - R_wb.T @ R_c)


def lee_control(
    params: VehicleParams,
    gains: LeeGains,
    nav: "NavState",
    sp: Setpoint,
    F_dist_w: Float[Array, "3"],
    tau_dist_b: Float[Array, "3"],
) -> tuple[Scalar, Vec3]:
    """Collective thrust and body moment of the disturbance-aware Lee controller.

    Args:
        params: vehicle (mass, inertia).
        gains: `LeeGains`.
        nav: estimated state (p_w, v_w, q_wb, omega_b).
        sp: setpoint (p, v, a, j, yaw, yaw_rate); a `cnmhe.trajectories.Reference` works too.
        F_dist_w: (3,) estimated disturbance force, world frame, N (zeros: disturbance-unaware).
        tau_dist_b: (3,) estimated disturbance torque, body frame, N m.
    Returns:
        f: () collective thrust along body z, N (may be negative; the mixer saturates it).
        M_b: (3,) body moment, N m.
    """
    m, J = params.mass, params.J
    R = quat_to_rot(nav.q_wb)
    e3 = jnp.array([0.0, 0.0, 1.0], R.dtype)
    W = nav.omega_b
    b3 = R[:, 2]

    e_x = nav.p_w - sp.p
    e_v = nav.v_w - sp.v
    F_des = -gains.k_x * e_x - gains.k_v * e_v + m * GRAVITY * e3 + m * sp.a - F_dist_w
    f = F_des @ b3

    f_min = FREE_FALL_FRACTION * m * GRAVITY
    R_c, W_c = commanded_rotation_and_rate(F_des, m * sp.j, sp.yaw, sp.yaw_rate, b3, f_min)
    dW_c = jnp.zeros(3, R.dtype)  # needs the reference snap; see the module docstring

    e_R = attitude_error(R, R_c)
    RtRc = R.T @ R_c
    W_ref = RtRc @ W_c
    e_W = W - W_ref
    M = (-gains.k_R * e_R - gains.k_W * e_W + jnp.cross(W, J @ W)
         - J @ (jnp.cross(W, W_ref) - RtRc @ dW_c) - tau_dist_b)
    return f, M
