"""The simulated quadrotor: a rigid body on SO(3) with first-order motors and rotor aerodynamics.

Model (SI units, world z up, body x forward / y left / z up, quaternions (w, x, y, z) body to
world). Rotor i, hub r_i (body frame), speed Omega_i >= 0, spin s_i (+1 counter-clockwise):

    thrust        T_i = k_thrust Omega_i^2                        along body z
    yaw reaction  M_yaw = -sum_i s_i c_tau T_i e3
    hub airspeed  v_air_i = R^T (v_w - wind_i) + omega_b x r_i    (body frame)
    rotor drag    F_i = K * Omega_i * v_air_i                     (K = drag <= 0, per axis)

    Omega'   = (clip(omega_cmd, omega_min, omega_max) - Omega) / tau_motor
    p'       = v
    m v'     = R (sum_i T_i e3 + sum_i F_i) - m g e3
    q'       = 1/2 q * (0, omega_b)
    J omega' = sum_i r_i x (T_i e3 + F_i) + M_yaw - omega_b x J omega_b

The drag term is Förster's linear rotor-drag model (F = K (sum Omega) v_air for a uniform wind),
applied per hub so that a wind gradient across the airframe also gives a torque. The paper does not
write the plant; these are the equations its disturbance estimate F_dist, tau_dist stands for.

With `params.aero_model == "inflow"` (the Crazyflie default) each rotor's thrust also sees the
inflow at its hub (cnmhe.sim._rotor_aero: blade element + momentum theory, the vortex-ring curve in
descent), T_i = k_thrust Omega_i^2 + dT_i, and each rotor adds a blade-flapping moment
M_flap_i = k_flap Omega_i (v_air_i x e3). The equations above then read

    m v'     = R (sum_i (T_i + dT_i) e3 + sum_i F_i) - m g e3
    J omega' = sum_i r_i x ((T_i + dT_i) e3 + F_i) - sum_i s_i c_tau (T_i + dT_i) e3
               + sum_i M_flap_i - omega_b x J omega_b

with T_i still k_thrust Omega_i^2. "drag" is the model above exactly (bit for bit as before).

Contract with the loop: `PlantOutput.thrusts` are the nominal still-air thrusts k_thrust Omega^2,
and `F_aero_w`, `tau_aero_b` are everything aerodynamic beyond them and their nominal moments:
rotor drag, the inflow thrust change (its force dT_i e3, its moment r_i x dT_i e3 and its yaw
reaction -s_i c_tau dT_i e3) and the flapping moments. All of it vanishes at zero airspeed.

Every function works on one drone; batch with `jax.vmap`. The rotor axis is vectorised (no Python
loops), so one step is a handful of small fused array operations.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.typing import DTypeLike

from cnmhe._types import Array, Float
from cnmhe.dynamics import (
    GRAVITY,
    RotorGeometry,
    VehicleParams,
    quat_mul,
    quat_normalize,
    quat_to_rot,
)
from cnmhe.sim._rotor_aero import N_WARM, InflowStart, flapping_moment, thrust_change

# RK4's stages after the first: (c_i, the stage's weight in the sum k1 + 2 k2 + 2 k3 + k4).
RK4_LATER_STAGES = ((0.5, 2.0), (0.5, 2.0), (1.0, 1.0))


class PlantState(NamedTuple):
    """True state of the simulated vehicle.

    Attributes:
        p_w: (3,) position, world frame, m.
        v_w: (3,) velocity, world frame, m/s.
        q_wb: (4,) attitude quaternion (w, x, y, z), body to world (unit).
        omega_b: (3,) body rate, body frame, rad/s.
        rotor_speed: (4,) rotor speeds Omega_i, rad/s (non-negative), in RotorGeometry order.
    """

    p_w: Float[Array, "3"]
    v_w: Float[Array, "3"]
    q_wb: Float[Array, "4"]
    omega_b: Float[Array, "3"]
    rotor_speed: Float[Array, "4"]


class PlantOutput(NamedTuple):
    """What the plant applied during a step (evaluated at the start of the step).

    Attributes:
        F_aero_w: (3,) aerodynamic force beyond the nominal thrusts, world frame, N: the true
            disturbance force (rotor drag; with the inflow model also sum_i dT_i R e3).
        tau_aero_b: (3,) its torque about the centre of mass, body frame, N m: the true
            disturbance torque (sum_i r_i x F_i; with the inflow model also
            sum_i (r_i x dT_i e3 - s_i c_tau dT_i e3 + M_flap_i)).
        thrusts: (4,) nominal rotor thrusts k_thrust Omega_i^2, N (the loop's residual assumes
            these; the inflow change dT_i is inside F_aero_w and tau_aero_b).
    """

    F_aero_w: Float[Array, "3"]
    tau_aero_b: Float[Array, "3"]
    thrusts: Float[Array, "4"]


def hover_state(params: VehicleParams, p_w=(0.0, 0.0, 0.0), dtype: DTypeLike = float
                ) -> PlantState:
    """Vehicle at rest, level, yaw 0, with every rotor at the speed whose thrust is m g / 4.

    Args:
        params: the vehicle.
        p_w: (3,) position, m; the default is on the landing pad at the origin.
        dtype: the state's float type (the default float, or float32: LoopConfig.precision).
    """
    omega_hover = (params.hover_thrust / (4.0 * params.k_thrust)) ** 0.5
    # Explicit float dtypes (not weak types), so the state can be a lax.scan carry as it is.
    return PlantState(
        p_w=jnp.broadcast_to(jnp.asarray(p_w, dtype=dtype), (3,)),
        v_w=jnp.zeros(3, dtype=dtype),
        q_wb=jnp.array([1.0, 0.0, 0.0, 0.0], dtype=dtype),
        omega_b=jnp.zeros(3, dtype=dtype),
        rotor_speed=jnp.full(4, omega_hover, dtype=dtype),
    )


def hub_positions_w(geom: RotorGeometry, state: PlantState) -> Float[Array, "4 3"]:
    """World positions of the four rotor hubs, m (where the wind field is sampled)."""
    R_wb = quat_to_rot(state.q_wb)
    return state.p_w + geom.hubs_b @ R_wb.T


def _clip_cmd(params: VehicleParams, omega_cmd: Float[Array, "4"]) -> Float[Array, "4"]:
    return jnp.clip(omega_cmd, params.omega_min, params.omega_max)


def _derivative_and_output(
    params: VehicleParams,
    geom: RotorGeometry,
    state: PlantState,
    omega_cmd_clipped: Float[Array, "4"],
    wind_hubs_w: Float[Array, "4 3"],
    start: InflowStart | None = None,
) -> tuple[PlantState, PlantOutput, InflowStart | None]:
    """State derivative, applied aerodynamic wrench and the inflow solution (None for "drag");
    omega_cmd already clipped; `start` warm-starts the inflow solve (a later RK4 stage)."""
    R_wb = quat_to_rot(state.q_wb)
    Omega = state.rotor_speed
    e3 = jnp.array([0.0, 0.0, 1.0], Omega.dtype)
    thrusts = params.k_thrust * Omega**2
    # Row-vector form: (v - wind_i)^T R == (R^T (v - wind_i))^T, for all hubs at once.
    v_air_b = (state.v_w - wind_hubs_w) @ R_wb + jnp.cross(state.omega_b, geom.hubs_b)
    F_drag_b = params.drag * Omega[:, None] * v_air_b  # (4, 3)
    F_thrust_b = thrusts[:, None] * e3  # (4, 3)

    F_aero_b = F_drag_b.sum(0)
    tau_aero_b = jnp.cross(geom.hubs_b, F_drag_b).sum(0)
    sol = None
    if params.aero_model == "inflow":  # static: "drag" keeps the code above bit for bit
        if start is None:
            dT, _, sol = thrust_change(params, Omega, v_air_b)
        else:
            dT, _, sol = thrust_change(params, Omega, v_air_b, start, N_WARM)
        F_aero_b = F_aero_b + dT.sum() * e3
        tau_aero_b = (tau_aero_b + jnp.cross(geom.hubs_b, dT[:, None] * e3).sum(0)
                      + e3 * (-params.c_tau * jnp.sum(geom.spins * dT))
                      + flapping_moment(params, Omega, v_air_b).sum(0))
    M_thrust_b = jnp.cross(geom.hubs_b, F_thrust_b).sum(0)
    M_yaw_b = e3 * (-params.c_tau * jnp.sum(geom.spins * thrusts))

    F_body_w = R_wb @ (F_thrust_b.sum(0) + F_aero_b)
    dv = F_body_w / params.mass - GRAVITY * e3
    J_omega = params.inertia * state.omega_b
    M_b = M_thrust_b + M_yaw_b + tau_aero_b - jnp.cross(state.omega_b, J_omega)
    domega = M_b / params.inertia  # body axes are principal: J is diagonal
    dq = 0.5 * quat_mul(state.q_wb, jnp.concatenate([jnp.zeros(1, Omega.dtype), state.omega_b]))
    dOmega = (omega_cmd_clipped - Omega) / params.tau_motor

    deriv = PlantState(p_w=state.v_w, v_w=dv, q_wb=dq, omega_b=domega, rotor_speed=dOmega)
    out = PlantOutput(F_aero_w=R_wb @ F_aero_b, tau_aero_b=tau_aero_b, thrusts=thrusts)
    return deriv, out, sol


def plant_derivative(
    params: VehicleParams,
    geom: RotorGeometry,
    state: PlantState,
    omega_cmd: Float[Array, "4"],
    wind_hubs_w: Float[Array, "4 3"],
) -> PlantState:
    """Time derivative of the state (the equations in the module docstring).

    Args:
        params, geom: the vehicle and its rotor geometry.
        state: current state.
        omega_cmd: (4,) commanded rotor speeds, rad/s; clipped to [omega_min, omega_max].
        wind_hubs_w: (4, 3) wind velocity at each hub, world frame, m/s.

    Returns:
        A PlantState holding the derivatives (q_wb entry: dq/dt, a (4,) vector, not unit).
    """
    deriv, _, _ = _derivative_and_output(params, geom, state, _clip_cmd(params, omega_cmd),
                                         wind_hubs_w)
    return deriv


def plant_output(
    params: VehicleParams,
    geom: RotorGeometry,
    state: PlantState,
    wind_hubs_w: Float[Array, "4 3"],
) -> PlantOutput:
    """Aerodynamic wrench and rotor thrusts in a given state (no integration)."""
    _, out, _ = _derivative_and_output(params, geom, state, state.rotor_speed, wind_hubs_w)
    return out


def _axpy(a, x: PlantState, y: PlantState) -> PlantState:
    return jax.tree.map(lambda xi, yi: yi + a * xi, x, y)


def _land(state: PlantState) -> PlantState:
    """Landing pad at z = 0: not a contact simulation, just a floor the vehicle cannot pass.

    Below z = 0 the body is put back on the pad, a downward vertical velocity is zeroed, and the
    horizontal velocity and the body rates are set to zero (the pad holds the vehicle still, as
    the feet do on a real pad). The attitude is kept as it is. Above the pad nothing changes, so a
    vehicle whose thrust exceeds its weight lifts off normally.
    """
    below = state.p_w[2] < 0.0
    p = state.p_w.at[2].set(jnp.where(below, 0.0, state.p_w[2]))
    vz = jnp.where(below, jnp.maximum(state.v_w[2], 0.0), state.v_w[2])
    vxy = jnp.where(below, 0.0, state.v_w[:2])
    omega = jnp.where(below, 0.0, state.omega_b)
    return state._replace(p_w=p, v_w=jnp.concatenate([vxy, vz[None]]), omega_b=omega)


def plant_step(
    params: VehicleParams,
    geom: RotorGeometry,
    state: PlantState,
    omega_cmd: Float[Array, "4"],
    wind_hubs_w: Float[Array, "4 3"],
    dt: float,
    *,
    ground_contact: bool = True,
) -> tuple[PlantState, PlantOutput]:
    """Advance the plant by dt with classic RK4 (command and wind held over the step).

    After the RK4 update the quaternion is renormalised and the rotor speeds clipped to
    [omega_min, omega_max]; then the landing pad at z = 0 is applied (see `_land`) unless
    `ground_contact=False` (a Python bool, static under jit).

    Args:
        params, geom: the vehicle and its rotor geometry.
        state: state at the start of the step.
        omega_cmd: (4,) commanded rotor speeds, rad/s.
        wind_hubs_w: (4, 3) wind at the hubs, world frame, m/s (sampled at the step start).
        dt: step, s (the design rate is 500 Hz: 0.002 s).

    Returns:
        (state at t + dt, PlantOutput evaluated at the start of the step).
    """
    cmd = _clip_cmd(params, omega_cmd)
    k1, out, sol = _derivative_and_output(params, geom, state, cmd, wind_hubs_w)
    # The later stages start the inflow solve from the first stage's solution, a few Newton steps
    # away (the stages differ by O(dt)), instead of solving from scratch.
    # Stages 2-4 are one loop body (k_i = f(state + c_i dt k_{i-1}), summed with weights 2, 2,
    # 1): the same arithmetic as written out, but XLA compiles the stage once, not three times
    # (a base flight's program compiled in 20 % less time idle, 40 % under load, and one
    # flight ran about 30 % faster).
    def stage(carry, c_w):
        k, total = carry
        k = _derivative_and_output(params, geom, _axpy(c_w[0] * dt, k, state), cmd,
                                   wind_hubs_w, sol)[0]
        return (k, jax.tree.map(lambda s, ki: s + c_w[1] * ki, total, k)), None

    (_, total), _ = jax.lax.scan(stage, (k1, k1), jnp.array(RK4_LATER_STAGES, k1.p_w.dtype))
    new = _axpy(dt, jax.tree.map(lambda s: s / 6.0, total), state)
    new = new._replace(
        q_wb=quat_normalize(new.q_wb),
        rotor_speed=jnp.clip(new.rotor_speed, params.omega_min, params.omega_max),
    )
    if ground_contact:
        new = _land(new)
    return new, out
