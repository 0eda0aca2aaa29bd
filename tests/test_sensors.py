"""Sensor suite: latency, sample-and-hold, flags, noise statistics, ideal sensors, batching."""

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.dynamics import quat_conj, quat_exp, quat_log, quat_mul
from cnmhe.sim._plant import PlantState
from cnmhe.sim._sensors import CameraSettings, SensorConfig, sensors_init, sensors_step

ZERO_NOISE: dict[str, Any] = dict(pos_std=0.0, vel_std=0.0, att_std=0.0, gyro_std=0.0)


@jax.jit
def run(cfg, states, noise):
    """Sensors over a sequence of true states (leading axis = ticks 0, 1, ...)."""
    buf = sensors_init(cfg, jax.tree.map(lambda x: x[0], states))

    def body(buf, xs):
        s, n, tick = xs
        return sensors_step(cfg, buf, s, tick, n)

    ticks = jnp.arange(noise.shape[0], dtype=jnp.int32)
    return jax.lax.scan(body, buf, (states, noise, ticks))[1]


def ramp_states(T):
    """Truth that changes every tick, so each reading reveals which tick it came from."""
    t = np.arange(T, dtype=float)[:, None]
    return PlantState(jnp.asarray(t * [1.0, 2.0, 3.0]), jnp.asarray(t * [-1.0, 0.5, 2.0]),
                      quat_exp(jnp.asarray(t * [0.0, 0.0, 0.01])),
                      jnp.asarray(t * [0.1, 0.2, -0.3]), jnp.zeros((T, 4)))


def step_states(T, t_step):
    """Truth constant at zero, then a step change at tick t_step."""
    on = (np.arange(T) >= t_step).astype(float)[:, None]
    return PlantState(jnp.asarray(on * [1.0, 2.0, 3.0]), jnp.asarray(on * [1.0, 0.0, 0.0]),
                      quat_exp(jnp.asarray(on * [0.0, 0.0, 0.5])), jnp.asarray(on * [0, 0, 1.0]),
                      jnp.zeros((T, 4)))


def test_ideal_sensors_return_the_truth():
    T = 12
    states = ramp_states(T)
    r = run(SensorConfig.ideal(), states, jnp.ones((T, 12)))  # noise must be ignored (std 0)
    np.testing.assert_array_equal(r.p_w, states.p_w)
    np.testing.assert_array_equal(r.v_w, states.v_w)
    np.testing.assert_array_equal(r.q_wb, states.q_wb)
    np.testing.assert_array_equal(r.gyro_b, states.omega_b)
    assert np.all(r.new_p) and np.all(r.new_v) and np.all(r.new_q) and np.all(r.new_gyro)


def test_latency_delays_a_step_change_by_exactly_the_latency():
    cfg = SensorConfig(**ZERO_NOISE, pos_period=1, vel_period=1, att_period=1,
                       pos_latency=5, vel_latency=2, att_latency=3, gyro_latency=1)
    T, t_step = 20, 8
    r = run(cfg, step_states(T, t_step), jnp.zeros((T, 12)))
    changed = lambda x: np.flatnonzero(np.abs(np.asarray(x) - np.asarray(x)[0]).max(-1) > 0)[0]
    assert changed(r.p_w) == t_step + 5
    assert changed(r.v_w) == t_step + 2
    assert changed(r.q_wb) == t_step + 3
    assert changed(r.gyro_b) == t_step + 1


def _expected(truth, latency, period):
    """Reference sample-and-hold with delay, written as plain Python over ticks."""
    truth = np.asarray(truth)
    held, vals, flags = truth[0], [], []
    for t in range(len(truth)):
        new = t >= latency and (t - latency) % period == 0
        if new:
            held = truth[t - latency]
        vals.append(held)
        flags.append(new)
    return np.array(vals), np.array(flags)


def test_rate_holds_values_and_raises_flags_on_the_right_ticks():
    cfg = SensorConfig(**ZERO_NOISE)  # default rates and latencies
    assert (cfg.pos_period, cfg.pos_latency, cfg.att_period, cfg.att_latency) == (5, 5, 2, 1)
    T = 40
    states = ramp_states(T)
    r = run(cfg, states, jnp.zeros((T, 12)))
    for got, flag, truth, lat, per in [
        (r.p_w, r.new_p, states.p_w, cfg.pos_latency, cfg.pos_period),
        (r.v_w, r.new_v, states.v_w, cfg.vel_latency, cfg.vel_period),
        (r.q_wb, r.new_q, states.q_wb, cfg.att_latency, cfg.att_period),
        (r.gyro_b, r.new_gyro, states.omega_b, cfg.gyro_latency, cfg.gyro_period),
    ]:
        vals, flags = _expected(truth, lat, per)
        np.testing.assert_array_equal(flag, flags)
        np.testing.assert_allclose(got, vals, rtol=0, atol=1e-15)
    # The position flag is up at 100 Hz, from the first arrival at tick 5 (10 ms) on.
    np.testing.assert_array_equal(np.flatnonzero(r.new_p), np.arange(5, T, 5))


@pytest.mark.slow
def test_noise_has_the_configured_std():
    cfg = SensorConfig(pos_period=1, vel_period=1, att_period=1,
                       pos_latency=0, vel_latency=0, att_latency=0)
    T = 4000
    truth = PlantState(jnp.tile(jnp.array([0.5, -1.0, 1.0]), (T, 1)),
                       jnp.tile(jnp.array([0.2, 0.0, -0.1]), (T, 1)),
                       jnp.tile(quat_exp(jnp.array([0.3, -0.2, 1.0])), (T, 1)),
                       jnp.tile(jnp.array([1.0, 2.0, 3.0]), (T, 1)), jnp.zeros((T, 4)))
    noise = jax.random.normal(jax.random.key(0), (T, 12))
    r = run(cfg, truth, noise)
    att_err = quat_log(quat_mul(quat_conj(truth.q_wb), r.q_wb))  # body-frame perturbation
    np.testing.assert_allclose(jnp.linalg.norm(r.q_wb, axis=-1), 1.0, atol=1e-14)
    for err, std in [(r.p_w - truth.p_w, cfg.pos_std), (r.v_w - truth.v_w, cfg.vel_std),
                     (att_err, cfg.att_std), (r.gyro_b - truth.omega_b, cfg.gyro_std)]:
        err = np.asarray(err)
        # 12000 samples: the sample std is within about 1 % (one sigma) of the true one.
        assert np.std(err) == pytest.approx(float(std), rel=0.04)
        assert abs(np.mean(err)) < 4 * float(std) / np.sqrt(err.size)


@pytest.mark.slow
def test_sensors_vmap_over_flights_and_noise_levels():
    B, T = 3, 10
    stds = jnp.array([0.0, 0.01, 0.1])
    cfgs = jax.vmap(lambda s: SensorConfig(pos_std=s, vel_std=s, att_std=s, gyro_std=s))(stds)
    states = jax.tree.map(lambda x: jnp.stack([x, 2 * x, -x]), ramp_states(T))
    noise = jax.random.normal(jax.random.key(1), (B, T, 12))
    batched = jax.vmap(run)(cfgs, states, noise)
    for i in range(B):
        cfg_i = SensorConfig(pos_std=float(stds[i]), vel_std=float(stds[i]),
                             att_std=float(stds[i]), gyro_std=float(stds[i]))
        single = run(cfg_i, jax.tree.map(lambda x, i=i: x[i], states), noise[i])
        for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(single), strict=True):
            np.testing.assert_allclose(a[i], b, rtol=1e-13, atol=1e-15)


@pytest.mark.parametrize("field, value, match", [
    ("pos_std", -0.1, "pos_std"), ("gyro_std", float("nan"), "gyro_std"),
    ("vel_period", 0, "vel_period"), ("att_latency", -1, "att_latency"),
    ("pos_latency", 1.5, "pos_latency"), ("gyro_period", True, "gyro_period"),
])
def test_config_rejects_bad_values(field, value, match):
    with pytest.raises(ValueError, match=match):
        SensorConfig(**{field: value})


def test_buffer_length_is_max_latency_plus_one():
    assert SensorConfig().buffer_length == 6
    assert SensorConfig.ideal().buffer_length == 1
    buf = sensors_init(SensorConfig(), jax.tree.map(lambda x: x[0], ramp_states(1)))
    assert buf.p_w.shape == (6, 3) and buf.q_wb.shape == (6, 4)


def test_camera_settings_give_the_paper_sensing_on_the_tick_clock():
    """30 fps camera 0.1 s late (x, y), ToF z 25 ms late fused with its frame, flow 100 Hz."""
    cfg = dataclasses.replace(CameraSettings().sensor_config(0.002), **ZERO_NOISE)
    assert (cfg.pos_period, cfg.pos_latency, cfg.pos_latency_z) == (17, 50, 13)
    assert (cfg.vel_period, cfg.vel_latency) == (5, 3)
    T = 120
    states = ramp_states(T)
    r = run(cfg, states, jnp.zeros((T, 12)))
    xy, flags = _expected(np.asarray(states.p_w)[:, :2], 50, 17)
    np.testing.assert_array_equal(np.flatnonzero(r.new_p), [50, 67, 84, 101, 118])
    np.testing.assert_array_equal(r.new_p, flags)
    np.testing.assert_allclose(r.p_w[:, :2], xy, rtol=0, atol=1e-15)
    # z is the ToF's reading of 13 ticks before each camera frame's arrival
    z_at = np.asarray(states.p_w)[np.flatnonzero(flags) - 13, 2]
    np.testing.assert_allclose(np.asarray(r.p_w)[flags, 2], z_at, rtol=0, atol=1e-15)
    v, vflags = _expected(states.v_w, 3, 5)
    np.testing.assert_array_equal(r.new_v, vflags)
    np.testing.assert_allclose(r.v_w, v, rtol=0, atol=1e-15)
    assert cfg.buffer_length == 51


def test_position_noise_per_axis():
    std = np.array([0.003, 0.003, 0.025])
    cfg = SensorConfig(pos_std=std, pos_period=1, pos_latency=0)
    T = 6000
    truth = PlantState(jnp.tile(jnp.array([0.5, -1.0, 1.0]), (T, 1)), jnp.zeros((T, 3)),
                       jnp.tile(jnp.array([1.0, 0, 0, 0]), (T, 1)), jnp.zeros((T, 3)),
                       jnp.zeros((T, 4)))
    r = run(cfg, truth, jax.random.normal(jax.random.key(3), (T, 12)))
    np.testing.assert_allclose(np.std(np.asarray(r.p_w - truth.p_w), axis=0), std, rtol=0.04)


def test_camera_settings_and_z_latency_reject_bad_values():
    with pytest.raises(ValueError, match="pos_latency_z"):
        SensorConfig(pos_latency_z=-1)
    with pytest.raises(ValueError, match="pos_std"):
        SensorConfig(pos_std=np.ones(2))
    with pytest.raises(ValueError, match="camera_rate_hz"):
        CameraSettings(camera_rate_hz=0.0)
    with pytest.raises(ValueError, match="z_source"):
        CameraSettings(z_source="sonar")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="camera_latency_s"):
        CameraSettings(camera_latency_s=-0.1)
    ekf = CameraSettings().ekf_config()
    assert (ekf.pos_std, ekf.vel_std) == (0.003, 0.3)
