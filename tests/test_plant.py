"""The plant against hand-derived answers, invariants and the order of its integrator."""

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.dynamics import GRAVITY, RotorGeometry, crazyflie21, quat_exp, quat_to_rot
from cnmhe.sim._plant import (
    PlantState,
    hover_state,
    hub_positions_w,
    plant_derivative,
    plant_output,
    plant_step,
)

NO_WIND = jnp.zeros((4, 3))
DT = 0.002  # 500 Hz


def _roll(params, geom, state, cmd, wind, dt, n, ground):
    body = lambda i, s: plant_step(params, geom, s, cmd, wind, dt, ground_contact=ground)[0]
    return jax.lax.fori_loop(0, n, body, state)


# dt and n are traced, so each (vehicle structure, ground) pair compiles once for all tests.
roll = jax.jit(_roll, static_argnames="ground")


@pytest.fixture(scope="module")
def cf():
    p = crazyflie21()
    return p, RotorGeometry.from_params(p)


@pytest.fixture(scope="module")
def cfd():
    """Crazyflie with the "drag" aerodynamic model: thrust k_thrust Omega^2 and rotor drag only."""
    p = dataclasses.replace(crazyflie21(), aero_model="drag")
    return p, RotorGeometry.from_params(p)


@pytest.fixture(scope="module")
def cf0():
    """Crazyflie whose rotors may stop (thrust_min = 0): free fall and free rotation."""
    p = dataclasses.replace(crazyflie21(), thrust_min=0.0)
    return p, RotorGeometry.from_params(p)


def _state(p, v, phi, omega, rotors):
    f = lambda x: jnp.asarray(x, dtype=float)
    return PlantState(f(p), f(v), quat_exp(f(phi)), f(omega), f(rotors))


def test_hover_thrust_is_the_weight_and_the_drone_stays_put(cf):
    params, geom = cf
    s0 = hover_state(params, (0.3, -0.2, 1.0))
    out = plant_output(params, geom, s0, NO_WIND)
    assert float(out.thrusts.sum()) == pytest.approx(params.mass * GRAVITY, rel=1e-13)
    d = plant_derivative(params, geom, s0, s0.rotor_speed, NO_WIND)
    np.testing.assert_allclose(d.v_w, 0.0, atol=1e-12)
    np.testing.assert_allclose(d.omega_b, 0.0, atol=1e-12)
    np.testing.assert_allclose(d.rotor_speed, 0.0, atol=1e-12)
    s1 = roll(params, geom, s0, s0.rotor_speed, NO_WIND, DT, 500, ground=False)
    np.testing.assert_allclose(s1.p_w, s0.p_w, atol=1e-9)
    np.testing.assert_allclose(s1.q_wb, s0.q_wb, atol=1e-9)


def test_zero_rotor_speed_is_free_fall(cf0):
    params, geom = cf0
    s0 = _state([1.0, 2.0, 10.0], [0, 0, 0], [0.1, -0.2, 0.3], [0, 0, 0], [0, 0, 0, 0])
    t = 500 * DT
    s1 = roll(params, geom, s0, jnp.zeros(4), NO_WIND, DT, 500, ground=False)
    # RK4 integrates the quadratic z(t) exactly: only rounding remains.
    np.testing.assert_allclose(s1.p_w, [1.0, 2.0, 10.0 - 0.5 * GRAVITY * t**2], atol=1e-10)
    np.testing.assert_allclose(s1.v_w, [0.0, 0.0, -GRAVITY * t], atol=1e-10)
    np.testing.assert_allclose(s1.q_wb, s0.q_wb, atol=1e-14)


@pytest.mark.parametrize("layout", ["x", "plus"])
def test_differential_spin_is_a_pure_yaw_torque(layout):
    params = crazyflie21(layout)
    geom = RotorGeometry.from_params(params)
    T0, dT = params.hover_thrust / 4, 0.01
    thrusts = T0 + dT * np.asarray(geom.spins)  # counter-clockwise rotors up, clockwise down
    rotors = jnp.sqrt(jnp.asarray(thrusts) / params.k_thrust)
    s = _state([0, 0, 1], [0, 0, 0], [0, 0, 0], [0, 0, 0], rotors)
    d = plant_derivative(params, geom, s, rotors, NO_WIND)
    # Two rotors of each spin: Mz = -c_tau sum s_i T_i = -4 c_tau dT.
    Mz = -4.0 * params.c_tau * dT
    assert float(d.omega_b[2]) == pytest.approx(Mz / float(params.inertia[2]), rel=1e-12)
    np.testing.assert_allclose(d.omega_b[:2], 0.0, atol=1e-10)
    np.testing.assert_allclose(d.v_w, 0.0, atol=1e-12)  # same collective thrust as hover


def test_drag_opposes_the_airspeed(cfd):
    params, geom = cfd
    s = hover_state(params, (0, 0, 1))
    wind = jnp.tile(jnp.array([3.0, 0.0, 0.0]), (4, 1))  # air moving towards +x
    out = plant_output(params, geom, s, wind)
    v_air = -wind[0]  # drone at rest
    assert float(out.F_aero_w[0]) > 0  # the wind pushes the drone along +x
    assert float(out.F_aero_w @ v_air) < 0
    K, sum_omega = np.asarray(params.drag), float(s.rotor_speed.sum())
    np.testing.assert_allclose(out.F_aero_w, K * sum_omega * v_air, rtol=1e-12)
    np.testing.assert_allclose(out.tau_aero_b, 0.0, atol=1e-18)  # hubs symmetric about the CoM


def test_drag_for_uniform_wind_at_any_attitude(cfd):
    params, geom = cfd
    rng = np.random.default_rng(0)
    K = np.asarray(params.drag)
    for _ in range(5):
        rotors = rng.uniform(1500, 2500, 4)
        s = _state([0, 0, 1], rng.normal(size=3), rng.normal(size=3), [0, 0, 0], rotors)
        wind = rng.normal(size=3) * 3
        out = plant_output(params, geom, s, jnp.tile(wind, (4, 1)))
        R = np.asarray(quat_to_rot(s.q_wb))
        v_air_b = R.T @ (np.asarray(s.v_w) - wind)
        np.testing.assert_allclose(out.F_aero_w, R @ (K * rotors.sum() * v_air_b), rtol=1e-12)
        assert float(out.F_aero_w @ (R @ v_air_b)) < 0


def test_rotor_drag_damps_yaw_rate(cfd):
    """Spinning about z with no wind: hub airspeed omega x r_i gives tau_z = 4 K_xy Omega d^2 wz."""
    params, geom = cfd
    Omega, wz = 2000.0, 3.0
    s = _state([0, 0, 1], [0, 0, 0], [0, 0, 0], [0, 0, wz], [Omega] * 4)
    out = plant_output(params, geom, s, NO_WIND)
    expected = 4 * float(params.drag[0]) * Omega * params.arm_length**2 * wz
    np.testing.assert_allclose(out.tau_aero_b, [0, 0, expected], rtol=1e-12, atol=1e-20)
    np.testing.assert_allclose(out.F_aero_w, 0.0, atol=1e-18)


def test_wind_on_one_hub_acts_at_that_hub(cfd):
    """Wind at hub 0 only (drone at rest, level): F_0 = K Omega_0 (-wind), tau = r_0 x F_0."""
    params, geom = cfd
    s = hover_state(params, (0, 0, 1))
    wind = jnp.zeros((4, 3)).at[0].set(jnp.array([1.0, 2.0, -0.5]))
    out = plant_output(params, geom, s, wind)
    F0 = np.asarray(params.drag) * float(s.rotor_speed[0]) * -np.asarray(wind[0])
    np.testing.assert_allclose(out.F_aero_w, F0, rtol=1e-12)
    np.testing.assert_allclose(out.tau_aero_b, np.cross(np.asarray(geom.hubs_b[0]), F0),
                               rtol=1e-12)


def test_motor_lag_reaches_63_percent_in_tau(cf):
    params, geom = cf
    assert params.tau_motor / DT == pytest.approx(25)
    a, b = 1500.0, 2500.0
    s0 = _state([0, 0, 5], [0, 0, 0], [0, 0, 0], [0, 0, 0], [a] * 4)
    s1 = roll(params, geom, s0, jnp.full(4, b), NO_WIND, DT, 25, ground=False)
    np.testing.assert_allclose((s1.rotor_speed - a) / (b - a), 1 - np.exp(-1), rtol=1e-7)


def test_rotor_speeds_stay_within_limits(cf):
    params, geom = cf
    s0 = hover_state(params, (0, 0, 5))
    cmd = jnp.array([1e5, 0.0, 1e5, 0.0])
    d = plant_derivative(params, geom, s0, cmd, NO_WIND)
    clipped = np.array([params.omega_max, params.omega_min] * 2)
    np.testing.assert_allclose(d.rotor_speed, (clipped - s0.rotor_speed) / params.tau_motor)
    s1 = roll(params, geom, s0, cmd, NO_WIND, DT, 200, ground=False)
    assert np.all(s1.rotor_speed <= params.omega_max) and np.all(s1.rotor_speed >= params.omega_min)


def _flat(s):
    # Rotor speeds in krad/s so that every component has a similar scale.
    return np.concatenate([s.p_w, s.v_w, s.q_wb, s.omega_b, s.rotor_speed / 1e3])


def test_rk4_is_fourth_order(cf):
    params, geom = cf
    s0 = _state([0, 0, 5], [1.0, -0.5, 0.3], [0.3, -0.2, 0.5], [2.0, -3.0, 1.5],
                [1800, 2000, 1900, 2100])
    cmd = jnp.array([2300.0, 1700.0, 2200.0, 1600.0])
    wind = jnp.array([[2.0, 0, 0], [1.5, 0.5, 0], [2.5, 0, -0.5], [1.0, 0, 0.3]])
    T = 0.256
    ref = _flat(roll(params, geom, s0, cmd, wind, T / 1024, 1024, ground=False))
    dts = np.array([T / 16, T / 32, T / 64, T / 128])
    errs = [np.linalg.norm(_flat(roll(params, geom, s0, cmd, wind, h, round(T / h),
                                      ground=False)) - ref) for h in dts]
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert 3.7 < slope < 4.3, (slope, errs)


def test_torque_free_rotation_conserves_energy_and_momentum(cf0):
    params, geom = cf0
    # A clearly asymmetric body spun near its unstable intermediate axis: a real tumble.
    params = eqx.tree_at(lambda p: p.inertia, params, jnp.array([1.0e-5, 2.0e-5, 3.0e-5]))
    s0 = _state([0, 0, 50], [0, 0, 0], [0.2, 0.1, -0.3], [0.1, 5.0, 0.2], [0, 0, 0, 0])
    I = np.asarray(params.inertia)

    def invariants(s):
        w = np.asarray(s.omega_b)
        return 0.5 * np.sum(I * w * w), np.asarray(quat_to_rot(s.q_wb)) @ (I * w)

    E0, L0 = invariants(s0)
    s1 = roll(params, geom, s0, jnp.zeros(4), NO_WIND, DT, 1000, ground=False)
    E1, L1 = invariants(s1)
    assert abs(np.asarray(s1.omega_b) - np.asarray(s0.omega_b)).max() > 1.0  # it did tumble
    assert E1 == pytest.approx(E0, rel=1e-7)
    np.testing.assert_allclose(L1, L0, rtol=0, atol=1e-7 * np.linalg.norm(L0))
    assert float(jnp.linalg.norm(s1.q_wb)) == pytest.approx(1.0, abs=1e-14)


def test_landing_pad_holds_a_drone_at_idle(cf):
    params, geom = cf
    s0 = hover_state(params)  # on the pad
    idle = jnp.full(4, params.omega_min)
    s1 = roll(params, geom, s0, idle, NO_WIND, DT, 250, ground=True)
    assert float(s1.p_w[2]) == 0.0 and float(s1.v_w[2]) == 0.0
    # Rounding in the hub positions leaves a ~1e-20 N m moment: drift stays at that level.
    np.testing.assert_allclose(s1.p_w, 0.0, atol=1e-15)
    np.testing.assert_allclose(s1.v_w, 0.0, atol=1e-15)


def test_landing_pad_stops_a_falling_drone(cf):
    params, geom = cf
    s0 = _state([0, 0, 0.01], [1.0, 0.5, -1.0], [0, 0, 0], [0.5, -0.5, 1.0], [0] * 4)
    s1 = roll(params, geom, s0, jnp.zeros(4), NO_WIND, DT, 50, ground=True)
    assert float(s1.p_w[2]) == 0.0
    np.testing.assert_array_equal(s1.v_w, 0.0)
    np.testing.assert_array_equal(s1.omega_b, 0.0)


def test_drone_lifts_off_the_pad(cf):
    params, geom = cf
    s0 = hover_state(params)
    s1 = roll(params, geom, s0, 1.2 * s0.rotor_speed, NO_WIND, DT, 250, ground=True)
    assert float(s1.p_w[2]) > 0.05 and float(s1.v_w[2]) > 0.0


def test_hub_positions_follow_pose(cf):
    params, geom = cf
    s = _state([1.0, 2.0, 3.0], [0, 0, 0], [0, 0, np.pi / 2], [0, 0, 0], [0] * 4)
    a = params.arm_length / np.sqrt(2)
    hubs = hub_positions_w(geom, s)
    # Rotor 1 is front-right (a, -a) in the body; after a 90 degree yaw it points to (a, a).
    np.testing.assert_allclose(hubs[0], [1 + a, 2 + a, 3.0], atol=1e-15)
    np.testing.assert_allclose(hubs, np.asarray(s.p_w) + np.asarray(geom.hubs_b)
                               @ np.asarray(quat_to_rot(s.q_wb)).T, atol=1e-15)


@pytest.mark.slow
def test_step_output_is_taken_at_the_start_and_step_vmaps(cf):
    params, geom = cf
    rng = np.random.default_rng(1)
    B = 6
    states = PlantState(
        jnp.asarray(rng.normal(size=(B, 3)) + [0, 0, 2]), jnp.asarray(rng.normal(size=(B, 3))),
        quat_exp(jnp.asarray(rng.normal(size=(B, 3)))), jnp.asarray(rng.normal(size=(B, 3))),
        jnp.asarray(rng.uniform(1000, 2500, (B, 4))))
    cmds = jnp.asarray(rng.uniform(1000, 2500, (B, 4)))
    winds = jnp.asarray(rng.normal(size=(B, 4, 3)))
    traces = []

    def step(s, c, w):
        traces.append(1)  # runs once per trace, not per call
        return plant_step(params, geom, s, c, w, DT)

    batched = jax.jit(jax.vmap(step))
    new_b, out_b = batched(states, cmds, winds)
    batched(states, cmds + 1.0, winds)
    assert len(traces) == 1  # the second call reuses the compiled step
    for i in range(B):
        s_i = jax.tree.map(lambda x, i=i: x[i], states)
        new_i, out_i = plant_step(params, geom, s_i, cmds[i], winds[i], DT)
        for a, b in zip(jax.tree.leaves((new_b, out_b)), jax.tree.leaves((new_i, out_i)),
                        strict=True):
            np.testing.assert_allclose(a[i], b, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(out_i.F_aero_w,
                                   plant_output(params, geom, s_i, winds[i]).F_aero_w, rtol=1e-14)


def _derivative_before_inflow(params, geom, state, cmd, wind):
    """The plant's derivative as it was before the inflow model (the "drag" model's reference)."""
    R_wb = quat_to_rot(state.q_wb)
    Omega = state.rotor_speed
    thrusts = params.k_thrust * Omega**2
    v_air_b = (state.v_w - wind) @ R_wb + jnp.cross(state.omega_b, geom.hubs_b)
    F_drag_b = params.drag * Omega[:, None] * v_air_b
    F_thrust_b = thrusts[:, None] * jnp.array([0.0, 0.0, 1.0])
    F_aero_b = F_drag_b.sum(0)
    tau = jnp.cross(geom.hubs_b, F_drag_b).sum(0)
    M_thrust = jnp.cross(geom.hubs_b, F_thrust_b).sum(0)
    M_yaw = jnp.array([0.0, 0.0, 1.0]) * (-params.c_tau * jnp.sum(geom.spins * thrusts))
    dv = R_wb @ (F_thrust_b.sum(0) + F_aero_b) / params.mass - jnp.array([0.0, 0.0, GRAVITY])
    M = M_thrust + M_yaw + tau - jnp.cross(state.omega_b, params.inertia * state.omega_b)
    return dv, M / params.inertia, R_wb @ F_aero_b, tau, thrusts


def test_drag_model_is_the_plant_before_the_inflow_model_bit_for_bit(cfd):
    params, geom = cfd
    rng = np.random.default_rng(3)
    new = jax.jit(lambda s, c, w: (plant_derivative(params, geom, s, c, w),
                                   plant_output(params, geom, s, w)))
    old = jax.jit(lambda s, c, w: _derivative_before_inflow(params, geom, s, c, w))
    for _ in range(5):
        s = _state(rng.normal(size=3), rng.normal(size=3), rng.normal(size=3),
                   rng.normal(size=3) * 3, rng.uniform(1000, 2500, 4))
        cmd, wind = jnp.asarray(rng.uniform(1000, 2500, 4)), jnp.asarray(rng.normal(size=(4, 3)))
        (d, out), ref = new(s, cmd, wind), old(s, cmd, wind)
        for a, b in zip((d.v_w, d.omega_b, out.F_aero_w, out.tau_aero_b, out.thrusts), ref,
                        strict=True):
            np.testing.assert_array_equal(a, b)


def test_inflow_model_hovers_like_the_drag_model_in_still_air(cf, cfd):
    """At zero airspeed the inflow terms vanish exactly: same derivative, same output."""
    s = hover_state(cf[0], (0.0, 0.0, 1.0))
    s = s._replace(rotor_speed=s.rotor_speed * jnp.array([0.9, 1.1, 1.05, 0.95]))
    for a, b in zip(jax.tree.leaves(plant_derivative(*cf, s, s.rotor_speed, NO_WIND)),
                    jax.tree.leaves(plant_derivative(*cfd, s, s.rotor_speed, NO_WIND)),
                    strict=True):
        np.testing.assert_array_equal(a, b)
    out = plant_output(*cf, s, NO_WIND)
    np.testing.assert_array_equal(out.F_aero_w, 0.0)
    np.testing.assert_array_equal(out.tau_aero_b, 0.0)
