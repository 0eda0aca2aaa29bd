"""Frame conventions and NumPy rotation helpers for logs.

Our frames (DESIGN.md): world ENU with z up, body FLU (x forward, y left, z up), quaternions
(w, x, y, z) body to world. PX4 logs use world NED (x north, y east, z down) and body FRD
(x forward, y right, z down). The conversions, written once here:

- world vectors: v_enu = R_ENU_NED v_ned = (v_ned_y, v_ned_x, -v_ned_z)
  (east = NED y, north = NED x, up = -down);
- body vectors: v_flu = R_FRD_FLU^T v_frd = (v_frd_x, -v_frd_y, -v_frd_z) (R_FRD_FLU is its own
  inverse: a half turn about the forward axis);
- attitude: R_enu_flu = R_ENU_NED R_ned_frd R_FRD_FLU, i.e.
  q_enu_flu = q_ned_to_enu * q_ned_frd * q_frd_to_flu with q_ned_to_enu = (0, 1/sqrt2, 1/sqrt2, 0)
  (half turn about the NED axis between north and east) and q_frd_to_flu = (0, 1, 0, 0)
  (half turn about the forward axis).

Euler angles are Z-Y-X (yaw, pitch, roll): R = Rz(yaw) Ry(pitch) Rx(roll), body to world.
The quaternion helpers are NumPy twins of cnmhe.dynamics' JAX ones (a test checks that they
agree): called eagerly on logs of every length, the JAX versions recompile per shape.
"""

from __future__ import annotations

import numpy as np

_H = np.sqrt(0.5)
R_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_FRD_FLU = np.diag([1.0, -1.0, -1.0])
Q_ENU_NED = np.array([0.0, _H, _H, 0.0])
Q_FRD_FLU = np.array([0.0, 1.0, 0.0, 0.0])


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of (..., 4) quaternions."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a, float), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b, float), -1, 0)
    return np.stack([aw * bw - ax * bx - ay * by - az * bz,
                     aw * bx + ax * bw + ay * bz - az * by,
                     aw * by - ax * bz + ay * bw + az * bx,
                     aw * bz + ax * by - ay * bx + az * bw], -1)


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    w, x, y, z = np.moveaxis(np.asarray(q, float), -1, 0)
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def rot_to_quat(R: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with w >= 0.

    Takes, per matrix, the branch with the largest diagonal term (Shepperd's method), the
    numerically safe one; non-finite matrices give NaN.
    """
    R = np.asarray(R, float)
    tr = np.trace(R, axis1=-2, axis2=-1)
    r = lambda i, j: R[..., i, j]  # noqa: E731
    s01, s02, s12 = r(0, 1) + r(1, 0), r(0, 2) + r(2, 0), r(1, 2) + r(2, 1)
    d10, d02, d21 = r(1, 0) - r(0, 1), r(0, 2) - r(2, 0), r(2, 1) - r(1, 2)
    cands = np.stack([
        np.stack([1 + tr, d21, d02, d10], -1),
        np.stack([d21, 1 + 2 * r(0, 0) - tr, s01, s02], -1),
        np.stack([d02, s01, 1 + 2 * r(1, 1) - tr, s12], -1),
        np.stack([d10, s02, s12, 1 + 2 * r(2, 2) - tr], -1),
    ], -2)
    diag = np.stack([tr, r(0, 0), r(1, 1), r(2, 2)], -1)
    idx = np.argmax(np.where(np.isfinite(diag), diag, -np.inf), axis=-1)
    q = np.take_along_axis(cands, idx[..., None, None], axis=-2)[..., 0, :]
    with np.errstate(invalid="ignore", divide="ignore"):
        q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def euler_zyx_to_quat(roll, pitch, yaw) -> np.ndarray:
    """Z-Y-X Euler angles (rad, (...)) -> (..., 4) quaternion qz(yaw) qy(pitch) qx(roll)."""
    cr, sr = np.cos(0.5 * np.asarray(roll)), np.sin(0.5 * np.asarray(roll))
    cp, sp = np.cos(0.5 * np.asarray(pitch)), np.sin(0.5 * np.asarray(pitch))
    cy, sy = np.cos(0.5 * np.asarray(yaw)), np.sin(0.5 * np.asarray(yaw))
    return np.stack([
        cy * cp * cr + sy * sp * sr,
        cy * cp * sr - sy * sp * cr,
        cy * sp * cr + sy * cp * sr,
        sy * cp * cr - cy * sp * sr,
    ], -1)


def quat_to_euler_zyx(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(..., 4) unit quaternion -> Z-Y-X Euler angles (roll, pitch, yaw) in rad."""
    w, x, y, z = (np.asarray(q)[..., i] for i in range(4))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = np.arcsin(np.clip(2 * (w * y - x * z), -1.0, 1.0))
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def ned_to_enu(v_ned: np.ndarray) -> np.ndarray:
    """(..., 3) world vectors NED -> ENU: (north, east, down) -> (east, north, up)."""
    v = np.asarray(v_ned, float)
    return np.stack([v[..., 1], v[..., 0], -v[..., 2]], -1)


def frd_to_flu(v_frd: np.ndarray) -> np.ndarray:
    """(..., 3) body vectors FRD -> FLU: (x, y, z) -> (x, -y, -z)."""
    v = np.asarray(v_frd, float)
    return np.stack([v[..., 0], -v[..., 1], -v[..., 2]], -1)


def quat_ned_frd_to_enu_flu(q_ned_frd: np.ndarray) -> np.ndarray:
    """(..., 4) attitude FRD body -> NED world  ->  FLU body -> ENU world (w >= 0)."""
    q = quat_mul(quat_mul(Q_ENU_NED, q_ned_frd), Q_FRD_FLU)
    return q * np.where(q[..., :1] < 0, -1.0, 1.0)


def rot_ned_frd_to_enu_flu(R_ned_frd: np.ndarray) -> np.ndarray:
    """(..., 3, 3) attitude matrices, the same conversion as `quat_ned_frd_to_enu_flu`."""
    return R_ENU_NED @ np.asarray(R_ned_frd, float) @ R_FRD_FLU


def align_hemisphere(q: np.ndarray) -> np.ndarray:
    """(T, 4) quaternions with signs flipped so that consecutive samples have q_k . q_k-1 >= 0.

    q and -q are the same rotation; interpolating between opposite signs would pass through
    a zero quaternion, so a sequence is made sign-continuous first.
    """
    q = np.array(q, float)
    flips = np.sum(q[1:] * q[:-1], axis=-1) < 0
    sign = np.concatenate([[1.0], np.where(np.cumsum(flips) % 2 == 1, -1.0, 1.0)])
    return q * sign[:, None]


def bracket(t_src: np.ndarray, t_new: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index i and weight u with t_new = (1 - u) t_src[i] + u t_src[i + 1] (clamped to the ends)."""
    i = np.clip(np.searchsorted(t_src, t_new, side="right") - 1, 0, len(t_src) - 2)
    u = (t_new - t_src[i]) / (t_src[i + 1] - t_src[i])
    return i, np.clip(u, 0.0, 1.0)


def interp_linear(t_src: np.ndarray, x_src: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Linear interpolation of (T, ...) samples onto t_new (times inside [t_src[0], t_src[-1]])."""
    if len(t_src) == 1:
        return np.repeat(x_src[:1], len(t_new), axis=0)
    i, u = bracket(t_src, t_new)
    u = u.reshape(u.shape + (1,) * (x_src.ndim - 1))
    return (1 - u) * x_src[i] + u * x_src[i + 1]


def interp_quat(t_src: np.ndarray, q_src: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """Spherical linear interpolation (slerp) of (T, 4) unit quaternions onto t_new.

    Exact for a rotation at constant angular velocity between two samples; falls back to the
    normalised linear interpolation below 1e-6 rad, where the two agree to rounding.
    """
    if len(t_src) == 1:
        return np.repeat(q_src[:1], len(t_new), axis=0)
    q = align_hemisphere(q_src)
    i, u = bracket(t_src, t_new)
    q0, q1 = q[i], q[i + 1]
    dot = np.clip(np.sum(q0 * q1, -1) / (np.linalg.norm(q0, axis=-1) * np.linalg.norm(q1, axis=-1)),
                  -1.0, 1.0)
    theta = np.arccos(dot)
    small = theta < 1e-6
    s = np.where(small, 1.0, np.sin(theta))
    w0 = np.where(small, 1 - u, np.sin((1 - u) * theta) / s)
    w1 = np.where(small, u, np.sin(u * theta) / s)
    out = w0[:, None] * q0 + w1[:, None] * q1
    return out / np.linalg.norm(out, axis=-1, keepdims=True)
