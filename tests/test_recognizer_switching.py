"""Online context recognition (hysteresis) and the switching bank estimator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.contextual._recognizer import (
    RecognizerConfig,
    drag_coefficient,
    fit_prototypes,
    rec_init,
    rec_step,
    wind_estimate,
    window_force,
)
from cnmhe.contextual._switching import BankEstimator
from cnmhe.dynamics import crazyflie21
from cnmhe.estimation._protocol import DownlinkMeas, FrameInfo
from cnmhe.estimation._weights import WeightMap, default_theta
from cnmhe.learning._nets import ConstantNet
from cnmhe.world import CONTEXTS


@pytest.fixture(scope="module")
def rec():
    return RecognizerConfig.nominal(CONTEXTS, crazyflie21(), dwell=5, margin=0.2, tau=0.1)


def _run(cfg, winds, v=None):
    """Feed a sequence of true winds (drag force of a drone at rest) through the recogniser."""
    c = jnp.asarray(cfg.drag)
    step = jax.jit(lambda st, F: rec_step(cfg, st, jnp.zeros(3), F))
    st, out = rec_init(cfg), []
    for w in winds:
        st = step(st, c * jnp.asarray(w))  # at rest: F = -c (0 - wind) = c wind
        out.append(int(st.current))
    return np.array(out)


def test_wind_estimate_inverts_the_drag_model():
    cfg = RecognizerConfig.nominal(CONTEXTS, crazyflie21())
    c = drag_coefficient(crazyflie21())
    # about 7 mN per m/s near hover horizontally (the notes); vertically the thrust the rotors
    # lose per m/s of axial airspeed, about 25 mN per m/s (the inflow model)
    assert np.all(c[:2] > 5e-3) and np.all(c[:2] < 1e-2)
    assert 0.02 < c[2] < 0.03
    v, wind = np.array([0.3, 0.0, 0.1]), np.array([-2.0, 0.5, 0.0])
    F = -c * (v - wind)
    np.testing.assert_allclose(wind_estimate(cfg, v, F), wind, atol=1e-12)


@pytest.mark.slow
def test_every_nominal_context_is_recognised(rec):
    for ctx in CONTEXTS:
        w = np.asarray(ctx.wind_dir_w) * ctx.speed
        got = _run(rec, [w] * 60)
        assert got[-1] == ctx.index, (ctx.name, got[-1])


def test_hysteresis_switches_once_after_the_dwell_and_does_not_chatter(rec):
    hw = np.asarray(CONTEXTS[[c.name for c in CONTEXTS].index("headwind_high")].wind_dir_w) * 4.0
    rng = np.random.default_rng(0)
    winds = [np.zeros(3)] * 30 + [hw + 0.3 * rng.standard_normal(3) for _ in range(80)]
    got = _run(rec, winds)
    switches = np.flatnonzero(np.diff(got))
    assert len(switches) <= 2  # calm -> (maybe low) -> high, never back and forth
    assert got[-1] == [c.name for c in CONTEXTS].index("headwind_high")
    assert switches[0] >= 30 + rec.dwell - 1  # not before the wind has lasted the dwell


def test_fit_prototypes_is_the_mean_inside_the_jet():
    w1 = np.r_[np.zeros((10, 3)), np.tile([1.0, 2.0, 0.0], (20, 1))]
    true = np.r_[np.zeros((10, 3)), np.tile([1.0, 2.0, 0.0], (20, 1))]
    protos = fit_prototypes([w1, np.zeros((5, 3))], [3, 0], 4, true_wind=[true, np.zeros((5, 3))],
                            fallback=np.full((4, 3), 9.0))
    np.testing.assert_allclose(protos[3], [1.0, 2.0, 0.0])
    np.testing.assert_allclose(protos[0], 0.0)
    np.testing.assert_allclose(protos[1], 9.0)  # no data: the fallback


def test_bad_recognizer_config():
    with pytest.raises(ValueError, match="prototypes"):
        RecognizerConfig(jnp.zeros((1, 3)), jnp.ones(3))


def _nets():
    wm = WeightMap()
    th = default_theta()
    scale = tuple(np.maximum(np.abs(wm.raw(th)), 1.0).tolist())
    a = ConstantNet(jnp.asarray(wm.raw(th) / np.asarray(scale)), scale)
    th2 = th.copy()
    th2[19:25] *= 100.0  # a much stiffer disturbance model: a different estimate
    b = ConstantNet(jnp.asarray(wm.raw(th2) / np.asarray(scale)), scale)
    return a, b


def _packets(T):
    rng = np.random.default_rng(1)
    return [DownlinkMeas(jnp.asarray(0.02 * rng.standard_normal(3)), jnp.zeros(3),
                         jnp.array([1.0, 0, 0, 0]), jnp.asarray(0.27), jnp.zeros(3),
                         jnp.asarray(True)) for _ in range(T)]


def _info(ctx):
    z = jnp.zeros(3)
    return FrameInfo(jnp.asarray(0.0), z, z, z, z, z, jnp.asarray(ctx, jnp.int32))


@pytest.mark.slow
def test_oracle_switches_models_without_resetting_the_window():
    a, b = _nets()
    rec = RecognizerConfig.nominal(CONTEXTS, crazyflie21())
    best = np.zeros(13, np.int32)
    best[6] = 1  # context 6 -> model b
    bank = BankEstimator.from_nets([a, b], best, rec, mode="oracle")
    only_a = BankEstimator.from_nets([a, b], np.zeros(13, np.int32), rec, mode="oracle")
    step = jax.jit(lambda e, s, m, i: e.update(s, m, i))
    sa, sb = bank.init(), only_a.init()
    packets = _packets(30)
    for k, m in enumerate(packets):
        ctx = 6 if k >= 20 else 0
        sb_, F_b, _ = step(only_a, sb, m, _info(ctx))
        sa, F_a, _ = step(bank, sa, m, _info(ctx))
        sb = sb_
        if k < 20:
            np.testing.assert_allclose(F_a, F_b, atol=1e-15)  # same model so far
        assert int(bank.tag(sa)) == ctx
    assert int(sa.model) == 1 and not np.allclose(F_a, F_b)
    # the window carried on: 30 packets seen, not restarted at the switch
    assert int(sa.mhe.step) == 30


@pytest.mark.slow
def test_single_mode_always_uses_the_one_model():
    a, b = _nets()
    rec = RecognizerConfig.nominal(CONTEXTS, crazyflie21())
    bank = BankEstimator.from_nets([b, a], np.ones(13, np.int32), rec, mode="single")
    s = bank.init()
    s, _, _ = jax.jit(lambda st, m, i: bank.update(st, m, i))(s, _packets(1)[0], _info(6))
    assert int(s.model) == 1


def test_bank_errors():
    a, _ = _nets()
    rec = RecognizerConfig.nominal(CONTEXTS, crazyflie21())
    with pytest.raises(ValueError, match="mode"):
        BankEstimator.from_nets([a], np.zeros(13, np.int32), rec, mode="psychic")
    with pytest.raises(ValueError, match="do not fit"):
        BankEstimator.from_nets([a], np.full(13, 2, np.int32), rec)
    with pytest.raises(ValueError, match="at least one"):
        BankEstimator.from_nets([], np.zeros(13, np.int32), rec)


def test_window_force_recovers_a_constant_disturbance_from_simulated_kinematics():
    """Integrate the MHE's translational model exactly (v_{k+1} = v_k + dt (f_{k+1} R_k e3 / m
    - g e3 + F / m)) with a tumbling attitude and varying thrust: the window's mean residual is
    that F to rounding; a masked packet makes it not ok."""
    from cnmhe.dynamics import GRAVITY, quat_to_rot

    m, dt, n = 0.0337, 0.02, 10
    F = jnp.array([0.012, -0.007, 0.004])
    t = jnp.arange(n + 1) * dt
    half = 0.5 * jnp.stack([0.3 * t, -0.2 * t, 0.5 * t], -1)  # small rotation vectors / 2
    ang = jnp.linalg.norm(half, axis=-1, keepdims=True)
    q = jnp.concatenate([jnp.cos(ang), jnp.sin(ang) * half / jnp.maximum(ang, 1e-12)], -1)
    q = q.at[3].multiply(-1.0)  # the sign flip of one quaternion must not matter
    f = 0.33 + 0.02 * jnp.sin(7 * t)
    v = [jnp.array([0.1, 0.0, -0.05])]
    for k in range(n):
        q0, q1 = q[k], q[k + 1] * jnp.sign(jnp.dot(q[k], q[k + 1]))
        R = quat_to_rot((q0 + q1) / jnp.linalg.norm(q0 + q1))
        acc = f[k + 1] * R[:, 2] / m - jnp.array([0.0, 0.0, GRAVITY]) + F / m
        v.append(v[-1] + dt * acc)
    v = jnp.stack(v)
    est, ok = window_force(m, dt, v, f, q, jnp.ones(n + 1))
    assert bool(ok)
    np.testing.assert_allclose(est, F, atol=1e-12)
    _, ok = window_force(m, dt, v, f, q, jnp.ones(n + 1).at[4].set(0.0))
    assert not bool(ok)


def test_bank_recognise_from_is_checked():
    wm = WeightMap()
    net = ConstantNet(jnp.zeros(25), tuple([1.0] * 25))
    rec = RecognizerConfig.nominal(CONTEXTS, crazyflie21())
    with pytest.raises(ValueError, match="recognise_from"):
        BankEstimator.from_nets([net], np.zeros(13, np.int32), rec, weightmap=wm,
                                recognise_from="imu")
