"""The disturbance EKF: on a linear case it is the exact Kalman filter; on the nonlinear model it
recovers a constant disturbance; lost and broken packets get the prediction only."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jaxtyping import TypeCheckError

from cnmhe.dynamics import GRAVITY, crazyflie21, quat_to_rot
from cnmhe.estimation._ekf_dist import DisturbanceEKF, DisturbanceEKFConfig
from cnmhe.estimation._mhe_model import ModelParams, TransitionInputs, step, window_rollout
from cnmhe.estimation._protocol import DownlinkMeas

DT = 0.02
T_FLIGHT = 400  # one length for every test: run_ekf compiles once


@eqx.filter_jit
def run_ekf(ekf, meas):
    """(x (T, 12), P diagonals (T, 12), final state) of the EKF over stacked packets."""
    def body(s, m):
        s, _, _ = ekf.update(s, m, None)
        return s, (s.x, jnp.diag(s.P))

    s0 = ekf.init(jax.tree.map(lambda a: a[0], meas))
    final, (xs, ps) = jax.lax.scan(body, s0, meas)
    return xs, ps, final


def random_attitudes(rng, T):
    """Slowly varying unit quaternions (small tilts, some yaw), with sign flips thrown in."""
    t = np.arange(T) * DT
    rv = np.stack([0.1 * np.sin(1.3 * t), 0.08 * np.cos(0.7 * t), 0.5 * t], -1)
    ang = np.linalg.norm(rv, axis=-1, keepdims=True)
    q = np.concatenate([np.cos(ang / 2), np.sin(ang / 2) * rv / np.maximum(ang, 1e-12)], -1)
    flip = rng.random(T) < 0.2
    return np.where(flip[:, None], -q, q)


def mid_rotation(q0, q1):
    """Hand-written: R of the sign-aligned, normalised mean of two quaternions."""
    q1 = q1 if np.dot(q0, q1) >= 0 else -q1
    qm = (q0 + q1) / np.linalg.norm(q0 + q1)
    return np.asarray(quat_to_rot(jnp.asarray(qm)))


def kalman_filter(m, J, cfg, meas):
    """The exact Kalman filter of the linear model (isotropic inertia), written out by hand.

    x+ = F x + b(u) + G w with, per axis i: v_i+ = v_i + dt (f R_i3 / m - g d_i3) + dt/m df_i,
    df_i+ = df_i; omega_i+ = omega_i + dt (M_i + dt_i) / J; dt_i+ = dt_i; w enters as
    G = [dt^2/(2m), dt] on (v_i, df_i) and [dt^2/(2J), dt] on (omega_i, dt_i). The prior is
    the filter's: v and omega of the first packet (lost or not), no disturbance.
    """
    F = np.eye(12)
    G = np.zeros((12, 6))
    for i in range(3):
        F[i, 3 + i] = DT / m
        F[6 + i, 9 + i] = DT / J
        G[i, i], G[3 + i, i] = DT**2 / (2 * m), DT
        G[6 + i, 3 + i], G[9 + i, 3 + i] = DT**2 / (2 * J), DT
    Qw = np.diag([cfg.rw_force**2 / DT] * 3 + [cfg.rw_torque**2 / DT] * 3)
    Rv = np.array([cfg.sigma_v**2] * 3 + [cfg.sigma_omega**2] * 3)
    H = np.zeros((6, 12))
    H[np.arange(6), [0, 1, 2, 6, 7, 8]] = 1.0
    x = np.concatenate([meas.v_w[0], np.zeros(3), meas.omega_b[0], np.zeros(3)])
    P = np.diag(np.repeat([cfg.sigma_v, cfg.prior_force, cfg.sigma_omega, cfg.prior_torque],
                          3) ** 2)
    q_prev = meas.q_wb[0] / np.linalg.norm(meas.q_wb[0])
    f_prev, M_prev = m * GRAVITY, np.zeros(3)
    out = []
    for k in range(len(meas.f)):
        ok = bool(meas.valid[k])
        f = meas.f[k] if ok else f_prev
        M = meas.M_b[k] if ok else M_prev
        q = meas.q_wb[k] if ok else q_prev
        if k > 0:
            R = mid_rotation(q_prev, q)
            b = np.zeros(12)
            b[0:3] = DT * (f * R[:, 2] / m - np.array([0, 0, GRAVITY]))
            b[6:9] = DT * M / J
            x = F @ x + b
            P = F @ P @ F.T + G @ Qw @ G.T
        if ok:
            y = np.concatenate([meas.v_w[k], meas.omega_b[k]])
            S = H @ P @ H.T + np.diag(Rv)
            K = np.linalg.solve(S, H @ P).T
            x = x + K @ (y - H @ x)
            P = (np.eye(12) - K @ H) @ P
        q_prev, f_prev, M_prev = q, f, M
        out.append(x.copy())
    return np.array(out)


@pytest.mark.slow
def test_ekf_equals_exact_kalman_filter_on_a_linear_case():
    # Isotropic inertia: omega x J omega vanishes and the model is exactly linear.
    veh = dataclasses.replace(crazyflie21(), inertia=jnp.full(3, 2.0e-5))
    cfg = DisturbanceEKFConfig(scale_with_vehicle=False)  # the noise in N and N m as given
    rng = np.random.default_rng(0)
    T = T_FLIGHT
    valid = rng.random(T) > 0.15
    valid[0] = False  # the first packet lost too: the prior carries on
    meas = DownlinkMeas(
        v_w=rng.normal(0, 0.3, (T, 3)), omega_b=rng.normal(0, 0.5, (T, 3)),
        q_wb=random_attitudes(rng, T), f=veh.mass * GRAVITY + rng.normal(0, 0.02, T),
        M_b=rng.normal(0, 2e-5, (T, 3)), valid=valid)
    xs, _, final = run_ekf(DisturbanceEKF(veh, cfg), jax.tree.map(jnp.asarray, meas))
    ref = kalman_filter(veh.mass, 2.0e-5, cfg, meas)
    scale = np.maximum(np.abs(ref).max(0), 1e-12)
    np.testing.assert_allclose(np.asarray(xs) / scale, ref / scale, atol=1e-9, rtol=0)
    assert int(final.step) == T and int(final.n_bad) == 0


def _model_flight(T, d_f, d_t, seed, veh):
    """Packets of the nonlinear model with a constant disturbance, plus measurement noise."""
    rng = np.random.default_rng(seed)
    mp = ModelParams.from_vehicle(veh)
    q = random_attitudes(rng, T)
    q = q * np.sign(q[:, :1])
    f = veh.mass * GRAVITY / np.cos(0.1) + 0.01 * np.sin(np.arange(T) * 0.2)
    M = 1e-6 * np.stack([np.sin(np.arange(T) * 0.3), np.cos(np.arange(T) * 0.2),
                         np.zeros(T)], -1)
    R = np.stack([mid_rotation(q[k - 1], q[k]) for k in range(1, T)])
    u = TransitionInputs(jnp.asarray(f[1:]), jnp.asarray(M[1:]), jnp.asarray(R),
                         jnp.ones(T - 1))
    x0 = jnp.asarray(np.concatenate([np.zeros(3), d_f, np.zeros(3), d_t]))
    xs = np.asarray(window_rollout(mp, x0, u, jnp.zeros((T - 1, 6)), DT))
    noise = rng.normal(0, 1, (T, 6)) * np.array([0.02] * 3 + [0.02] * 3)
    meas = DownlinkMeas(xs[:, 0:3] + noise[:, :3], xs[:, 6:9] + noise[:, 3:], q, f, M,
                        np.ones(T, bool))
    return meas, xs


@pytest.mark.slow
def test_ekf_recovers_a_constant_disturbance_on_the_nonlinear_model():
    veh = crazyflie21()
    d_f, d_t = np.array([0.02, -0.012, 0.015]), np.array([1.5e-5, -1.0e-5, 5e-6])
    meas, truth = _model_flight(T_FLIGHT, d_f, d_t, 1, veh)
    xs, ps, _ = run_ekf(DisturbanceEKF(veh), jax.tree.map(jnp.asarray, meas))
    xs, ps = np.asarray(xs), np.asarray(ps)
    late = slice(250, None)
    err_f = xs[late, 3:6] - d_f
    err_t = xs[late, 9:12] - d_t
    # Within 4 of the filter's own standard deviations, and a few mN / uN m in absolute terms.
    assert np.all(np.abs(err_f) < 4 * np.sqrt(ps[late, 3:6])), np.abs(err_f).max()
    assert np.abs(err_f).max() < 6e-3 and np.abs(err_t).max() < 6e-6
    # The filter beats the plain measurement on the measured states too.
    e_filter = np.abs(xs[late, :3] - truth[late, :3]).mean()
    e_meas = np.abs(np.asarray(meas.v_w)[late] - truth[late, :3]).mean()
    assert e_filter < 0.7 * e_meas


@pytest.mark.slow
def test_lost_and_broken_packets_get_the_prediction_only():
    veh = crazyflie21()
    meas, _ = _model_flight(T_FLIGHT, np.array([0.01, 0, 0]), np.zeros(3), 2, veh)
    meas = jax.tree.map(np.array, meas)
    ekf = DisturbanceEKF(veh)
    xs_ref, ps_ref, _ = run_ekf(ekf, jax.tree.map(jnp.asarray, meas))
    # Packet 30: lost (valid False, garbage data) / broken (valid but NaN): both = prediction.
    lost = jax.tree.map(np.copy, meas)
    lost.valid[30] = False
    lost.v_w[30] = 1e3
    broken = jax.tree.map(np.copy, meas)
    broken.omega_b[30, 1] = np.nan
    broken.f[30] = np.nan
    out = {}
    for name, m in (("lost", lost), ("broken", broken)):
        xs, ps, final = run_ekf(ekf, jax.tree.map(jnp.asarray, m))
        out[name] = (np.asarray(xs), np.asarray(ps), final)
        assert np.all(np.isfinite(out[name][0]))
    np.testing.assert_allclose(out["lost"][0], out["broken"][0], rtol=0, atol=1e-15)
    assert int(out["broken"][2].n_bad) == 1 and int(out["lost"][2].n_bad) == 0
    xs, ps, _ = out["lost"]
    np.testing.assert_array_equal(xs[:30], np.asarray(xs_ref)[:30])
    # Without the measurement the variance of every state grows instead of shrinking.
    assert np.all(ps[30] > np.asarray(ps_ref)[30])
    # The prediction of the lost step follows the model from the previous estimate.
    mp = ModelParams.from_vehicle(veh)
    u = TransitionInputs(jnp.asarray(meas.f[29]), jnp.asarray(meas.M_b[29]),
                         jnp.asarray(mid_rotation(meas.q_wb[29], meas.q_wb[29])),
                         jnp.asarray(1.0))
    np.testing.assert_allclose(xs[30], step(mp, jnp.asarray(xs[29]), u, jnp.zeros(6), DT),
                               rtol=0, atol=1e-14)


def test_init_takes_the_first_packet_and_survives_nan():
    ekf = DisturbanceEKF()
    x0 = DownlinkMeas(jnp.array([0.1, 0.2, 0.3]), jnp.array([jnp.nan, 0, 0]),
                      jnp.array([0.0, 0, 0, 0]), jnp.asarray(0.0), jnp.zeros(3),
                      jnp.asarray(False))
    s = ekf.init(x0)
    np.testing.assert_array_equal(s.x, [0.1, 0.2, 0.3] + [0.0] * 9)
    np.testing.assert_array_equal(s.q_wb, [1.0, 0, 0, 0])
    assert int(s.step) == 0


@pytest.mark.parametrize("field,value", [("sigma_v", 0.0), ("rw_force", -1.0),
                                         ("dt", float("nan")), ("prior_torque", "big")])
def test_config_refuses_bad_noise_levels(field, value):
    # A string where a float is annotated: the tests' runtime type checker (conftest) refuses it,
    # naming the parameter, before the config's own check can.
    refused = (ValueError, TypeCheckError) if isinstance(value, str) else ValueError
    with pytest.raises(refused, match=f"DisturbanceEKFConfig.{field} = |parameter '{field}'"):
        DisturbanceEKFConfig(**{field: value})
