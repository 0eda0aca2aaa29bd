"""A small data generator for the MHE tests: the 12-state model flown by a toy controller.

The estimator must not import the simulator, so its tests make their own data: the MHE's own
disturbance model (RK4, inputs held over each frame) driven by a velocity- and rate-damping
command with sinusoidal excitation, with constant (or random-walk) disturbances and Gaussian
measurement noise. Packets follow the estimator's convention: packet k+1 reports the thrust and
moment applied over frame k -> k+1, and the frame's attitude is the mean of the two packets'
quaternions. Noise-free, the data therefore satisfy the MHE's model exactly.
"""

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import cnmhe  # noqa: F401  (float64)
from cnmhe.dynamics import GRAVITY, crazyflie21, quat_to_rot, rot_to_quat
from cnmhe.estimation._mhe import MHEConfig, mhe_init, mhe_step_and_sensitivity
from cnmhe.estimation._mhe_grad import window_sensitivity
from cnmhe.estimation._mhe_model import ModelParams, TransitionInputs, step
from cnmhe.estimation._mhe_solver import lagrangian, solve_window
from cnmhe.estimation._protocol import DownlinkMeas
from cnmhe.estimation._weights import default_theta, weight_schedule

VEHICLE = crazyflie21()
MODEL = ModelParams.from_vehicle(VEHICLE)
DT = 0.02
N = 10
CFG = MHEConfig(horizon=N, dt=DT, vehicle=VEHICLE)  # the default: 3 Gauss-Newton iterations
THETA = jnp.asarray(default_theta(DT))
# Test programs are compiled with LLVM's optimisation off: about half the compile time, and the
# tests run each only a few hundred times.
quick_jit = partial(jax.jit, compiler_options={"xla_backend_optimization_level": 0})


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
    xs, meas = _fly(T, jnp.asarray(d_f, float), jnp.asarray(d_t, float), seed, sigma_v,
                    sigma_omega, excite, rw_force, rw_torque)
    return Flight(np.asarray(xs), meas)


@partial(quick_jit, static_argnums=0)
def _fly(T, d_f, d_t, seed, sigma_v, sigma_omega, excite, rw_force, rw_torque):
    m, J = MODEL.mass, MODEL.inertia
    key_w, key_y = jax.random.split(jax.random.PRNGKey(seed))
    x0 = jnp.zeros(12).at[3:6].set(d_f).at[9:12].set(d_t)
    q0 = jnp.array([1.0, 0.0, 0.0, 0.0])
    rw = jax.random.normal(key_w, (T, 6)) * jnp.array([rw_force] * 3 + [rw_torque] * 3)
    rw = rw / jnp.sqrt(DT)  # a rate held over the frame: the random-walk density / sqrt(dt)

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
    return xs, meas


def packet(flight: Flight, k: int) -> DownlinkMeas:
    return jax.tree.map(lambda a: a[k], flight.meas)


# Compiled once and shared by the test files (the suite runs in one process).
def run_flight(meas: DownlinkMeas, theta):
    """The estimator over a packet sequence with sensitivities: (final state, per-step outputs).

    theta: (25,) for every step, or (T+1, 25) one per step. Per step: x_new (12,), status, kkt,
    good, xhat (N+1, 12), X (N+1, 12, 25), window.
    """
    return _run_flight(meas, jnp.broadcast_to(theta, (meas.f.shape[0], 25)))


@quick_jit
def _run_flight(meas, thetas):
    def body(state, inp):
        state, sol, X = mhe_step_and_sensitivity(CFG, state, *inp)
        return state, (sol.x_new, sol.status, sol.kkt, sol.good, sol.xhat, X, sol.window)

    return jax.lax.scan(body, mhe_init(CFG, take(meas, 0)), (meas, thetas))


@quick_jit
def solve_params(params, window, theta, x_init, w_init):
    """solve_window with the default schedule, tight (8 iterations, enough from a cold start)."""
    weights = weight_schedule(theta, N, CFG.r11, CFG.eps)
    return solve_window(params, DT, window, weights, x_init, w_init, 8)


def solve(window, theta, x_init, w_init):
    return solve_params(MODEL, window, theta, x_init, w_init)


@quick_jit
def sensitivity(window, theta, x, w, lam):
    return window_sensitivity(MODEL, DT, window, theta, x, w, lam, N, CFG.r11, CFG.eps)


@quick_jit
def kkt_reference(win, theta, x, w, lam):
    """The KKT residual vector K(z, theta) of a window by autodiff of `lagrangian` (no solver
    code), with dK/dz and dK/dtheta, z = (x, w, lam) flattened (312 for N = 10).

    K = (dLagr/dx, dLagr/dw, x_{k+1} - f(x_k, u_k, w_k)); xbar moves with theta through X_bar
    (linearly around this theta), as the arrival cost of a window whose prior comes from the
    previous window does.
    """
    nx, nw = x.size, w.size

    def kkt(z, th):
        xs, ws = z[:nx].reshape(x.shape), z[nx:nx + nw].reshape(w.shape)
        ls = z[nx + nw:].reshape(lam.shape)
        wts = weight_schedule(th, N, CFG.r11, CFG.eps)
        wn = win._replace(xbar=win.xbar + win.X_bar @ (th - theta))
        gx, gw = jax.grad(lagrangian, argnums=(4, 5))(MODEL, DT, wn, wts, xs, ws, ls)
        xn = jax.vmap(step, (None, 0, 0, 0, None))(MODEL, xs[:-1], win.u, ws, DT)
        return jnp.concatenate([gx.ravel(), gw.ravel(), (xs[1:] - xn).ravel()])

    z = jnp.concatenate([x.ravel(), w.ravel(), lam.ravel()])
    return kkt(z, theta), jax.jacfwd(kkt, 0)(z, theta), jax.jacfwd(kkt, 1)(z, theta)


def implicit(win, theta, x, w, lam):
    """dx/dtheta (N+1, 12, 25) by implicit differentiation: -(dK/dz)^-1 dK/dtheta (dense)."""
    _, Kz, Kt = kkt_reference(win, theta, x, w, lam)
    return (-np.linalg.solve(np.asarray(Kz), np.asarray(Kt)))[:x.size].reshape(x.shape + (25,))


def windows(flight: Flight, theta=THETA):
    """The estimator's windows over a flight (run_flight's per-step window pytree)."""
    return run_flight(flight.meas, theta)[1][6]


def take(tree, k):
    return jax.tree.map(lambda a: a[k], tree)


def test_noise_free_flight_satisfies_the_model():
    """Reconstructing each transition from the packets reproduces the true next state."""
    fl = fly(40, [0.01, -0.02, 0.005], [1e-5, 0.0, -1e-5], sigma_v=0.0, sigma_omega=0.0)
    step_j = jax.jit(lambda x, u: step(MODEL, x, u, jnp.zeros(6), DT))
    for k in range(0, 40, 7):
        u = TransitionInputs(fl.meas.f[k + 1], fl.meas.M_b[k + 1],
                             _mid_rot(fl.meas.q_wb[k], fl.meas.q_wb[k + 1]), jnp.asarray(1.0))
        np.testing.assert_allclose(step_j(jnp.asarray(fl.x[k]), u), fl.x[k + 1], atol=1e-13)
    # The measured channels are the true v and omega when noise-free; the disturbances ride along.
    np.testing.assert_allclose(fl.meas.v_w, fl.x[:, 0:3], atol=0)
    np.testing.assert_allclose(fl.x[:, 3:6], np.tile([0.01, -0.02, 0.005], (41, 1)), atol=1e-15)
    assert np.max(np.abs(fl.x[:, 6:9])) > 0.1  # the excitation really moves the body rates
