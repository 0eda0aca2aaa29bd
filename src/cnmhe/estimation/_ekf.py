"""The on-board EKF (the paper's "Base Controller" state estimator), run at the control rate.

A multiplicative (error-state) EKF. Nominal state: p_w, v_w, q_wb. Error state (9,):
[dp (world), dv (world), dtheta (body)] with q_true = q_nom * exp(dtheta) (a right, body-frame
perturbation, so the attitude covariance lives in the tangent space and stays 3x3).

Prediction (one step of length dt, inputs held over the step):
    a = f R e3 / m - g e3,   p' = p + v dt + a dt^2/2,   v' = v + a dt,   q' = q * exp(gyro dt).
Wind and thrust errors are not modelled: they are the process noise, a white acceleration of
density accel_noise (the continuous white-noise-acceleration model, discretised exactly), and the
gyro noise drives the attitude error as a random walk of density gyro_noise.

Updates (each only when its flag is set; a False flag leaves the state bit-for-bit unchanged):
position z = p + n, velocity z = v + n, attitude z = q * exp(n) with residual log(q^-1 z).
Each update is Joseph-form with the gain from a Cholesky solve (never an explicit inverse),
followed by injection into the nominal state and the covariance reset of the error-state EKF.
"""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.core
import jax.numpy as jnp
import numpy as np

from cnmhe._types import Array, Float, Scalar, Vec3
from cnmhe.dynamics import (
    GRAVITY,
    VehicleParams,
    hat,
    quat_conj,
    quat_exp,
    quat_log,
    quat_mul,
    quat_normalize,
    quat_to_rot,
    so3_exp,
)
from cnmhe.estimation._nav import NavState

_E3 = np.array([0.0, 0.0, 1.0])


def _check_scalar(cls: str, name: str, value, allow_zero: bool) -> None:
    if isinstance(value, jax.core.Tracer):  # built inside jit: nothing concrete to check
        return
    v = np.asarray(value, dtype=float)
    bad = not np.all(np.isfinite(v)) or (np.any(v < 0) if allow_zero else np.any(v <= 0))
    if bad:
        allowed = "non-negative" if allow_zero else "positive"
        raise ValueError(f"{cls}.{name} must be {allowed} and finite, got {v.tolist()}")


def _vec3(x) -> Float[Array, "3"]:
    return jnp.broadcast_to(jnp.asarray(x, dtype=float), (3,))


class EKFConfig(eqx.Module):
    """Noise levels of the on-board EKF (SI units).

    Attributes:
        accel_noise: (3,) white-acceleration density per world axis, m/s^2/sqrt(Hz): covers wind
            and thrust errors. Default (0.5, 0.5, 1.0), the magnitudes of the Crazyflie
            firmware's kalman_core procNoiseAcc_xy / procNoiseAcc_z, read here as densities.
        gyro_noise: rate-noise density, rad/s/sqrt(Hz) (drives the attitude random walk).
        pos_std: position measurement noise, m (motion capture: millimetres).
        vel_std: velocity measurement noise, m/s.
        att_std: attitude measurement noise per axis, rad.
        p0_std, v0_std, theta0_std: initial standard deviations, m, m/s, rad.
        gyro_cutoff_hz: first-order low-pass on the output body rate, Hz; 0 passes the gyro.
    Process-noise and initial levels may be zero; measurement noises must be positive.
    """

    accel_noise: Float[Array, "3"] = eqx.field(default=(0.5, 0.5, 1.0), converter=_vec3)
    gyro_noise: float = 0.01
    pos_std: float = 2e-3
    vel_std: float = 0.05
    att_std: float = 0.02
    p0_std: float = 0.05
    v0_std: float = 0.1
    theta0_std: float = 0.05
    gyro_cutoff_hz: float = 0.0

    def __check_init__(self):
        for name in ("accel_noise", "gyro_noise", "p0_std", "v0_std", "theta0_std",
                     "gyro_cutoff_hz"):
            _check_scalar("EKFConfig", name, getattr(self, name), allow_zero=True)
        for name in ("pos_std", "vel_std", "att_std"):
            _check_scalar("EKFConfig", name, getattr(self, name), allow_zero=False)


class EKFState(NamedTuple):
    """Nominal state, error covariance and filtered rate of the EKF.

    Attributes:
        p_w: (3,) m; v_w: (3,) m/s; q_wb: (4,) unit quaternion, body to world.
        omega_b: (3,) output body rate (the gyro, low-passed if configured), rad/s.
        P: (9, 9) covariance of [dp, dv, dtheta].
    """

    p_w: Float[Array, "3"]
    v_w: Float[Array, "3"]
    q_wb: Float[Array, "4"]
    omega_b: Float[Array, "3"]
    P: Float[Array, "9 9"]


def ekf_init(cfg: EKFConfig, nav0: NavState) -> EKFState:
    """Start the filter at nav0 with the configured initial standard deviations."""
    dtype = jnp.result_type(nav0.p_w)  # the vehicle's precision (float64 or float32)
    std = jnp.concatenate([jnp.full(3, cfg.p0_std, dtype), jnp.full(3, cfg.v0_std, dtype),
                           jnp.full(3, cfg.theta0_std, dtype)])
    return EKFState(jnp.asarray(nav0.p_w, dtype), jnp.asarray(nav0.v_w, dtype),
                    quat_normalize(jnp.asarray(nav0.q_wb, dtype)),
                    jnp.asarray(nav0.omega_b, dtype), jnp.diag(std * std))


def process_noise(cfg: EKFConfig, dt) -> Float[Array, "9 9"]:
    """Discrete process noise over dt: white acceleration on (p, v), a rate random walk on theta."""
    qa = cfg.accel_noise ** 2
    Q = jnp.zeros((9, 9), qa.dtype)
    Q = Q.at[0:3, 0:3].set(jnp.diag(qa * dt**3 / 3))
    Q = Q.at[0:3, 3:6].set(jnp.diag(qa * dt**2 / 2))
    Q = Q.at[3:6, 0:3].set(jnp.diag(qa * dt**2 / 2))
    Q = Q.at[3:6, 3:6].set(jnp.diag(qa * dt))
    return Q.at[6:9, 6:9].set(jnp.eye(3, dtype=qa.dtype) * cfg.gyro_noise**2 * dt)


def ekf_predict(cfg: EKFConfig, params: VehicleParams, state: EKFState, gyro_b: Vec3,
                f_cmd: Scalar, dt, cov_now=True, cov_dt=None) -> EKFState:
    """Propagate over dt with the measured gyro (rad/s) and the commanded collective f_cmd (N).

    The covariance is propagated over cov_dt (default dt) on the steps where cov_now is True.
    """
    R = quat_to_rot(state.q_wb)
    e3 = jnp.asarray(_E3, R.dtype)
    a = f_cmd / params.mass * (R @ e3) - GRAVITY * e3
    p = state.p_w + state.v_w * dt + 0.5 * a * dt**2
    v = state.v_w + a * dt
    q = quat_normalize(quat_mul(state.q_wb, quat_exp(gyro_b * dt)))

    # d a / d dtheta: R exp(dtheta) e3 ~ R (e3 + dtheta x e3) = R e3 - R hat(e3) dtheta.
    Ja = -f_cmd / params.mass * (R @ hat(e3))
    I3, Z3 = jnp.eye(3, dtype=R.dtype), jnp.zeros((3, 3), R.dtype)

    def propagate(P):
        h = dt if cov_dt is None else cov_dt
        F = jnp.block([[I3, h * I3, 0.5 * h**2 * Ja],
                       [Z3, I3, h * Ja],
                       [Z3, Z3, so3_exp(-gyro_b * h)]])
        P = F @ P @ F.T + process_noise(cfg, h)
        return 0.5 * (P + P.T)

    # The covariance may be propagated less often than the nominal state (cov_dt, when cov_now):
    # the Crazyflie firmware predicts its covariance at 100 Hz too. lax.cond, so a flag shared
    # by a batch skips the work.
    P = jax.lax.cond(jnp.asarray(cov_now), propagate, lambda P: P, state.P)

    # First-order low-pass on the output rate; cutoff 0 means alpha = 1 (the raw gyro).
    fc = jnp.asarray(cfg.gyro_cutoff_hz, R.dtype)
    on = fc > 0
    tau = 1.0 / (2 * jnp.pi * jnp.where(on, fc, 1.0))
    alpha = jnp.where(on, dt / (dt + tau), 1.0)
    omega = state.omega_b + alpha * (gyro_b - state.omega_b)
    return EKFState(p, v, q, omega, P)


def _chol3_solve(S: Float[Array, "3 3"], B: Float[Array, "3 n"]) -> Float[Array, "3 n"]:
    """S^-1 B for a 3x3 SPD S by an unrolled Cholesky factorisation and two substitutions.

    Written out element by element: a LAPACK call per 3x3 block costs more than the arithmetic
    at 500 Hz for a batch of drones, and these elementwise ops fuse.
    """
    l00 = jnp.sqrt(S[0, 0])
    l10 = S[1, 0] / l00
    l20 = S[2, 0] / l00
    l11 = jnp.sqrt(S[1, 1] - l10 * l10)
    l21 = (S[2, 1] - l20 * l10) / l11
    l22 = jnp.sqrt(S[2, 2] - l20 * l20 - l21 * l21)
    y0 = B[0] / l00
    y1 = (B[1] - l10 * y0) / l11
    y2 = (B[2] - l20 * y0 - l21 * y1) / l22
    x2 = y2 / l22
    x1 = (y1 - l21 * x2) / l11
    x0 = (y0 - l10 * x1 - l20 * x2) / l00
    return jnp.stack([x0, x1, x2])


def _update_block(state: EKFState, r: Vec3, i0: int, std: float | Scalar, reset: bool) -> EKFState:
    """One 3-row update with H = [0 .. I (at columns i0:i0+3) .. 0].

    Covariance by P - K H P, symmetrised (float64 keeps it positive definite at these sizes; a
    Joseph form costs four 9x9 products per update at 500 Hz). With `reset`, the error-state
    reset moves the attitude block to the tangent space at the new nominal attitude.
    """
    P = state.P
    HP = P[i0:i0 + 3, :]
    S = HP[:, i0:i0 + 3] + jnp.eye(3, dtype=P.dtype) * std**2
    Kt = _chol3_solve(S, HP)  # K^T = S^-1 H P, by a solve
    dx = Kt.T @ r
    P_new = P - Kt.T @ HP
    dth = dx[6:9]
    q_new = quat_normalize(quat_mul(state.q_wb, quat_exp(dth)))
    if reset:
        A = jnp.eye(3, dtype=P.dtype) - 0.5 * hat(dth)
        P_new = P_new.at[6:9, :].set(A @ P_new[6:9, :])
        P_new = P_new.at[:, 6:9].set(P_new[:, 6:9] @ A.T)
    cand = EKFState(state.p_w + dx[0:3], state.v_w + dx[3:6], q_new, state.omega_b,
                    0.5 * (P_new + P_new.T))
    return cand


def _maybe_update(state: EKFState, r: Vec3, i0: int, std: float | Scalar, new,
                  reset: bool) -> EKFState:
    """Apply the update only when `new`. A real branch (lax.cond): when the flag is the same for a
    whole batch (sensor schedules are), vmap keeps it a branch and skipped updates cost nothing."""
    return jax.lax.cond(jnp.asarray(new), lambda s: _update_block(s, r, i0, std, reset),
                        lambda s: s, state)


def ekf_update(cfg: EKFConfig, state: EKFState, meas_p: Vec3, meas_v: Vec3,
               meas_q: Float[Array, "4"], new_p, new_v, new_q) -> EKFState:
    """Fuse whichever of position (m), velocity (m/s) and attitude (quaternion) are fresh."""
    state = _maybe_update(state, meas_p - state.p_w, 0, cfg.pos_std, new_p, False)
    state = _maybe_update(state, meas_v - state.v_w, 3, cfg.vel_std, new_v, False)
    r_q = quat_log(quat_mul(quat_conj(state.q_wb), meas_q))
    return _maybe_update(state, r_q, 6, cfg.att_std, new_q, True)


def ekf_nav(state: EKFState) -> NavState:
    """The controller's view of the filter."""
    return NavState(state.p_w, state.v_w, state.q_wb, state.omega_b)


def ekf_step(cfg: EKFConfig, params: VehicleParams, state: EKFState, gyro_b: Vec3, f_cmd: Scalar,
             meas_p: Vec3, meas_v: Vec3, meas_q: Float[Array, "4"], new_p, new_v, new_q,
             dt, cov_now=True, cov_dt=None) -> tuple[EKFState, NavState]:
    """One 500 Hz step: predict with (gyro_b, f_cmd) over dt, then fuse the fresh measurements.

    Args:
        cfg: `EKFConfig`; params: vehicle (mass).
        state: `EKFState`.
        gyro_b: (3,) measured body rate, rad/s. f_cmd: () commanded collective thrust, N.
        meas_p: (3,) m, meas_v: (3,) m/s, meas_q: (4,) quaternion: the latest measurements.
        new_p, new_v, new_q: () bool, True when the matching measurement is fresh this step.
        dt: step, s.
        cov_now, cov_dt: propagate the covariance over cov_dt (default dt) on this step only if
            cov_now (the state itself is propagated every step).
    Returns:
        (new EKFState, NavState for the controller).
    """
    state = ekf_predict(cfg, params, state, gyro_b, f_cmd, dt, cov_now, cov_dt)
    state = ekf_update(cfg, state, meas_p, meas_v, meas_q, new_p, new_v, new_q)
    return state, ekf_nav(state)
