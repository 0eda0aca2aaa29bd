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

The model is block diagonal: the translational block (v_w, d_f; noise w_f) and the rotational
block (omega_b, d_t; noise w_t) do not interact, because thrust, moment and attitude are known
inputs. Every cross block of df/dx, df/dw and d2f is exactly zero, so the solver and the gradient
run their recursions on two decoupled 6-state blocks at once (`as_blocks`), which is exact and
eight times cheaper than the 12-state matrices. The translational block is linear with constant
Jacobians; only the rotational one needs autodiff.

A transition also carries an `active` weight a in {0, 1}: x_next = x + a (rk4(x) - x). An inactive
transition is the identity; it pads the window before it has filled (see `_mhe.py`).
"""

from typing import NamedTuple

import jax
import jax.numpy as jnp

from cnmhe._types import Array, Float
from cnmhe.dynamics import GRAVITY, VehicleParams

NX, NW, NY = 12, 6, 6
NB, BX, BW = 2, 6, 3  # blocks, states and noises per block: [v, d_f | omega, d_t]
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


def _rot_step(params: ModelParams, z: Float[Array, "6"], u: TransitionInputs,
              wt: Float[Array, "3"], dt: float) -> Float[Array, "6"]:
    """The rotational block of `step`: z = (omega_b, d_t), noise w_t."""
    x = jnp.zeros(NX, z.dtype).at[6:].set(z)
    w = jnp.zeros(NW, z.dtype).at[3:].set(wt)
    return step(params, x, u, w, dt)[6:]


def block_jacobians(params: ModelParams, x: Float[Array, "12"], u: TransitionInputs,
                    w: Float[Array, "6"], dt: float
                    ) -> tuple[Float[Array, "2 6 6"], Float[Array, "2 6 3"]]:
    """The diagonal blocks of F and G: translational in closed form, rotational by autodiff.

    RK4 is exact on the translational block (v' is affine in d_f, d_f' = w_f):
    v+ = v + dt (f R e3 / m - g e3 + d_f / m) + dt^2 / (2 m) w_f,  d_f+ = d_f + dt w_f.
    """
    a = u.active
    eye3 = jnp.eye(3, dtype=x.dtype)
    zero3 = jnp.zeros((3, 3), x.dtype)
    F_t = jnp.block([[eye3, (a * dt / params.mass) * eye3], [zero3, eye3]])
    G_t = jnp.concatenate([(a * dt * dt / (2 * params.mass)) * eye3, (a * dt) * eye3])
    F_r, G_r = jax.jacfwd(_rot_step, argnums=(1, 3))(params, x[6:], u, w[3:], dt)
    return jnp.stack([F_t, F_r]), jnp.stack([G_t, G_r])


def block_costate_hessian(params: ModelParams, x: Float[Array, "12"], u: TransitionInputs,
                          w: Float[Array, "6"], lam: Float[Array, "12"], dt: float
                          ) -> Float[Array, "2 9 9"]:
    """d2(lam^T f)/dz2 per block, z = (block states, block noises); zero for the linear block."""
    def lam_f(z):
        return lam[6:] @ _rot_step(params, z[:BX], u, z[BX:], dt)

    h_r = jax.hessian(lam_f)(jnp.concatenate([x[6:], w[3:]]))
    return jnp.stack([jnp.zeros_like(h_r), h_r])


def as_blocks(a: Array, axis: int = -1) -> Array:
    """Split a state (12) or noise (6) axis into the two blocks; the block axis comes first."""
    axis = axis % a.ndim
    a = a.reshape(a.shape[:axis] + (NB, a.shape[axis] // NB) + a.shape[axis + 1:])
    return jnp.moveaxis(a, axis, 0)


def from_blocks(a: Array, axis: int = -1) -> Array:
    """Inverse of `as_blocks`: merge the leading block axis back into `axis` (of the result)."""
    axis = axis % (a.ndim - 1)
    a = jnp.moveaxis(a, 0, axis)
    return a.reshape(a.shape[:axis] + (-1,) + a.shape[axis + 2:])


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

