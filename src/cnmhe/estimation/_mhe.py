"""The moving-horizon estimator as an Optax-style pair of pure functions.

`mhe_init(cfg, x0)` builds an `MHEState`; `mhe_step(cfg, state, meas, theta)` pushes one 50 Hz
packet into the window, solves the MHE (warm-started from the shifted previous solution) and
returns the new state and an `MHESolution`; `mhe_sensitivity(cfg, sol, theta)` gives
dxhat/dtheta (N+1, 12, 25) from that solution without solving again.

Conventions:
- Window slots k = 0..N hold packets; slot N is the newest. Transition k -> k+1 uses the thrust
  and moment of packet k+1 (they are means over that frame) and the attitude midway between
  packets k and k+1 (the normalised, sign-aligned mean of the two quaternions).
- A lost packet (valid False) or one with a non-finite field still advances the window: its
  measurement is masked out, its inputs are held from the previous packet (and flagged with
  STATUS_BAD_INPUT if the packet claimed to be valid).
- Before N+1 packets have arrived the window is padded at its old end: padded slots are masked
  and their transitions are the identity, so the arrival cost (centred on the initial guess x0)
  acts on the first real sample and the problem grows from the initial guess, exactly as an MHE
  of the shorter horizon would (the forgetting exponents count from the newest sample).
- Arrival cost: once the window slides, xbar is the previous window's estimate of the new first
  point (its slot 1), and X_bar its derivative, carried by `mhe_carry_sensitivity`.
- Divergence guard (branch-free): a step whose solution is non-finite or not converged, or
  whose packet was unusable although marked valid, returns the last good estimate, sets the
  status bits and counts one failure. A non-finite solution is replaced by the shifted warm
  start; a finite unconverged one is kept as the next warm start (it keeps converging). No NaN
  leaves the estimator.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Bool, Float, Int
from cnmhe.dynamics import GRAVITY, VehicleParams, crazyflie21, quat_to_rot
from cnmhe.estimation._mhe_grad import window_sensitivity
from cnmhe.estimation._mhe_model import NW, NX, ModelParams, TransitionInputs, step
from cnmhe.estimation._mhe_solver import MHEWindow
from cnmhe.estimation._mhe_vjp import solve_mhe
from cnmhe.estimation._protocol import DownlinkMeas
from cnmhe.estimation._scale import theta_scale
from cnmhe.estimation._weights import EPS, N_THETA, R11

STATUS_OK = 0
STATUS_NOT_CONVERGED = 1  # KKT residual above tolerance: estimate held at the last good one
STATUS_NONFINITE = 2  # the solution had NaN/inf: estimate held at the last good one
STATUS_BAD_INPUT = 4  # a valid-marked packet had a non-finite or absurd field: treated as lost

# Beyond these a packet is garbage (an overflow, a unit mix-up), not a flight: it is treated
# like a non-finite one, so that a finite but absurd number cannot wreck the window's solve.
MAX_SPEED = 100.0  # m/s
MAX_RATE = 100.0  # rad/s
# The thrust and moment guards follow the vehicle: thrust <= MAX_THRUST_WEIGHTS m g, moment <=
# MAX_THRUST_WEIGHTS m g arm_length (every rotor at its weight's worth, a hundred times over).
MAX_THRUST_WEIGHTS = 100.0

# `MHEConfig.deployed()`: enough for the estimate (d_f exact, omega within 3e-8 rad/s of the
# optimum), not for the gradient.
WEIGHT_SCALES: tuple[str, ...] = ("vehicle", "none")

DEPLOYED_ITERATIONS = 2
DEPLOYED_TOL = 1e-6


class MHEConfig(eqx.Module):
    """Structure and solver settings of the MHE (all static except the vehicle's arrays).

    Attributes:
        horizon: N; the window has N + 1 samples (paper default 10).
        dt: sample interval, s (50 Hz).
        vehicle: mass and inertia of the model.
        iterations: Gauss-Newton iterations per step (fixed). Warm-started windows contract the
            error by about 1e-4 per iteration: 3 reach the tolerance even at body rates of
            8 rad/s; a cold start needs about 5 (the first steps grow from the initial guess,
            so they are warm too).
        tol: relative KKT tolerance of the converged flag: kkt <= tol (1 + kkt_scale). The
            default (with 3 iterations) is what the gradient needs; an estimator that is only
            deployed or evaluated (no gradient) can use `MHEConfig.deployed()`: iterations=2,
            tol=1e-6, a third more throughput (at body rates of 5 rad/s its omega then differs
            from the exact optimum by 3e-8 rad/s and d_t by 1e-5 of its size; v and d_f are
            exact either way).
        r11: the fixed weight of the v_x measurement.
        eps: floor of every weight inside compiled code.
        weight_scale: "vehicle" (default): theta is stated for the reference vehicle (the
            Crazyflie 2.1) and the disturbance weights are scaled to `vehicle` by
            `_scale.theta_scale` (a Crazyflie: factors 1); "none": theta is used as given.
    """

    horizon: int = eqx.field(static=True, default=10)
    dt: float = eqx.field(static=True, default=0.02)
    vehicle: VehicleParams = eqx.field(default_factory=crazyflie21)
    iterations: int = eqx.field(static=True, default=3)
    tol: float = eqx.field(static=True, default=1e-9)
    r11: float = eqx.field(static=True, default=R11)
    eps: float = eqx.field(static=True, default=EPS)
    weight_scale: str = eqx.field(static=True, default="vehicle")

    @classmethod
    def deployed(cls, **fields) -> "MHEConfig":
        """The setting of an estimator that is run but never differentiated (log replay,
        flight): DEPLOYED_ITERATIONS Gauss-Newton iterations, tolerance DEPLOYED_TOL; the other
        fields as given (defaults otherwise). Not for training: the gradient needs the exact
        optimum (the default setting)."""
        return cls(**{"iterations": DEPLOYED_ITERATIONS, "tol": DEPLOYED_TOL, **fields})

    def __check_init__(self):
        if not isinstance(self.horizon, int | np.integer) or self.horizon < 1:
            raise ValueError(f"MHEConfig.horizon = {self.horizon!r} must be an integer >= 1")
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise ValueError(f"MHEConfig.dt = {self.dt!r} must be a positive number of seconds")
        if not isinstance(self.iterations, int | np.integer) or self.iterations < 1:
            raise ValueError(f"MHEConfig.iterations = {self.iterations!r} must be an integer >= 1")
        if self.weight_scale not in WEIGHT_SCALES:
            raise ValueError(f"MHEConfig.weight_scale = {self.weight_scale!r}; allowed: "
                             f"{WEIGHT_SCALES}")
        for name in ("tol", "r11", "eps"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"MHEConfig.{name} = {value!r} must be a positive number")

    @property
    def model(self) -> ModelParams:
        return ModelParams.from_vehicle(self.vehicle)

    def theta_scale(self) -> Float[Array, "25"]:
        """(25,) factors the MHE applies to theta (ones with weight_scale "none")."""
        if self.weight_scale == "none":
            return jnp.ones(N_THETA)
        return theta_scale(self.vehicle)


class MHEState(NamedTuple):
    """Everything the estimator carries between steps (N = horizon).

    Attributes:
        y: (N+1, 6) measurements [v_w, omega_b] of the window (held where missing).
        mask: (N+1,) 1.0 where the measurement is used.
        f: (N+1,) collective thrust of each packet, N.
        M_b: (N+1, 3) body moment of each packet, N m.
        q_wb: (N+1, 4) attitude of each packet.
        x: (N+1, 12) the previous solution (warm start).
        w: (N, 6) its process noise.
        xbar: (12,) prior of the next window's first point.
        X_bar: (12, 25) d xbar / dtheta.
        step: () number of packets pushed so far.
        last_good: (12,) the newest estimate of the last good solve.
        status: () status bits of the last step (STATUS_*).
        failures: () number of steps whose estimate was not accepted (status != 0).
    """

    y: Float[Array, "n1 6"]
    mask: Float[Array, " n1"]
    f: Float[Array, " n1"]
    M_b: Float[Array, "n1 3"]
    q_wb: Float[Array, "n1 4"]
    x: Float[Array, "n1 12"]
    w: Float[Array, "n 6"]
    xbar: Float[Array, "12"]
    X_bar: Float[Array, "12 25"]
    step: Int[Array, ""]
    last_good: Float[Array, "12"]
    status: Int[Array, ""]
    failures: Int[Array, ""]


class MHESolution(NamedTuple):
    """Result of one `mhe_step`.

    Attributes:
        xhat: (N+1, 12) the solved trajectory (the shifted warm start if it was non-finite).
        w: (N, 6) process noise; lam: (N, 12) costates (sign: `_mhe_solver.py`).
        x_new: (12,) the newest estimate (the last good one if the step was not accepted).
        converged: () KKT residual within tolerance; good: () converged and finite (the
            solution is exact enough for `mhe_sensitivity`).
        kkt: () KKT residual (infinity norm); steps: (iterations,) Gauss-Newton step sizes.
        status: () STATUS_* bits.
        window: the problem that was solved (what `mhe_sensitivity` needs).
    """

    xhat: Float[Array, "n1 12"]
    w: Float[Array, "n 6"]
    lam: Float[Array, "n 12"]
    x_new: Float[Array, "12"]
    converged: Bool[Array, ""]
    good: Bool[Array, ""]
    kkt: Float[Array, ""]
    steps: Float[Array, " it"]
    status: Int[Array, ""]
    window: MHEWindow


def initial_guess(x0=None) -> Float[Array, "12"]:
    """x0 as a (12,) state: None -> zeros; a DownlinkMeas -> its [v_w, 0, omega_b, 0] (zeros
    where not finite; the disturbances start at zero); an array of shape (12,) as it is."""
    if x0 is None:
        return jnp.zeros(NX)
    if isinstance(x0, DownlinkMeas):
        v = jnp.where(jnp.isfinite(x0.v_w), jnp.asarray(x0.v_w, jnp.float64), 0.0)
        om = jnp.where(jnp.isfinite(x0.omega_b), jnp.asarray(x0.omega_b, jnp.float64), 0.0)
        zero = jnp.zeros(3)
        return jnp.concatenate([v, zero, om, zero])
    x0 = jnp.asarray(x0, dtype=jnp.float64)
    if x0.shape != (NX,):
        raise ValueError(f"mhe_init: x0 must be None, a DownlinkMeas or shape (12,), got shape "
                         f"{x0.shape}")
    return x0


def mhe_init(cfg: MHEConfig, x0=None) -> MHEState:
    """Initial state: empty window, prior and warm start at the initial guess (`initial_guess`).

    The arrival cost holds the first real sample near x0 with weight P until the window slides.
    """
    N = cfg.horizon
    x0 = initial_guess(x0)
    hover = cfg.vehicle.hover_thrust
    return MHEState(
        y=jnp.zeros((N + 1, 6)), mask=jnp.zeros(N + 1), f=jnp.full(N + 1, hover),
        M_b=jnp.zeros((N + 1, 3)), q_wb=jnp.tile(jnp.array([1.0, 0, 0, 0]), (N + 1, 1)),
        x=jnp.tile(x0, (N + 1, 1)), w=jnp.zeros((N, NW)), xbar=x0,
        X_bar=jnp.zeros((NX, N_THETA)), step=jnp.zeros((), jnp.int32), last_good=x0,
        status=jnp.zeros((), jnp.int32), failures=jnp.zeros((), jnp.int32))


def _sanitise(state: MHEState, meas: DownlinkMeas, weight=jnp.inf, arm=1.0):
    """(y, use_measurement, f, M_b, q_wb, bad) of a packet, held from the last slot if unusable
    (non-finite, or beyond MAX_SPEED / MAX_RATE, a thrust beyond MAX_THRUST_WEIGHTS x `weight`
    = m g, a moment beyond that times `arm` m)."""
    v, om = jnp.asarray(meas.v_w), jnp.asarray(meas.omega_b)
    y_new = jnp.concatenate([v, om])
    q = jnp.asarray(meas.q_wb)
    qn = jnp.linalg.norm(q)
    # comparisons are False for NaN, so these also catch non-finite values
    finite_y = jnp.all(jnp.abs(v) <= MAX_SPEED) & jnp.all(jnp.abs(om) <= MAX_RATE)
    limit = MAX_THRUST_WEIGHTS * weight
    finite_u = (jnp.all(jnp.isfinite(q)) & (jnp.abs(meas.f) <= limit)
                & jnp.all(jnp.abs(jnp.asarray(meas.M_b)) <= limit * arm) & (qn > 0.5))
    valid = jnp.asarray(meas.valid, bool)
    use_y = valid & finite_y
    use_u = valid & finite_u
    y = jnp.where(use_y, y_new, state.y[-1])
    f = jnp.where(use_u, meas.f, state.f[-1])
    M_b = jnp.where(use_u, meas.M_b, state.M_b[-1])
    q = jnp.where(use_u, q / jnp.where(use_u, qn, 1.0), state.q_wb[-1])
    return y, use_y, f, M_b, q, valid & ~(finite_y & finite_u)


def measured_features(state: MHEState, meas: DownlinkMeas) -> Float[Array, "6"]:
    """The WeightNet input of this packet: measured [v_w, omega_b] (held when unusable)."""
    return _sanitise(state, meas)[0]


def _transition_inputs(N: int, f, M_b, q_wb, n_real) -> TransitionInputs:
    q0, q1 = q_wb[:-1], q_wb[1:]
    sign = jnp.where(jnp.sum(q0 * q1, -1, keepdims=True) < 0, -1.0, 1.0)
    qm = q0 + sign * q1
    qm = qm / jnp.linalg.norm(qm, axis=-1, keepdims=True)
    active = (jnp.arange(N) >= N + 1 - n_real).astype(f.dtype)
    return TransitionInputs(f[1:], M_b[1:], quat_to_rot(qm), active)


def _push(cfg: MHEConfig, state: MHEState, meas: DownlinkMeas):
    y, use_y, f, M_b, q, bad = _sanitise(state, meas, cfg.vehicle.mass * GRAVITY,
                                         cfg.vehicle.arm_length)

    def roll(a, new):
        return jnp.concatenate([a[1:], new[None]], 0)

    return state._replace(y=roll(state.y, y), mask=roll(state.mask, use_y.astype(y.dtype)),
                          f=roll(state.f, f), M_b=roll(state.M_b, M_b),
                          q_wb=roll(state.q_wb, q), step=state.step + 1), bad


def mhe_step(cfg: MHEConfig, state: MHEState, meas: DownlinkMeas,
             theta: Float[Array, "25"]) -> tuple[MHEState, MHESolution]:
    """Push one packet, solve the window with weights theta (25,), return (state, solution)."""
    N, params = cfg.horizon, cfg.model
    state, bad = _push(cfg, state, meas)
    n_real = jnp.minimum(state.step, N + 1)
    u = _transition_inputs(N, state.f, state.M_b, state.q_wb, n_real)
    window = MHEWindow(state.y, state.mask, u, state.xbar, state.X_bar)

    # Warm start: the previous solution shifted by one sample, its end propagated noise-free.
    u_last = jax.tree.map(lambda a: a[-1], u)
    x_end = step(params, state.x[-1], u_last, jnp.zeros(NW), cfg.dt)
    x_init = jnp.concatenate([state.x[1:], x_end[None]], 0)
    w_init = jnp.concatenate([state.w[1:], jnp.zeros((1, NW))], 0)

    # Differentiable in theta and the window's data by the KKT recursion (`_mhe_vjp.py`).
    res = solve_mhe(params, cfg.dt, window, theta * cfg.theta_scale(), x_init, w_init,
                    horizon=N, r11=cfg.r11, eps=cfg.eps, iterations=cfg.iterations)
    finite = (jnp.all(jnp.isfinite(res.x)) & jnp.all(jnp.isfinite(res.w))
              & jnp.all(jnp.isfinite(res.lam)) & jnp.isfinite(res.kkt))
    converged = finite & (res.kkt <= cfg.tol * (1.0 + res.kkt_scale))
    good = finite & converged
    # A finite but unconverged iterate is still the best warm start (it keeps converging over
    # the next steps); only a non-finite one falls back to the shifted previous solution.
    x = jnp.where(finite, res.x, x_init)
    w = jnp.where(finite, res.w, w_init)
    lam = jnp.where(finite, res.lam, 0.0)
    accept = good & ~bad
    x_new = jnp.where(accept, x[-1], state.last_good)
    status = (jnp.where(bad, STATUS_BAD_INPUT, 0) | jnp.where(finite, 0, STATUS_NONFINITE)
              | jnp.where(finite & ~converged, STATUS_NOT_CONVERGED, 0)).astype(jnp.int32)

    # The next push drops slot 0 once the window is full: its prior is then our slot 1.
    slide = state.step >= N + 1
    state = state._replace(
        x=x, w=w, xbar=jnp.where(slide, x[1], state.xbar),
        X_bar=jnp.where(slide, 0.0, state.X_bar), last_good=x_new, status=status,
        failures=state.failures + (~accept).astype(jnp.int32))
    sol = MHESolution(x, w, lam, x_new, converged, good, jnp.where(finite, res.kkt, jnp.inf),
                      res.steps, status, window)
    return state, sol


def mhe_sensitivity(cfg: MHEConfig, sol: MHESolution,
                    theta: Float[Array, "25"]) -> Float[Array, "n1 12 25"]:
    """dxhat_k/dtheta (N+1, 12, 25) of a solution by the auxiliary MHE; zeros if it was rejected."""
    scale = cfg.theta_scale()
    X = window_sensitivity(cfg.model, cfg.dt, sol.window, theta * scale, sol.xhat, sol.w,
                           sol.lam, cfg.horizon, cfg.r11, cfg.eps) * scale  # chain rule
    # A window whose solve was rejected, or whose reduced Hessian is not positive definite (the
    # Cholesky factors then hold NaN), contributes no gradient rather than a wrong or NaN one.
    return jnp.where(sol.good & jnp.all(jnp.isfinite(X)), X, 0.0)


def mhe_carry_sensitivity(cfg: MHEConfig, state: MHEState,
                          X: Float[Array, "n1 12 25"]) -> MHEState:
    """Store d xbar/dtheta for the next window (X from the step that produced `state`)."""
    slide = state.step >= cfg.horizon + 1
    return state._replace(X_bar=jnp.where(slide, X[1], state.X_bar))


def mhe_step_and_sensitivity(cfg: MHEConfig, state: MHEState, meas: DownlinkMeas,
                             theta: Float[Array, "25"]):
    """mhe_step, mhe_sensitivity and mhe_carry_sensitivity in one: (state, solution, X)."""
    state, sol = mhe_step(cfg, state, meas, theta)
    X = mhe_sensitivity(cfg, sol, theta)
    return mhe_carry_sensitivity(cfg, state, X), sol, X
