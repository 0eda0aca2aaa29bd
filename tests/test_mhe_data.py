"""A small data generator for the MHE tests: the 12-state model flown by a toy controller.

The estimator must not import the simulator, so its tests make their own data: the MHE's own
disturbance model (RK4, inputs held over each frame) driven by a velocity- and rate-damping
command with sinusoidal excitation, with constant (or random-walk) disturbances and Gaussian
measurement noise. Packets follow the estimator's convention: packet k+1 reports the thrust and
moment applied over frame k -> k+1, and the frame's attitude is the mean of the two packets'
quaternions. Noise-free, the data therefore satisfy the MHE's model exactly.
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import cnmhe  # noqa: F401  (float64)
from cnmhe.dynamics import GRAVITY, crazyflie21, quat_to_rot, rot_to_quat
from cnmhe.estimation._mhe_model import ModelParams, TransitionInputs, step
from cnmhe.estimation._protocol import DownlinkMeas

VEHICLE = crazyflie21()
MODEL = ModelParams.from_vehicle(VEHICLE)
DT = 0.02


class Flight(NamedTuple):
    x: np.ndarray  # (T+1, 12) true states
    meas: DownlinkMeas  # fields stacked along a leading axis T+1


def _attitude(F):
    z = F / jnp.linalg.norm(F)
    x = jnp.cross(jnp.array([0.0, 1.0, 0.0]), z)
    x = x / jnp.linalg.norm(x)
    return rot_to_quat(jnp.stack([x, jnp.cross(z, x), z], 1))


def _mid_rot(q0, q1):
    q1 = jnp.where(jnp.dot(q0, q1) < 0, -q1, q1)
    qm = q0 + q1
    return quat_to_rot(qm / jnp.linalg.norm(qm))


def fly(T: int, d_f, d_t, seed: int = 0, sigma_v: float = 0.02, sigma_omega: float = 0.02,
        excite: float = 1.0, rw_force: float = 0.0, rw_torque: float = 0.0) -> Flight:
    """Fly T frames of DT; returns the true states and the noisy packets (all valid)."""
    m, J = MODEL.mass, MODEL.inertia
    key_w, key_y = jax.random.split(jax.random.PRNGKey(seed))
    x0 = jnp.zeros(12).at[3:6].set(jnp.asarray(d_f, float)).at[9:12].set(jnp.asarray(d_t, float))
    q0 = jnp.array([1.0, 0.0, 0.0, 0.0])
    rw = jax.random.normal(key_w, (T, 6)) * jnp.array([rw_force] * 3 + [rw_torque] * 3)
    rw = rw / np.sqrt(DT)  # a rate held over the frame: the random-walk density / sqrt(dt)

    def body(carry, inp):
        x, q = carry
        t, wk = inp
        exc = excite * jnp.array([jnp.sin(2 * t), jnp.cos(3 * t), 0.3 * jnp.sin(t)])
        F = m * (GRAVITY * jnp.array([0.0, 0.0, 1.0]) - 2.0 * x[0:3] + exc) - x[3:6]
        q1 = _attitude(F)
        f = jnp.linalg.norm(F)
        exc_w = 5.0 * excite * jnp.array([jnp.sin(3 * t), jnp.cos(2 * t), jnp.sin(1.3 * t)])
        M = J * (-5.0 * x[6:9] + exc_w)
        u = TransitionInputs(f, M, _mid_rot(q, q1), jnp.asarray(1.0))
        x1 = step(MODEL, x, u, wk, DT)
        return (x1, q1), (x1, q1, f, M)

    ts = jnp.arange(T) * DT
    _, (xs, qs, fs, Ms) = jax.lax.scan(body, (x0, q0), (ts, rw))
    xs = jnp.concatenate([x0[None], xs])
    qs = jnp.concatenate([q0[None], qs])
    fs = jnp.concatenate([jnp.full(1, m * GRAVITY), fs])
    Ms = jnp.concatenate([jnp.zeros((1, 3)), Ms])
    noise = jax.random.normal(key_y, (T + 1, 6)) * jnp.array([sigma_v] * 3 + [sigma_omega] * 3)
    meas = DownlinkMeas(xs[:, 0:3] + noise[:, :3], xs[:, 6:9] + noise[:, 3:], qs, fs, Ms,
                        jnp.ones(T + 1, bool))
    return Flight(np.asarray(xs), meas)


def packet(flight: Flight, k: int) -> DownlinkMeas:
    return jax.tree.map(lambda a: a[k], flight.meas)


def test_noise_free_flight_satisfies_the_model():
    """Reconstructing each transition from the packets reproduces the true next state."""
    fl = fly(20, [0.01, -0.02, 0.005], [1e-5, 0.0, -1e-5], sigma_v=0.0, sigma_omega=0.0)
    for k in range(20):
        u = TransitionInputs(fl.meas.f[k + 1], fl.meas.M_b[k + 1],
                             _mid_rot(fl.meas.q_wb[k], fl.meas.q_wb[k + 1]), jnp.asarray(1.0))
        x1 = step(MODEL, jnp.asarray(fl.x[k]), u, jnp.zeros(6), DT)
        np.testing.assert_allclose(x1, fl.x[k + 1], atol=1e-13)
    # The measured channels are the true v and omega when noise-free; the disturbances ride along.
    np.testing.assert_allclose(fl.meas.v_w, fl.x[:, 0:3], atol=0)
    np.testing.assert_allclose(fl.x[:, 3:6], np.tile([0.01, -0.02, 0.005], (21, 1)), atol=1e-15)
    assert np.max(np.abs(fl.x[:, 6:9])) > 0.1  # the excitation really moves the body rates
