"""The 12-state disturbance model of the MHE (notes: NeuroMHE's supervised quadrotor case).

State x (12,) = [v_w (3, m/s), d_f (3, world, N), omega_b (3, rad/s), d_t (3, body, N m)].
Process noise w (6,) = [rate of d_f (N/s), rate of d_t (N m/s)]: random walks.
Known inputs of one transition: f (collective thrust, N), M_b (3, N m), R_wb (3, 3).

    v'     = -g e3 + (f R e3 + d_f) / m
    d_f'   = w_f
    omega' = J^-1 (M + d_t - omega x J omega)
    d_t'   = w_t

One RK4 step per sample with inputs and noise held over the step (Eq. 2). The measurement is
linear, y = H x = [v_w, omega_b]. Only omega x J omega is nonlinear, so the translational half is
exactly linear and the Gauss-Newton solver converges in a few iterations.

The model decouples exactly, because thrust, moment and attitude are known inputs: three
translational chains (v_i, d_f,i; noise w_f,i), one per world axis, each linear with the same
constant Jacobians, and one rotational block (omega_b, d_t; noise w_t), the only nonlinear part.
Every cross term of df/dx, df/dw and d2f between them is zero, and the weights are diagonal, so
the solver and the gradient run their recursions on 2-state and 6-state blocks (`split_state`)
instead of 12-state matrices: exact, and much cheaper.

A transition also carries an `active` weight a in {0, 1}: x_next = x + a (rk4(x) - x). An inactive
transition is the identity; it pads the window before it has filled (see `_mhe.py`).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.dynamics import GRAVITY, VehicleParams

NX, NW, NY = 12, 6, 6
TRANS = ((0, 3), (1, 4), (2, 5))  # (v_i, d_f,i) of each translational chain
IV, IDF, IW, IDT = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)
# Indices of the measured states (v, omega) inside x: H selects them.
MEASURED = (0, 1, 2, 6, 7, 8)
STATE_NAMES = ("v_x", "v_y", "v_z", "df_x", "df_y", "df_z",
               "omega_x", "omega_y", "omega_z", "dt_x", "dt_y", "dt_z")


class ModelParams(NamedTuple):
    """What the model needs from the vehicle: mass (kg, a Python float) and inertia (3,) kg m^2."""

    mass: float
    inertia: Float[Array, "3"]

    @classmethod
    def from_vehicle(cls, vehicle: VehicleParams) -> "ModelParams":
        return cls(float(vehicle.mass), jnp.asarray(vehicle.inertia))


class TransitionInputs(NamedTuple):
    """Known inputs of the transitions of a window (leading axis: transitions, or none).

    Attributes:
        f: (...,) collective thrust, N.
        M_b: (..., 3) body moment, N m.
        R_wb: (..., 3, 3) attitude, body to world.
        active: (...,) 1.0 for a real transition, 0.0 for identity padding.
    """

    f: Float[Array, "..."]
    M_b: Float[Array, "... 3"]
    R_wb: Float[Array, "... 3 3"]
    active: Float[Array, "..."]


def measurement_matrix() -> Float[Array, "6 12"]:
    """H (6, 12): y = H x picks v_w and omega_b."""
    return jnp.zeros((NY, NX)).at[jnp.arange(NY), jnp.array(MEASURED)].set(1.0)


def measure(x: Float[Array, "... 12"]) -> Float[Array, "... 6"]:
    """y = H x = [v_w, omega_b]."""
    return jnp.concatenate([x[..., IV], x[..., IW]], -1)


def continuous_dynamics(params: ModelParams, x: Float[Array, "12"], u: TransitionInputs,
                        w: Float[Array, "6"]) -> Float[Array, "12"]:
    """dx/dt of the disturbance model (SI units)."""
    J = params.inertia
    v_dot = (u.f * u.R_wb[:, 2] + x[IDF]) / params.mass - jnp.array([0.0, 0.0, GRAVITY])
    om = x[IW]
    om_dot = (u.M_b + x[IDT] - jnp.cross(om, J * om)) / J
    return jnp.concatenate([v_dot, w[:3], om_dot, w[3:]])


def step(params: ModelParams, x: Float[Array, "12"], u: TransitionInputs, w: Float[Array, "6"],
         dt: float) -> Float[Array, "12"]:
    """x_{k+1} = f(x_k, u_k, w_k): one RK4 step of length dt (s), u and w held (Eq. 2)."""
    k1 = continuous_dynamics(params, x, u, w)
    k2 = continuous_dynamics(params, x + 0.5 * dt * k1, u, w)
    k3 = continuous_dynamics(params, x + 0.5 * dt * k2, u, w)
    k4 = continuous_dynamics(params, x + dt * k3, u, w)
    x_rk4 = x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return x + u.active * (x_rk4 - x)


def _gyro_coeffs(params: ModelParams):
    """k with (omega x J omega) / J = -k * (omega_y omega_z, omega_z omega_x, omega_x omega_y).

    J is diagonal (principal axes), so the gyroscopic term has these three products only.
    """
    J1, J2, J3 = params.inertia[0], params.inertia[1], params.inertia[2]
    return jnp.stack([(J2 - J3) / J1, (J3 - J1) / J2, (J1 - J2) / J3])


def rot_step(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
             wt: Float[Array, "3"], dt: float) -> Float[Array, "6"]:
    """The rotational block of `step`: z = (omega_b, d_t), noise w_t (the same RK4).

    omega' = J^-1 (M + d_t) + k * (omega_y omega_z, omega_z omega_x, omega_x omega_y), the
    diagonal-inertia form of J^-1 (M + d_t - omega x J omega).
    """
    Jinv = 1.0 / params.inertia
    k = _gyro_coeffs(params)
    m_acc = u.M_b * Jinv

    def om_dot(o, t):
        return m_acc + t * Jinv + k * jnp.stack([o[1] * o[2], o[2] * o[0], o[0] * o[1]])

    om, tau = z[:3], z[3:]
    t2 = tau + 0.5 * dt * wt
    g1 = om_dot(om, tau)
    g2 = om_dot(om + 0.5 * dt * g1, t2)
    g3 = om_dot(om + 0.5 * dt * g2, t2)
    g4 = om_dot(om + dt * g3, tau + dt * wt)
    d_om = (dt / 6.0) * (g1 + 2.0 * g2 + 2.0 * g3 + g4)
    return z + u.active * jnp.concatenate([d_om, dt * wt])


def trans_jacobians(params: ModelParams, active: Float[Array, ""], dt: float
                    ) -> tuple[Float[Array, "2 2"], Float[Array, "2 1"]]:
    """F (2, 2), G (2, 1) of every translational chain (v_i, d_f,i), in closed form.

    RK4 is exact here (v' is affine in d_f, d_f' = w_f):
    v+ = v + dt (f R e3 / m - g e3 + d_f / m) + dt^2 / (2 m) w_f,  d_f+ = d_f + dt w_f.
    """
    h = active * dt
    F = jnp.stack([jnp.stack([1.0 + 0 * h, h / params.mass]), jnp.stack([0 * h, 1.0 + 0 * h])])
    G = jnp.stack([h * dt / (2.0 * params.mass), h])[:, None]
    return F, G


def rot_jacobians(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
                  wt: Float[Array, "3"], dt: float
                  ) -> tuple[Float[Array, "6 6"], Float[Array, "6 3"]]:
    """F (6, 6), G (6, 3) of the rotational block: the RK4 stages differentiated by hand.

    The tangents of each stage with respect to zeta = (omega, d_t, w_t) follow the stage
    itself: d(omega')= J^-1 d(d_t) + k * (omega_z d(omega_y) + omega_y d(omega_z), ...), and
    the d_t stages are d_t + c dt w_t. The same numbers as jax.jacfwd of `rot_step` (a test
    checks), several times cheaper batched.
    """
    Jinv = 1.0 / params.inertia
    k = _gyro_coeffs(params)
    m_acc = u.M_b * Jinv
    eye3 = jnp.eye(3, dtype=z.dtype)
    zero3 = jnp.zeros((3, 3), z.dtype)

    def om_dot(o, t):
        return m_acc + t * Jinv + k * jnp.stack([o[1] * o[2], o[2] * o[0], o[0] * o[1]])

    def tangent(o, Do, Dt):
        # d(omega') for tangent rows Do, Dt of shape (3, 9).
        prod = jnp.stack([o[2] * Do[1] + o[1] * Do[2], o[0] * Do[2] + o[2] * Do[0],
                          o[1] * Do[0] + o[0] * Do[1]])
        return Dt * Jinv[:, None] + k[:, None] * prod

    om, tau = z[:3], z[3:]
    t2 = tau + 0.5 * dt * wt
    Do1 = jnp.concatenate([eye3, zero3, zero3], 1)
    Dt1 = jnp.concatenate([zero3, eye3, zero3], 1)
    Dt2 = jnp.concatenate([zero3, eye3, 0.5 * dt * eye3], 1)
    Dt4 = jnp.concatenate([zero3, eye3, dt * eye3], 1)
    g1, G1 = om_dot(om, tau), tangent(om, Do1, Dt1)
    o2, Do2 = om + 0.5 * dt * g1, Do1 + 0.5 * dt * G1
    g2, G2 = om_dot(o2, t2), tangent(o2, Do2, Dt2)
    o3, Do3 = om + 0.5 * dt * g2, Do1 + 0.5 * dt * G2
    g3, G3 = om_dot(o3, t2), tangent(o3, Do3, Dt2)
    o4, Do4 = om + dt * g3, Do1 + dt * G3
    G4 = tangent(o4, Do4, Dt4)
    D_om = (dt / 6.0) * (G1 + 2.0 * G2 + 2.0 * G3 + G4)  # d(omega+ - omega)/dzeta
    D = jnp.concatenate([D_om, Dt4 - Dt1], 0) * u.active  # rows of d(z+ - z)/dzeta
    return jnp.eye(6, dtype=z.dtype) + D[:, :6], D[:, 6:]


def rot_costate_hessian(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
                        wt: Float[Array, "3"], lam: Float[Array, "6"], dt: float
                        ) -> Float[Array, "9 9"]:
    """d2(lam^T f_rot)/dzeta2, zeta = (omega_b, d_t, w_t): the only nonzero lambda^T d2f."""
    def lam_f(zeta):
        return lam @ rot_step(params, zeta[:6], u, zeta[6:], dt)

    # Forward over forward: the same numbers as jax.hessian, and it compiles twice as fast.
    return jax.jacfwd(jax.jacfwd(lam_f))(jnp.concatenate([z, wt]))


def split_state(a: Array, axis: int = -1) -> tuple[Array, Array]:
    """A state axis (12) -> (translational (3, ..., 2, ...), rotational (..., 6, ...)).

    The chains' axis comes first; inside a chain the order is (v_i, d_f,i).
    """
    axis = axis % a.ndim
    t = jnp.moveaxis(jnp.take(a, jnp.array(TRANS), axis=axis), axis, 0)
    return t, jax.lax.slice_in_dim(a, 6, 12, axis=axis)


def merge_state(t: Array, r: Array, axis: int = -1) -> Array:
    """Inverse of `split_state`."""
    axis = axis % r.ndim
    t = jnp.moveaxis(t, 0, axis)  # (..., 3, 2, ...): chain i, component (v, d_f)
    t = jnp.swapaxes(t, axis, axis + 1)  # (..., 2, 3, ...) = [v_x v_y v_z | d_f ...]
    t = t.reshape(t.shape[:axis] + (6,) + t.shape[axis + 2:])
    return jnp.concatenate([t, r], axis)


def split_noise(a: Array, axis: int = -1) -> tuple[Array, Array]:
    """A noise axis (6) -> (translational (3, ..., 1, ...), rotational (..., 3, ...))."""
    axis = axis % a.ndim
    t = jnp.moveaxis(jax.lax.slice_in_dim(a, 0, 3, axis=axis), axis, 0)
    return jnp.expand_dims(t, axis + 1), jax.lax.slice_in_dim(a, 3, 6, axis=axis)


def merge_noise(t: Array, r: Array, axis: int = -1) -> Array:
    """Inverse of `split_noise`."""
    axis = axis % r.ndim
    t = jnp.moveaxis(jnp.squeeze(t, axis + 1), 0, axis)
    return jnp.concatenate([t, r], axis)


def step_jacobians(params: ModelParams, x: Float[Array, "12"], u: TransitionInputs,
                   w: Float[Array, "6"], dt: float
                   ) -> tuple[Float[Array, "12 12"], Float[Array, "12 6"]]:
    """Full F = df/dx (12, 12) and G = df/dw (12, 6) by forward-mode autodiff (for checks)."""
    return jax.jacfwd(step, argnums=(1, 3))(params, x, u, w, dt)


def costate_hessian(params: ModelParams, x: Float[Array, "12"], u: TransitionInputs,
                    w: Float[Array, "6"], lam: Float[Array, "12"], dt: float
                    ) -> Float[Array, "18 18"]:
    """Full d2(lam^T f)/dz2 in z = (x, w) (18, 18) by autodiff (for checks)."""
    def lam_f(z):
        return lam @ step(params, z[:NX], u, z[NX:], dt)

    return jax.hessian(lam_f)(jnp.concatenate([x, w]))


def window_rollout(params: ModelParams, x0: Float[Array, "12"], u: TransitionInputs,
                   w: Float[Array, "n 6"], dt: float) -> Float[Array, "n+1 12"]:
    """Propagate x0 through the transitions (u, w stacked along the leading axis)."""
    def body(x, uw):
        xn = step(params, x, uw[0], uw[1], dt)
        return xn, xn

    _, xs = jax.lax.scan(body, x0, (u, w))
    return jnp.concatenate([x0[None], xs], 0)

