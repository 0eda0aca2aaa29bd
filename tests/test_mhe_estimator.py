"""The estimators end to end: disturbance recovery, the protocol, lost and bad packets, the
divergence guard, vmap over flights, and compile-once."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation._mhe import (
    STATUS_BAD_INPUT,
    STATUS_NONFINITE,
    STATUS_OK,
    initial_guess,
    mhe_init,
)
from cnmhe.estimation._mhe_estimators import FixedWeightMHE, NeuroMHE
from cnmhe.estimation._protocol import DownlinkMeas
from cnmhe.estimation._weights import WeightMap, default_theta
from cnmhe.learning._weightnet import WeightNet
from test_mhe_data import CFG, THETA, N, fly, quick_jit, run_flight

D_F = np.array([0.02, -0.015, 0.01])  # N: about 8 % of the Crazyflie's weight
D_T = np.array([2e-6, -1e-6, 1e-6])  # N m
T = 150
# Tuned for a constant disturbance: slow random walks, and an arrival cost that carries what
# earlier windows learnt (a prior of 3 mN on the force).
THETA_CONST = jnp.asarray(default_theta(rw_force=0.002, rw_torque=2e-6, prior_force=0.003,
                                        prior_torque=3e-6))


def _corrupt(meas: DownlinkMeas) -> DownlinkMeas:
    """Lost packets 60-62, a NaN velocity in packet 80 and an absurd but finite thrust
    (1e200 N) in packet 90, both marked valid."""
    return meas._replace(valid=meas.valid.at[60:63].set(False),
                         v_w=meas.v_w.at[80, 1].set(jnp.nan), f=meas.f.at[90].set(1e200))


@quick_jit
def run_fixed(meas: DownlinkMeas, theta):
    """FixedWeightMHE over a batch of flights (vmapped): per-step F, tau, status, failures."""
    def one(meas, theta):
        est = FixedWeightMHE(CFG, theta)

        def body(state, m):
            state, F, tau = est.update(state, m, None)
            return state, (F, tau, state.status, state.failures)

        return jax.lax.scan(body, est.init(jax.tree.map(lambda a: a[0], meas)), meas)[1]

    return jax.vmap(one)(meas, theta)


@pytest.fixture(scope="module")
def flights():
    return [fly(T, D_F, D_T, seed=s, sigma_v=0.02, sigma_omega=0.02) for s in (2, 5)]


@pytest.fixture(scope="module")
def batch(flights):
    # Flights: two clean, one with lost and bad packets, one with NaN weights.
    lost = _corrupt(flights[0].meas)
    meas = jax.tree.map(lambda *a: jnp.stack(a), flights[0].meas, flights[1].meas, lost,
                        flights[1].meas)
    theta = jnp.stack([THETA_CONST] * 3 + [THETA_CONST.at[20].set(jnp.nan)])
    return run_fixed(meas, theta)


@pytest.mark.slow
def test_recovers_a_constant_disturbance(batch):
    F, tau = np.asarray(batch[0][:2]), np.asarray(batch[1][:2])
    err_F = np.linalg.norm(F - D_F, axis=-1) / np.linalg.norm(D_F)
    assert np.all(err_F[:, 100:] < 0.10)  # every estimate after 2 s
    assert np.all(np.linalg.norm(F[:, 100:].mean(1) - D_F, axis=-1) / np.linalg.norm(D_F) < 0.04)
    err_tau = np.linalg.norm(tau[:, 100:].mean(1) - D_T, axis=-1) / np.linalg.norm(D_T)
    assert np.all(err_tau < 0.5)  # torques are 1e-6 N m under 0.02 rad/s gyro noise
    assert np.all(np.asarray(batch[2][:2]) == STATUS_OK)


@pytest.mark.slow
def test_protocol_matches_the_functional_api(flights, batch):
    """FixedWeightMHE.update is mhe_step; run_flight (with sensitivities) gives the same."""
    fl = fly(40, D_F, D_T, seed=2, sigma_v=0.02, sigma_omega=0.02)
    np.testing.assert_allclose(fl.meas.v_w, flights[0].meas.v_w[:41])  # same flight, shorter
    x_new = run_flight(fl.meas, THETA_CONST)[1][0]
    np.testing.assert_allclose(batch[0][0, :41], x_new[:, 3:6], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(batch[1][0, :41], x_new[:, 9:12], rtol=1e-9, atol=1e-17)
    assert run_fixed._cache_size() == 1  # the batch ran through one compiled program


def test_lost_and_bad_packets(batch):
    F, status, failures = np.asarray(batch[0][2]), np.asarray(batch[2][2]), np.asarray(batch[3][2])
    assert np.all(status[60:63] == STATUS_OK)  # lost packets: predict, nothing is wrong
    for k in (80, 90):
        assert status[k] & STATUS_BAD_INPUT
        np.testing.assert_array_equal(F[k], F[k - 1])  # the last good estimate is held
    assert np.all(status[81:90] == STATUS_OK) and np.all(status[91:] == STATUS_OK)
    assert failures[-1] == 2
    assert np.all(np.isfinite(F))
    clean = np.asarray(batch[0][0])
    assert np.max(np.abs(F[100:] - clean[100:])) < 0.2 * np.linalg.norm(D_F)


def test_divergence_guard():
    """Weights that turn NaN for three steps make those solves non-finite: the estimate is
    held, the status says so, the failures are counted, and the estimator recovers."""
    fl = fly(40, D_F, D_T, seed=2, sigma_v=0.02, sigma_omega=0.02)
    thetas = jnp.tile(THETA_CONST, (41, 1))
    state, out = run_flight(fl.meas, thetas.at[25:28, 20].set(jnp.nan))
    _, clean = run_flight(fl.meas, thetas)
    x_new, status = np.asarray(out[0]), np.asarray(out[1])
    assert np.all(np.isfinite(x_new)) and np.all(np.isfinite(np.asarray(out[5])))
    np.testing.assert_array_equal(status[25:28], STATUS_NONFINITE)
    np.testing.assert_array_equal(x_new[25:28], np.broadcast_to(x_new[24], (3, 12)))
    assert np.all(status[:25] == STATUS_OK) and np.all(status[28:] == STATUS_OK)
    assert int(state.failures) == 3
    recovered = np.abs(x_new[-1, 3:6] - np.asarray(clean[0])[-1, 3:6])
    assert np.max(recovered) < 0.1 * np.linalg.norm(D_F)


def test_nan_theta_is_caught_inside_jit(batch):
    """Weights that are NaN inside compiled code (no boundary check there) never leak NaN."""
    assert np.all(np.isfinite(np.asarray(batch[0][3])))
    assert np.all(np.asarray(batch[2][3]) & STATUS_NONFINITE)
    assert int(batch[3][3, -1]) == T + 1


@pytest.mark.slow
def test_neuromhe_with_an_untrained_net_is_the_fixed_mhe(flights):
    wm = WeightMap(horizon=N)
    net = WeightNet(jax.random.PRNGKey(0), np.asarray(THETA_CONST), wm, init_scale=0.0)
    est = NeuroMHE(CFG, wm, net)
    meas = jax.tree.map(lambda a: a[:41], flights[0].meas)

    @quick_jit
    def run(est, meas):
        def body(state, m):
            theta = est.theta(state, m)
            state, F, tau = est.update(state, m, None)
            return state, (F, theta)

        return jax.lax.scan(body, est.init(jax.tree.map(lambda a: a[0], meas)), meas)[1]

    F, theta = run(est, meas)
    np.testing.assert_allclose(theta, jnp.broadcast_to(THETA_CONST, theta.shape), rtol=1e-10)
    x_new = run_flight(meas, THETA_CONST)[1][0]
    np.testing.assert_allclose(F, x_new[:, 3:6], rtol=1e-6, atol=1e-9)


def test_construction_checks():
    with pytest.raises(ValueError, match=r"theta\[20\] \(Q\[df_y\]\) = -1.0"):
        FixedWeightMHE(CFG, THETA.at[20].set(-1.0))
    with pytest.raises(ValueError, match="horizon = 5 differs"):
        NeuroMHE(CFG, WeightMap(horizon=5), lambda f: jnp.zeros(25))
    with pytest.raises(ValueError, match=r"shape \(12,\)"):
        mhe_init(CFG, jnp.zeros(3))
    meas0 = DownlinkMeas(jnp.array([1.0, 2.0, jnp.nan]), jnp.ones(3), jnp.array([1.0, 0, 0, 0]),
                         jnp.asarray(0.0), jnp.zeros(3), jnp.asarray(False))
    np.testing.assert_array_equal(initial_guess(meas0), np.r_[1, 2, 0, 0, 0, 0, 1, 1, 1, 0, 0, 0])
    assert eqx.is_array(FixedWeightMHE(CFG).theta)
