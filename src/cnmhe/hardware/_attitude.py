"""The attitude-and-thrust path: this project's Lee controller off board, its roll, pitch, yaw
rate and collective thrust sent as the Crazyflie's legacy setpoint (cflib's
`commander.send_setpoint(roll, pitch, yawrate, thrust)`).

Off board (`attitude_command`, compiled in the off-board step): Lee's desired force
F_des = -k_x e_x - k_v e_v + m g e3 + m a_ref - F_hat (the paper's disturbance-aware law, the
gains of the on-board one), the thrust f = F_des . R e3, and the commanded thrust axis
F_des / |F_des| as the Z-Y-X Euler roll and pitch that give it at the vehicle's heading. The
heading is flown by a yaw rate, r = yaw_rate_ref + YAW_GAIN wrap(yaw_ref - yaw), because the legacy
setpoint carries a rate, not a yaw. The torque estimate has no place in this setpoint (as on
the camera path) and is not sent.

On the radio (`as_rpyt`, `from_rpyt`): degrees, degrees per second and a 16-bit thrust.
The thrust is the per-motor PWM command whose thrust is f / 4 through the vehicle's thrust map
(Förster's fit by default), capped at the firmware's 60000; the firmware reads a command below
1000 as zero. cflib negates the pitch itself for the firmware's legacy (pitch-inverted) frame,
so the pitch given to cflib is the right-handed one (positive: thrust axis toward +x); the
legacy yaw rate is clockwise-positive, so the z-up rate is sent negated.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.control import FREE_FALL_FRACTION, Setpoint, commanded_rotation
from cnmhe.dynamics import GRAVITY, quat_to_rot
from cnmhe.io import ThrustMap

YAW_GAIN = 2.0  # 1/s: the heading loop's bandwidth, well inside the 50 Hz frame and the radio
RPYT_THRUST_MIN = 1000  # the firmware reads a smaller thrust command as zero
RPYT_THRUST_MAX = 60000  # and caps a larger one here

Scalar = float | np.ndarray | jax.Array


class AttitudeSetpoint(NamedTuple):
    """One attitude-and-thrust setpoint, SI units, the project's frames.

    Attributes:
        roll: () Z-Y-X Euler roll of the commanded attitude, rad (right-handed about body x).
        pitch: () its pitch, rad (right-handed about body y: positive tilts the thrust to +x).
        yaw_rate: () commanded yaw rate about world z, rad/s (z up: counter-clockwise).
        thrust: () collective thrust, N (>= 0).
    """

    roll: Scalar
    pitch: Scalar
    yaw_rate: Scalar
    thrust: Scalar


def _wrap(a):
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def attitude_command(cfg, p_w, v_w, q_wb, sp: Setpoint, F_dist_w) -> AttitudeSetpoint:
    """Lee's attitude and thrust for the state (p_w, v_w, q_wb) and the reference sample `sp`.

    Args:
        cfg: the loop configuration (the vehicle's mass, the Lee gains).
        p_w, v_w: (3,) position (m) and velocity (m/s), world. q_wb: (4,) attitude (w, x, y, z).
        sp: the reference sample (p, v, a, yaw, yaw_rate are used; the jerk is not: the legacy
            setpoint carries no body rate).
        F_dist_w: (3,) the disturbance force estimate, world, N (zeros: disturbance-unaware).
    Returns:
        AttitudeSetpoint (JAX scalars).
    """
    m, g = cfg.params.mass, cfg.gains
    e3 = jnp.array([0.0, 0.0, 1.0])
    R = quat_to_rot(q_wb)
    b3 = R[:, 2]
    F_des = (-g.k_x * (p_w - sp.p) - g.k_v * (v_w - sp.v) + m * GRAVITY * e3 + m * sp.a
             - F_dist_w)
    yaw = jnp.arctan2(R[1, 0], R[0, 0])
    # Lee's commanded thrust axis (the current one for a free-fall command), in the frame of
    # the current heading, where Rz(yaw) Ry(pitch) Rx(roll) e3 = (s_p c_r, -s_r, c_p c_r):
    # the firmware tilts about its own yaw setpoint, which tracks this heading
    b3c = commanded_rotation(F_des, yaw, b3, FREE_FALL_FRACTION * m * GRAVITY)[:, 2]
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    bx, by, bz = c * b3c[0] + s * b3c[1], -s * b3c[0] + c * b3c[1], b3c[2]
    roll = jnp.arctan2(-by, jnp.sqrt(bx * bx + bz * bz))
    pitch = jnp.arctan2(bx, bz)
    rate = sp.yaw_rate + YAW_GAIN * _wrap(sp.yaw - yaw)
    return AttitudeSetpoint(roll, pitch, rate, jnp.maximum(F_des @ b3, 0.0))


def thrust_axis_w(roll, pitch, yaw):
    """The body z axis of the Z-Y-X Euler attitude (roll, pitch, yaw), world (works on JAX
    and NumPy scalars): Rz(yaw) Ry(pitch) Rx(roll) e3."""
    x, y, z = jnp.sin(pitch) * jnp.cos(roll), -jnp.sin(roll), jnp.cos(pitch) * jnp.cos(roll)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * x - s * y, s * x + c * y, z])


def pwm_of_thrust(thrust_map: ThrustMap, F) -> np.ndarray:
    """The motor command whose thrust is F (N) through the map, the inverse of F = a c^2 + b c
    + c0 (0 below the map's thrust at zero command)."""
    F = np.asarray(F, float)
    a, b, c0 = thrust_map.a, thrust_map.b, thrust_map.c0
    if a == 0:
        c = (F - c0) / b
    else:
        c = (-b + np.sqrt(np.maximum(b * b - 4 * a * (c0 - F), 0.0))) / (2 * a)
    return np.maximum(c, 0.0)


def as_rpyt(att: AttitudeSetpoint, thrust_map: ThrustMap) -> tuple[float, float, float, int]:
    """The arguments of cflib's `commander.send_setpoint(roll, pitch, yawrate, thrust)`:
    degrees, degrees, degrees per second (clockwise-positive) and the 16-bit thrust."""
    pwm = float(pwm_of_thrust(thrust_map, float(att.thrust) / 4.0))
    thrust = int(np.clip(np.rint(pwm), 0, RPYT_THRUST_MAX))
    return (float(np.degrees(float(att.roll))), float(np.degrees(float(att.pitch))),
            -float(np.degrees(float(att.yaw_rate))), thrust)


def from_rpyt(roll_deg: float, pitch_deg: float, yawrate_deg: float, thrust: int,
              thrust_map: ThrustMap) -> AttitudeSetpoint:
    """What the firmware makes of a legacy setpoint (the inverse of `as_rpyt`, with its
    thrust floor and cap): the simulated Crazyflie's decoder."""
    c = min(int(thrust), RPYT_THRUST_MAX)
    f = 0.0 if c < RPYT_THRUST_MIN else 4.0 * float(thrust_map(np.asarray(float(c))))
    return AttitudeSetpoint(float(np.radians(roll_deg)), float(np.radians(pitch_deg)),
                            -float(np.radians(yawrate_deg)), f)


def thrust_map_for(params) -> ThrustMap:
    """The thrust map of a vehicle's 16-bit motor command: Förster's Crazyflie fit where it
    reaches the vehicle's largest rotor thrust (a Crazyflie), else a quadratic from the
    vehicle's idle to its largest thrust (a stand-in that keeps a simulated heavier vehicle's
    legacy setpoint within range)."""
    cf = ThrustMap.crazyflie_forster()
    t_max, t_min = float(params.thrust_max), float(params.thrust_min)
    if abs(float(cf(np.asarray(65535.0))) - t_max) <= 0.05 * t_max:
        return cf
    return ThrustMap(a=(t_max - t_min) / 65535.0**2, b=0.0, c0=t_min, command_max=65535.0)
