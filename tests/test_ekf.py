"""On-board EKF: equals the exact linear Kalman filter when the attitude is known, attitude
convergence, flag=False leaves the state unchanged, and 3-sigma consistency on a noisy flight."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.dynamics import (
    GRAVITY,
    crazyflie21,
    quat_conj,
    quat_exp,
    quat_log,
    quat_mul,
    quat_to_rot,
)
from cnmhe.estimation._ekf import (
    EKFConfig,
    EKFState,
    ekf_init,
    ekf_predict,
    ekf_step,
    ekf_update,
    process_noise,
)
from cnmhe.estimation._nav import NavState

PARAMS = crazyflie21()
DT = 0.002
K = 1000  # steps (2 s) in every scanned run, so the scan compiles once
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def run():
    """One compiled scan of ekf_step over a recorded input sequence (shapes fixed per call)."""

    @jax.jit
    def run(cfg, state, inputs):
        def body(s, u):
            s, nav = ekf_step(cfg, PARAMS, s, *u, DT)
            return s, (s, nav)
        return jax.lax.scan(body, state, inputs)[1]

    return run


def _nav0(p=(0, 0, 1.0), v=(0, 0, 0), q=LEVEL):
    return NavState(jnp.asarray(p, float), jnp.asarray(v, float), jnp.asarray(q, float),
                    jnp.zeros(3))


def test_config_is_validated():
    with pytest.raises(ValueError, match="EKFConfig.pos_std must be positive"):
        EKFConfig(pos_std=0.0)
    with pytest.raises(ValueError, match="EKFConfig.accel_noise must be non-negative"):
        EKFConfig(accel_noise=(0.5, -1.0, 0.5))
    with pytest.raises(ValueError, match="gyro_cutoff_hz"):
        EKFConfig(gyro_cutoff_hz=float("nan"))
    np.testing.assert_allclose(EKFConfig(accel_noise=0.3).accel_noise, [0.3, 0.3, 0.3])


@pytest.mark.slow
def test_level_known_attitude_equals_linear_kalman_filter(run):
    """theta0 = 0, no gyro noise, gyro = 0, no attitude updates: p/v is a linear KF exactly."""
    cfg = EKFConfig(accel_noise=(0.4, 0.6, 0.9), gyro_noise=0.0, theta0_std=0.0, pos_std=0.01,
                    vel_std=0.03, p0_std=0.2, v0_std=0.3)
    rng = np.random.default_rng(0)
    f = PARAMS.hover_thrust * (1 + 0.3 * rng.standard_normal(K))
    zp = np.array([0.1, -0.2, 1.0]) + 0.05 * rng.standard_normal((K, 3))
    zv = 0.2 * rng.standard_normal((K, 3))
    new_p, new_v = rng.random(K) < 0.3, rng.random(K) < 0.2
    inputs = (np.zeros((K, 3)), f, zp, zv, np.tile(LEVEL, (K, 1)), new_p, new_v,
              np.zeros(K, bool))
    states, _ = run(cfg, ekf_init(cfg, _nav0()), inputs)

    # The exact KF on x = [p, v] (NumPy), stacking whichever measurements are fresh.
    I3, O3 = np.eye(3), np.zeros((3, 3))
    F = np.block([[I3, DT * I3], [O3, I3]])
    qa = np.asarray(cfg.accel_noise) ** 2
    Q = np.block([[np.diag(qa * DT**3 / 3), np.diag(qa * DT**2 / 2)],
                  [np.diag(qa * DT**2 / 2), np.diag(qa * DT)]])
    x = np.array([0, 0, 1.0, 0, 0, 0])
    P = np.diag([0.2**2] * 3 + [0.3**2] * 3)
    for k in range(K):
        a = np.array([0, 0, f[k] / PARAMS.mass - GRAVITY])
        x = F @ x + np.concatenate([0.5 * DT**2 * a, DT * a])
        P = F @ P @ F.T + Q
        rows, z, r = [], [], []
        if new_p[k]:
            rows.append(np.hstack([I3, O3]))
            z.append(zp[k])
            r += [0.01**2] * 3
        if new_v[k]:
            rows.append(np.hstack([O3, I3]))
            z.append(zv[k])
            r += [0.03**2] * 3
        if rows:
            H, z = np.vstack(rows), np.concatenate(z)
            S = H @ P @ H.T + np.diag(r)
            Kg = np.linalg.solve(S, H @ P).T
            x = x + Kg @ (z - H @ x)
            P = (np.eye(6) - Kg @ H) @ P
        np.testing.assert_allclose(states.p_w[k], x[:3], atol=1e-10)
        np.testing.assert_allclose(states.v_w[k], x[3:], atol=1e-10)
        np.testing.assert_allclose(states.P[k, :6, :6], P, atol=1e-10)
    np.testing.assert_array_equal(states.q_wb[-1], LEVEL)
    np.testing.assert_array_equal(states.P[-1, 6:, :], 0.0)


predict, update, step = jax.jit(ekf_predict), jax.jit(ekf_update), jax.jit(ekf_step)


@pytest.mark.slow
def test_false_flags_change_nothing():
    cfg = EKFConfig()
    s = ekf_init(cfg, _nav0(q=quat_exp(jnp.array([0.1, -0.2, 0.3]))))
    s = predict(cfg, PARAMS, s, jnp.array([0.3, 0.1, -0.2]), 0.3, DT)
    zq = quat_exp(jnp.array([0.5, 0.5, 0.5]))
    same = update(cfg, s, jnp.ones(3), jnp.ones(3), zq, False, False, False)
    for a, b in zip(same, s, strict=True):
        np.testing.assert_array_equal(a, b)
    # each flag alone touches the state, and only when set
    for flags in ((True, False, False), (False, True, False), (False, False, True)):
        moved = update(cfg, s, jnp.ones(3), jnp.ones(3), zq, *flags)
        assert not np.array_equal(moved.P, s.P)
    # ekf_step with no fresh data is exactly a prediction
    s2, nav = step(cfg, PARAMS, s, jnp.zeros(3), 0.28, jnp.ones(3), jnp.ones(3), zq,
                   False, False, False, DT)
    s3 = predict(cfg, PARAMS, s, jnp.zeros(3), 0.28, DT)
    for a, b in zip(s2, s3, strict=True):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(nav.q_wb, s3.q_wb)


@pytest.mark.slow
def test_static_attitude_converges_to_truth(run):
    cfg = EKFConfig(theta0_std=0.3, att_std=0.02, gyro_noise=0.005)
    q_true = quat_exp(jnp.array([0.2, -0.1, 1.0]))
    rng = np.random.default_rng(1)
    noise = cfg.att_std * rng.standard_normal((K, 3))
    zq = np.asarray(jax.vmap(lambda n: quat_mul(q_true, quat_exp(n)))(jnp.asarray(noise)))
    gyro = cfg.gyro_noise / np.sqrt(DT) * rng.standard_normal((K, 3))
    inputs = (gyro, np.zeros(K), np.zeros((K, 3)), np.zeros((K, 3)), zq, np.zeros(K, bool),
              np.zeros(K, bool), np.arange(K) % 5 == 0)  # attitude at 100 Hz
    q0 = quat_exp(jnp.array([-0.15, 0.1, 0.7]))  # about 20 degrees off
    states, _ = run(cfg, ekf_init(cfg, _nav0(q=q0)), inputs)
    err = np.linalg.norm(np.asarray(jax.vmap(
        lambda q: quat_log(quat_mul(quat_conj(q), q_true)))(states.q_wb)), axis=-1)
    assert float(jnp.linalg.norm(quat_log(quat_mul(quat_conj(q0), q_true)))) > 0.3
    sigma_end = float(np.sqrt(np.trace(states.P[-1, 6:, 6:])))
    assert sigma_end < 0.01
    assert err[-100:].max() < 3 * sigma_end + 1e-3


def _truth(cfg, K, rng):
    """A noisy flight drawn from the filter's own model: white acceleration (discretised exactly,
    as the filter assumes), gyro noise, measurements at 100 Hz with 10 % packet loss."""
    t = DT * np.arange(K)
    f = PARAMS.hover_thrust * (1 + 0.2 * np.sin(3 * t))
    w_true = np.stack([0.6 * np.sin(2 * t), 0.5 * np.cos(1.5 * t), 0.4 + 0 * t], -1)
    C = np.array([[DT**3 / 3, DT**2 / 2], [DT**2 / 2, DT]])
    L = np.linalg.cholesky(C)
    # (K, 2, 3): the (dp, dv) noise of each axis, with covariance accel_noise^2 C
    n_pv = np.einsum("ij,kjc->kic", L, rng.standard_normal((K, 2, 3))) * np.asarray(
        cfg.accel_noise)

    def step(x, u):
        p, v, q = x
        f_k, w_k, n = u
        a = f_k / PARAMS.mass * quat_to_rot(q)[:, 2] - jnp.array([0, 0, GRAVITY])
        p = p + v * DT + 0.5 * a * DT**2 + n[0]
        v = v + a * DT + n[1]
        q = quat_mul(q, quat_exp(w_k * DT))
        q = q / jnp.linalg.norm(q)
        return (p, v, q), (p, v, q)

    x0 = (jnp.array([0, 0, 1.0]), jnp.zeros(3), jnp.asarray(LEVEL))
    _, (P_, V_, Q_) = jax.lax.scan(step, x0, (f, w_true, n_pv))
    P_, V_, Q_ = map(np.asarray, (P_, V_, Q_))
    gyro = w_true + cfg.gyro_noise / np.sqrt(DT) * rng.standard_normal((K, 3))
    fresh = (np.arange(K) % 5 == 4) & (rng.random(K) > 0.1)
    zp = P_ + cfg.pos_std * rng.standard_normal((K, 3))
    zv = V_ + cfg.vel_std * rng.standard_normal((K, 3))
    zq = np.asarray(jax.vmap(lambda q, n: quat_mul(q, quat_exp(n)))(
        jnp.asarray(Q_), jnp.asarray(cfg.att_std * rng.standard_normal((K, 3)))))
    return (P_, V_, Q_), (gyro, f, zp, zv, zq, fresh, fresh, fresh)


def test_errors_are_consistent_with_the_covariance(run):
    cfg = EKFConfig()
    rng = np.random.default_rng(2)
    (P_, V_, Q_), inputs = _truth(cfg, K, rng)
    std0 = np.array([cfg.p0_std] * 3 + [cfg.v0_std] * 3 + [cfg.theta0_std] * 3)
    e0 = std0 * rng.standard_normal(9)
    nav0 = _nav0(p=e0[:3] + [0, 0, 1.0], v=e0[3:6], q=quat_exp(jnp.asarray(-e0[6:])))
    states, _ = run(cfg, ekf_init(cfg, nav0), inputs)
    # prior truth state is the initial condition; the k-th filter state estimates truth k
    dth = np.asarray(jax.vmap(lambda qh, q: quat_log(quat_mul(quat_conj(qh), q)))(
        states.q_wb, jnp.asarray(Q_)))
    err = np.concatenate([np.asarray(states.p_w) - P_, np.asarray(states.v_w) - V_, dth], -1)
    sig = np.sqrt(np.diagonal(np.asarray(states.P), axis1=1, axis2=2))
    inside = np.abs(err) < 3 * sig
    print("fraction within 3 sigma per component:", inside.mean(0).round(3))
    assert inside.mean(0).min() > 0.95
    nees = np.einsum("ki,ki->k", err, np.linalg.solve(np.asarray(states.P), err[..., None])[..., 0])
    print("mean NEES (9 expected):", nees.mean())
    assert 9 / 2 < nees.mean() < 9 * 2
    # and the filter does real work: after the start-up, better than the raw measurements
    assert np.sqrt(np.mean(err[250:, :3] ** 2)) < cfg.pos_std


def test_scan_compiled_once(run):
    """Every scanned run above (new configs, new data, same shapes) reused one compilation."""
    cfg = EKFConfig(pos_std=0.01)
    (_, _, _), inputs = _truth(cfg, K, np.random.default_rng(3))
    run(cfg, ekf_init(cfg, _nav0()), inputs)
    run(EKFConfig(), ekf_init(EKFConfig(), _nav0()), inputs)
    assert run._cache_size() == 1


def test_process_noise_is_symmetric_psd():
    Q = np.asarray(process_noise(EKFConfig(), DT))
    np.testing.assert_array_equal(Q, Q.T)
    assert np.linalg.eigvalsh(Q).min() >= -1e-20


def test_gyro_low_pass_output():
    cfg = EKFConfig(gyro_cutoff_hz=20.0)
    s = ekf_init(cfg, _nav0())
    g = jnp.array([1.0, 0.0, 0.0])
    s1 = predict(cfg, PARAMS, s, g, 0.28, DT)
    tau = 1 / (2 * np.pi * 20.0)
    assert float(s1.omega_b[0]) == pytest.approx(DT / (DT + tau), rel=1e-12)
    s_raw = predict(EKFConfig(), PARAMS, s, g, 0.28, DT)
    np.testing.assert_array_equal(s_raw.omega_b, g)
    assert isinstance(s1, EKFState)
