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
instead of 12-state matrices: exact, and much cheaper. The rotational block's step and its
derivatives are in `_mhe_rot.py`.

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


def split_state(a: Array, axis: int = -1) -> tuple[Array, Array]:
    """A state axis (12) -> (translational (3, ..., 2, ...), rotational (..., 6, ...)).

    The chains' axis comes first; inside a chain the order is (v_i, d_f,i). A reshape, not a
    gather of TRANS's indices.
    """
    axis = axis % a.ndim
    t = jax.lax.slice_in_dim(a, 0, 6, axis=axis)  # [v_x v_y v_z | d_f,x d_f,y d_f,z]
    t = t.reshape(t.shape[:axis] + (2, 3) + t.shape[axis + 1:])
    t = jnp.moveaxis(jnp.swapaxes(t, axis, axis + 1), axis, 0)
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

