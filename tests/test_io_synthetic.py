"""A synthetic flight with a known residual force, shared by the io tests, and its own checks.

The trajectory is smooth and closed-form; the attitude and thrust are the ones that make
m a = f R e3 - m g e3 + F_res hold exactly, so every derived quantity has a known answer.
"""

import numpy as np
import pytest

from cnmhe.dynamics import GRAVITY
from cnmhe.io import FlightLog, LogMeta

MASS = 0.029
INERTIA = np.array([16.57e-6, 16.66e-6, 29.26e-6])
W = 2 * np.pi * 0.25  # rad/s, trajectory frequency


def position(t):
    return np.stack([0.5 * np.sin(W * t), 0.3 * np.sin(2 * W * t),
                     1.0 + 0.2 * np.sin(W * t + 0.5)], -1)


def velocity(t):
    return np.stack([0.5 * W * np.cos(W * t), 0.6 * W * np.cos(2 * W * t),
                     0.2 * W * np.cos(W * t + 0.5)], -1)


def acceleration(t):
    return np.stack([-0.5 * W**2 * np.sin(W * t), -1.2 * W**2 * np.sin(2 * W * t),
                     -0.2 * W**2 * np.sin(W * t + 0.5)], -1)


def residual_force(t):
    """The known disturbance, N, world frame."""
    return np.stack([0.01 + 0.005 * np.sin(0.7 * t), -0.004 * np.cos(0.5 * t),
                     0.003 * np.sin(0.9 * t)], -1)


def thrust_vector(t):
    return MASS * (acceleration(t) + GRAVITY * np.array([0.0, 0.0, 1.0])) - residual_force(t)


def rotation(t):
    """R_wb with R e3 along the thrust vector and a slowly varying yaw (Lee's construction)."""
    fv = thrust_vector(t)
    b3 = fv / np.linalg.norm(fv, axis=-1, keepdims=True)
    yaw = 0.4 * np.sin(0.3 * t)
    b1c = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
    b2 = np.cross(b3, b1c)
    b2 /= np.linalg.norm(b2, axis=-1, keepdims=True)
    b1 = np.cross(b2, b3)
    return np.stack([b1, b2, b3], -1)


def body_rate(t, h=1e-5):
    """omega_b = vee(R^T dR/dt), dR/dt by a central difference of the closed form."""
    R = rotation(t)
    S = np.swapaxes(R, -1, -2) @ (rotation(t + h) - rotation(t - h)) / (2 * h)
    return 0.5 * np.stack([S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0],
                           S[..., 1, 0] - S[..., 0, 1]], -1)


def rot_to_quat_np(R):
    from cnmhe.io._frames import rot_to_quat
    return rot_to_quat(R)


def synthetic_columns(t):
    """Every schema quantity at times t (dict of arrays, our frames, SI)."""
    R = rotation(t)
    fv = thrust_vector(t)
    return {
        "t": t, "p_w": position(t), "v_w": velocity(t), "R_wb": R, "q_wb": rot_to_quat_np(R),
        "omega_b": body_rate(t), "thrust": np.linalg.norm(fv, axis=-1),
        "F_res_w": residual_force(t),
        # m R acc_b = f R e3 + F_res = m (a + g e3): the total non-gravitational force.
        "acc_b": np.einsum("tji,tj->ti", R, acceleration(t) + GRAVITY * np.array([0, 0, 1.0])),
        "M_b": 1e-5 * np.stack([np.sin(t), np.cos(t), 0.1 * np.sin(2 * t)], -1),
    }


def meta(**kw):
    return LogMeta(mass=MASS, inertia=INERTIA, context=kw.pop("context", "left_crosswind_low"),
                   context_value=kw.pop("context_value", (1.5,)), vehicle="crazyflie21",
                   source="synthetic", **kw)


def synthetic_log(n=300, rate=100.0, with_residual=True, with_acc=True, t=None) -> FlightLog:
    t = np.arange(n) / rate if t is None else t
    c = synthetic_columns(t)
    return FlightLog(t=t, p_w=c["p_w"], v_w=c["v_w"], q_wb=c["q_wb"], omega_b=c["omega_b"],
                     meta=meta(), thrust=c["thrust"], M_b=c["M_b"],
                     F_res_w=c["F_res_w"] if with_residual else None,
                     acc_b=c["acc_b"] if with_acc else None,
                     context=np.array(["left_crosswind_low"] * len(t), object),
                     context_value=np.full(len(t), 1.5))


@pytest.fixture(scope="module")
def log():
    return synthetic_log()


def test_synthetic_flight_is_consistent(log):
    # The rotation is orthonormal, the quaternion reproduces it, and the thrust balances
    # m a = f R e3 - m g e3 + F_res exactly.
    c = synthetic_columns(log.t)
    R = log.R_wb()
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(np.eye(3), R.shape),
                               atol=1e-13)
    np.testing.assert_allclose(R, c["R_wb"], atol=1e-13)
    lhs = MASS * acceleration(log.t)
    rhs = (log.thrust[:, None] * R[:, :, 2] - MASS * GRAVITY * np.array([0, 0, 1.0])
           + log.F_res_w)
    np.testing.assert_allclose(lhs, rhs, atol=1e-14)
    # Hover-like thrust: within 10 % of m g.
    assert np.all(np.abs(log.thrust / (MASS * GRAVITY) - 1) < 0.1)


def test_body_rate_matches_attitude_kinematics(log):
    # dq/dt = 0.5 q * (0, omega): integrate one step and compare with the next attitude.
    from cnmhe.io._frames import quat_mul
    dt = 1e-4
    t = log.t[::30]
    q0 = rot_to_quat_np(rotation(t))
    q1 = rot_to_quat_np(rotation(t + dt))
    w = body_rate(t + dt / 2)
    dq = np.concatenate([np.ones((len(t), 1)), 0.5 * dt * w], -1)
    dq /= np.linalg.norm(dq, axis=-1, keepdims=True)
    np.testing.assert_allclose(quat_mul(q0, dq), q1, atol=1e-10)


def test_reference_force_measured_imu_and_velocity(log):
    assert log.reference_force_source == "measured"
    np.testing.assert_array_equal(log.reference_force(), log.F_res_w)
    # From the IMU: m R acc - f R e3 equals the known residual to rounding.
    imu = log.replace(F_res_w=None)
    assert imu.reference_force_source == "imu"
    np.testing.assert_allclose(imu.reference_force(), residual_force(log.t), atol=1e-15)
    # From differentiated velocity: close (smoothing and the ends cost accuracy), noisier.
    vel = imu.replace(acc_b=None)
    assert vel.reference_force_source == "velocity"
    F = vel.reference_force(smooth_s=0.05)
    err = np.abs(F - residual_force(log.t))[5:-5]
    assert err.max() < 2e-4  # N; the residual itself is about 1e-2 N
    assert vel.reference_force("imu") is None
    with pytest.raises(ValueError, match="method = 'kalman'"):
        log.reference_force("kalman")


def test_numpy_rotation_helpers_agree_with_dynamics():
    # The io layer's NumPy twins must match cnmhe.dynamics' JAX definitions, on every branch
    # of rot_to_quat (w, x, y or z largest: near-identity and near half turns about each axis).
    import jax.numpy as jnp

    from cnmhe import dynamics
    from cnmhe.io._frames import quat_mul, quat_to_rot, rot_to_quat
    rng = np.random.default_rng(1)
    q = rng.normal(size=(64, 4))
    q[:4] = np.eye(4) + 1e-3  # one dominant component each
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    R = quat_to_rot(q)
    np.testing.assert_allclose(R, dynamics.quat_to_rot(jnp.asarray(q)), atol=1e-15)
    np.testing.assert_allclose(rot_to_quat(R), dynamics.rot_to_quat(jnp.asarray(R)), atol=1e-14)
    np.testing.assert_allclose(np.abs(np.sum(rot_to_quat(R) * q, -1)), 1.0, atol=1e-14)
    np.testing.assert_allclose(quat_mul(q, q[::-1]),
                               dynamics.quat_mul(jnp.asarray(q), jnp.asarray(q[::-1])), atol=1e-15)
