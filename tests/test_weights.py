"""The 25 weights: raw map, per-sample schedule, validation at the boundary, floors inside jit."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cnmhe.estimation._weights import (
    EPS,
    G_MIN,
    I_GQ,
    I_GR,
    I_P,
    I_Q,
    I_R,
    R11,
    THETA_NAMES,
    FixedWeights,
    WeightMap,
    check_theta,
    default_theta,
    raw_from_theta,
    schedule_jacobian,
    theta_from_raw,
    weight_schedule,
)

schedule = jax.jit(weight_schedule, static_argnums=(1, 2, 3))


def test_layout_names():
    assert len(THETA_NAMES) == 25
    assert THETA_NAMES[I_GR] == "gamma_r" and THETA_NAMES[I_GQ] == "gamma_q"
    assert THETA_NAMES[13] == "R[v_y]" and THETA_NAMES[24] == "Q[dt_z]"
    assert THETA_NAMES[9] == "P[dt_x]"


def test_schedule_exponents_count_from_the_newest_sample():
    theta = jnp.asarray(default_theta()).at[I_GR].set(0.5).at[I_GQ].set(0.25)
    N = 4
    w = schedule(theta, N, R11, EPS)
    assert w.R.shape == (N + 1, 6) and w.Q.shape == (N, 6)
    R = np.r_[R11, np.asarray(theta[I_R])]
    for k in range(N + 1):  # R_k = R gamma_r^(N - k): the newest (k = N) has exponent 0
        np.testing.assert_allclose(w.R[k], R * 0.5 ** (N - k), rtol=1e-14)
    for k in range(N):  # Q_k = Q gamma_q^(N - 1 - k)
        np.testing.assert_allclose(w.Q[k], np.asarray(theta[I_Q]) * 0.25 ** (N - 1 - k),
                                   rtol=1e-14)
    np.testing.assert_array_equal(w.P, theta[I_P])
    assert float(w.R[N, 0]) == R11  # R_11 is fixed, not a parameter


@given(st.lists(st.floats(-1e3, 1e3), min_size=25, max_size=25))
def test_raw_map_is_always_valid(o):
    theta = np.asarray(theta_from_raw(jnp.asarray(o)))
    check_theta(theta)  # never raises: positive weights, gammas in (0, 1]
    assert np.all(theta[[I_GR, I_GQ]] >= G_MIN) and np.all(theta[[I_GR, I_GQ]] <= 1.0)
    np.testing.assert_allclose(np.delete(theta, [I_GR, I_GQ]),
                               EPS + np.delete(np.asarray(o), [I_GR, I_GQ]) ** 2, rtol=1e-12)


def test_raw_round_trip():
    theta = default_theta()
    np.testing.assert_allclose(theta_from_raw(jnp.asarray(raw_from_theta(theta))), theta,
                               rtol=1e-10)
    wm = WeightMap(eps=1e-3, g_min=0.1, horizon=3)
    np.testing.assert_allclose(wm(jnp.asarray(wm.raw(theta))), theta, rtol=1e-10)


@pytest.mark.parametrize("index, value, match", [
    (0, -1.0, r"theta\[0\] \(P\[v_x\]\) = -1.0: weights must be positive"),
    (14, 0.0, r"theta\[14\] \(R\[v_z\]\) = 0.0: weights must be positive"),
    (22, float("nan"), r"theta\[22\] \(Q\[dt_x\]\) = nan"),
    (12, 1.5, r"theta\[12\] \(gamma_r\) = 1.5: a forgetting factor must lie in \(0, 1\]"),
    (18, 0.0, r"theta\[18\] \(gamma_q\) = 0.0"),
    (5, float("inf"), r"theta\[5\] \(P\[df_z\]\) = inf"),
])
def test_bad_theta_is_named(index, value, match):
    theta = default_theta()
    theta[index] = value
    with pytest.raises(ValueError, match=match):
        check_theta(theta)
    with pytest.raises(ValueError, match=match):
        FixedWeights(theta)


def test_bad_shapes_and_maps():
    with pytest.raises(ValueError, match=r"shape \(25,\)"):
        check_theta(np.ones(24))
    with pytest.raises(ValueError, match="horizon = 0"):
        WeightMap(horizon=0)
    with pytest.raises(ValueError, match="g_min = 1.0"):
        WeightMap(g_min=1.0)
    with pytest.raises(ValueError, match="eps = -1"):
        WeightMap(eps=-1.0)


def test_floor_inside_jit():
    """Inside compiled code nothing is checked, so every weight is floored at eps instead."""
    bad = jnp.asarray(default_theta()).at[0].set(-5.0).at[I_GQ].set(0.0).at[20].set(0.0)
    w = schedule(bad, 10, R11, EPS)
    assert float(w.P[0]) == EPS
    assert float(jnp.min(w.Q)) >= EPS and float(jnp.min(w.R)) >= EPS
    assert np.all(np.isfinite(np.asarray(w.Q)))


def test_fixed_weights_default():
    """The hand-tuned default follows the noise levels it documents (r11 = s / sigma_v^2)."""
    fw = FixedWeights()
    theta = np.asarray(fw(jnp.zeros(6)))
    s = R11 * 0.05**2
    np.testing.assert_allclose(theta[I_R], s / 0.05**2)  # 5 cm/s and 0.05 rad/s: equal weights
    np.testing.assert_allclose(theta[19:22], s * 0.02 / 0.02**2)  # force random walk
    np.testing.assert_allclose(theta[22:25], s * 0.02 / 2e-5**2)  # torque random walk
    np.testing.assert_allclose(theta[3:6], s / 0.01**2)  # prior on the force: 10 mN
    assert 0 < theta[I_GR] < 1 and 0 < theta[I_GQ] < 1
    np.testing.assert_array_equal(fw(jnp.ones(6)), fw(jnp.zeros(6)))  # state-independent


@pytest.mark.parametrize("floored", [False, True])
def test_schedule_jacobian_closed_form(floored):
    theta = jnp.asarray(default_theta()).at[I_GR].set(0.5).at[I_GQ].set(0.3)
    if floored:  # a floored P, a floored gamma and R_k floored by gamma^(N-k)
        theta = theta.at[2].set(-1.0).at[I_GQ].set(0.0).at[14].set(3e-4)
    ref = jax.jacfwd(weight_schedule)(theta, 10, R11, EPS)
    got = jax.jit(schedule_jacobian, static_argnums=(1, 2, 3))(theta, 10, R11, EPS)
    for a, b in zip(got, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-300)
