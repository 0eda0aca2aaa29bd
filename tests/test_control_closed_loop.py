"""Closed-loop checks of the Lee controller and the mixer on a minimal rigid-body integrator.

The integrator below is written here on purpose (no cnmhe.sim): rigid body with direct rotor
thrusts (no motor lag, no drag, no wind), RK4 at 500 Hz with the inputs held over a step, and an
optional constant external force. Every scenario has the same length, so one compilation serves
all tests.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.control import LeeGains, Setpoint, lee_control, mix
from cnmhe.dynamics import (
    GRAVITY,
    RotorGeometry,
    crazyflie21,
    quat_exp,
    quat_mul,
    quat_normalize,
    quat_to_rot,
    so3_log,
)
from cnmhe.estimation._nav import NavState

DT = 0.002  # s, 500 Hz
N = 5000  # 10 s
E3 = jnp.array([0.0, 0.0, 1.0])


def _rates(params, x, f, M, F_ext):
    p, v, q, W = x
    R = quat_to_rot(q)
    dv = f / params.mass * (R @ E3) - GRAVITY * E3 + F_ext / params.mass
    dq = 0.5 * quat_mul(q, jnp.concatenate([jnp.zeros(1), W]))
    dW = (M - jnp.cross(W, params.inertia * W)) / params.inertia
    return (v, dv, dq, dW)


def _rk4(params, x, f, M, F_ext):
    add = lambda x, k, h: tuple(a + h * b for a, b in zip(x, k, strict=True))
    k1 = _rates(params, x, f, M, F_ext)
    k2 = _rates(params, add(x, k1, DT / 2), f, M, F_ext)
    k3 = _rates(params, add(x, k2, DT / 2), f, M, F_ext)
    k4 = _rates(params, add(x, k3, DT), f, M, F_ext)
    x = tuple(a + DT / 6 * (b1 + 2 * b2 + 2 * b3 + b4)
              for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4, strict=True))
    return (x[0], x[1], quat_normalize(x[2]), x[3])


@pytest.fixture(scope="module")
def loop():
    params = crazyflie21()
    geom = RotorGeometry.from_params(params)
    gains = LeeGains.from_params(params)

    @jax.jit
    def simulate(x0, sps, F_ext, F_fed):
        def step(x, sp):
            f, M = lee_control(params, gains, NavState(*x), sp, F_fed, jnp.zeros(3))
            T = mix(geom, params, f, M)
            u = geom.allocation @ T
            x = _rk4(params, x, u[0], u[1:], F_ext)
            return x, (x[0], x[2], T)
        return jax.lax.scan(step, x0, sps)[1]

    return params, gains, simulate


def _hover_sps(p, yaw=0.0):
    z = np.zeros((N, 3))
    return Setpoint(np.tile(p, (N, 1)), z, z, z, np.full(N, yaw), np.zeros(N))


def _figure8(t):
    """p = c + (A sin wt, B sin 2wt, 0), yaw = Y sin wt, and their derivatives (NumPy)."""
    A, B, Y, w = 1.0, 0.5, 0.3, 2 * np.pi / 8.0
    c = np.array([0.0, 0.0, 1.0])
    s1, c1, s2, c2 = np.sin(w * t), np.cos(w * t), np.sin(2 * w * t), np.cos(2 * w * t)
    z = np.zeros_like(t)
    p = c + np.stack([A * s1, B * s2, z], -1)
    v = np.stack([A * w * c1, 2 * B * w * c2, z], -1)
    a = np.stack([-A * w**2 * s1, -4 * B * w**2 * s2, z], -1)
    j = np.stack([-A * w**3 * c1, -8 * B * w**3 * c2, z], -1)
    return Setpoint(p, v, a, j, Y * s1, Y * w * c1)


def _state(p, v, q=(1.0, 0.0, 0.0, 0.0)):
    return (jnp.asarray(p, float), jnp.asarray(v, float), jnp.asarray(q, float), jnp.zeros(3))


@pytest.mark.slow
def test_hover_recovers_from_tilt_and_velocity(loop):
    params, _, simulate = loop
    target = np.array([0.0, 0.0, 1.0])
    tilt = quat_exp(jnp.deg2rad(20.0) * jnp.array([1.0, 1.0, 0.0]) / np.sqrt(2))
    x0 = _state(target, [0.5, -0.3, 0.2], tilt)
    p, q, T = simulate(x0, _hover_sps(target), jnp.zeros(3), jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(p)))
    # the first steps saturate nothing irrecoverable, and the end is a still, level hover
    assert np.all(np.asarray(T) >= params.thrust_min) and np.all(np.asarray(T) <= params.thrust_max)
    assert np.max(np.abs(np.asarray(p[-500:]) - target)) < 1e-3
    tilt_end = np.asarray(jax.vmap(lambda q: so3_log(quat_to_rot(q)))(q[-500:]))
    assert np.max(np.linalg.norm(tilt_end, axis=-1)) < 1e-3
    np.testing.assert_allclose(np.asarray(T[-1]), params.hover_thrust / 4, rtol=1e-3)


def test_yaw_setpoint_is_reached(loop):
    _, _, simulate = loop
    target = np.array([0.0, 0.0, 1.0])
    _, q, _ = simulate(_state(target, [0, 0, 0]), _hover_sps(target, yaw=1.0), jnp.zeros(3),
                       jnp.zeros(3))
    R = np.asarray(quat_to_rot(q[-1]))
    assert np.arctan2(R[1, 0], R[0, 0]) == pytest.approx(1.0, abs=1e-3)


def test_figure8_is_tracked_within_2cm(loop):
    _, _, simulate = loop
    t = DT * np.arange(1, N + 1)  # the state after step k is compared with the reference at t_k
    sps = _figure8(t - DT)
    ref = _figure8(t)
    x0 = _state(sps.p[0], sps.v[0])
    p, _, _ = simulate(x0, sps, jnp.zeros(3), jnp.zeros(3))
    err = np.linalg.norm(np.asarray(p) - ref.p, axis=-1)
    rmse = np.sqrt(np.mean(err[t > 3.0] ** 2))
    print(f"figure-8 RMSE after 3 s: {rmse * 1000:.2f} mm, max {err[t > 3.0].max() * 1000:.2f} mm")
    assert rmse < 0.02


def test_constant_force_rejected_only_when_fed(loop):
    params, gains, simulate = loop
    target = np.array([0.0, 0.0, 1.0])
    F_ext = jnp.array([0.02, -0.015, 0.01])  # N, 5-7 % of the weight per axis
    x0 = _state(target, [0, 0, 0])
    p_fed, _, _ = simulate(x0, _hover_sps(target), F_ext, F_ext)
    p_unfed, _, _ = simulate(x0, _hover_sps(target), F_ext, jnp.zeros(3))
    assert np.max(np.abs(np.asarray(p_fed[-500:]) - target)) < 1e-6
    # without the estimate, the equilibrium of F_des + F_ext = m g e3 is e_x = F_ext / k_x
    offset = np.asarray(p_unfed[-1]) - target
    np.testing.assert_allclose(offset, np.asarray(F_ext / gains.k_x), rtol=1e-3)
    assert np.linalg.norm(offset) > 0.05  # the offset is real (about 0.1 m)
