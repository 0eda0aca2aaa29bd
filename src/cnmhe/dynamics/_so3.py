"""SO(3) and unit-quaternion helpers (scalar-first quaternions, body-to-world rotations).

Near the zero rotation the exponential and logarithm switch to Taylor series through a safe
`where`, so that values and gradients stay finite (the jaxlie habit).
"""

import jax.numpy as jnp

from cnmhe._types import Mat3, Quat, Vec3

_SMALL = 1e-8


def hat(w: Vec3) -> Mat3:
    """Skew-symmetric matrix with hat(w) @ v == cross(w, v)."""
    z = jnp.zeros_like(w[..., 0])
    return jnp.stack(
        [
            jnp.stack([z, -w[..., 2], w[..., 1]], -1),
            jnp.stack([w[..., 2], z, -w[..., 0]], -1),
            jnp.stack([-w[..., 1], w[..., 0], z], -1),
        ],
        -2,
    )


def vee(S: Mat3) -> Vec3:
    """Inverse of `hat` (takes the skew part of S)."""
    return 0.5 * jnp.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], -1
    )


def quat_mul(a: Quat, b: Quat) -> Quat:
    """Hamilton product a * b."""
    aw, ax, ay, az = a[..., 0], a[..., 1], a[..., 2], a[..., 3]
    bw, bx, by, bz = b[..., 0], b[..., 1], b[..., 2], b[..., 3]
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def quat_conj(q: Quat) -> Quat:
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def quat_normalize(q: Quat) -> Quat:
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True)


def quat_to_rot(q: Quat) -> Mat3:
    """Rotation matrix of a unit quaternion (body to world)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return jnp.stack(
        [
            jnp.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            jnp.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            jnp.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def rot_to_quat(R: Mat3) -> Quat:
    """Unit quaternion (w >= 0) of a rotation matrix, by the numerically safest branch."""
    tr = R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2]
    cands = jnp.stack(
        [
            jnp.stack([1 + tr, R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0],
                       R[..., 1, 0] - R[..., 0, 1]], -1),
            jnp.stack([R[..., 2, 1] - R[..., 1, 2], 1 + 2 * R[..., 0, 0] - tr,
                       R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0]], -1),
            jnp.stack([R[..., 0, 2] - R[..., 2, 0], R[..., 0, 1] + R[..., 1, 0],
                       1 + 2 * R[..., 1, 1] - tr, R[..., 1, 2] + R[..., 2, 1]], -1),
            jnp.stack([R[..., 1, 0] - R[..., 0, 1], R[..., 0, 2] + R[..., 2, 0],
                       R[..., 1, 2] + R[..., 2, 1], 1 + 2 * R[..., 2, 2] - tr], -1),
        ],
        -2,
    )
    diag = jnp.stack([tr, R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]], -1)
    idx = jnp.argmax(diag, axis=-1)
    q = jnp.take_along_axis(cands, idx[..., None, None], axis=-2)[..., 0, :]
    q = quat_normalize(q)
    return q * jnp.where(q[..., :1] < 0, -1.0, 1.0)


def so3_exp(phi: Vec3) -> Mat3:
    """Rodrigues' formula; Taylor series below a small angle."""
    th2 = jnp.sum(phi * phi, axis=-1)[..., None, None]
    small = th2 < _SMALL
    th2s = jnp.where(small, 1.0, th2)
    th = jnp.sqrt(th2s)
    a = jnp.where(small, 1 - th2 / 6, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24, (1 - jnp.cos(th)) / th2s)
    K = hat(phi)
    return jnp.eye(3, dtype=phi.dtype) + a * K + b * (K @ K)


def so3_log(R: Mat3) -> Vec3:
    """Rotation vector of R (angle below pi), through the quaternion for robustness."""
    q = rot_to_quat(R)
    return quat_log(q)


def quat_exp(phi: Vec3) -> Quat:
    """Unit quaternion of the rotation vector phi."""
    th2 = jnp.sum(phi * phi, axis=-1, keepdims=True)
    small = th2 < _SMALL
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    half = 0.5 * th
    s = jnp.where(small, 0.5 - th2 / 48, jnp.sin(half) / th)
    c = jnp.where(small, 1 - th2 / 8, jnp.cos(half))
    return jnp.concatenate([c, s * phi], -1)


def quat_log(q: Quat) -> Vec3:
    """Rotation vector of a unit quaternion (the shorter way round)."""
    q = q * jnp.where(q[..., :1] < 0, -1.0, 1.0)
    v = q[..., 1:]
    n2 = jnp.sum(v * v, axis=-1, keepdims=True)
    small = n2 < _SMALL
    n = jnp.sqrt(jnp.where(small, 1.0, n2))
    w = q[..., :1]
    scale = jnp.where(small, 2.0 / w * (1 - n2 / (3 * w * w)), 2.0 * jnp.arctan2(n, w) / n)
    return scale * v


def rot_z(yaw) -> Mat3:
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    return jnp.stack([jnp.stack([c, -s, z], -1), jnp.stack([s, c, z], -1),
                      jnp.stack([z, z, o], -1)], -2)
