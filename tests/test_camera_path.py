"""The paper's sensing and control path ("camera") against answers derived by hand.

With a position setpoint (v_ref = a_ref = 0) Lee's law is a PD on position: per unit mass
a = -Kp e - Kd v (Kp = 7, Kd = 4, the firmware's gains), so at a constant velocity v the
steady error is e = -(Kd / Kp) v; a constant external force F leaves e = F / (m Kp); and the
full-state setpoint's feed-forward a = -F / m cancels it. Every flight uses the same shapes
(N frames, one fan), so each (path, estimator, sensors) structure compiles once.
"""

import dataclasses

import equinox as eqx
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.control._gains import FW_KPOS_D, FW_KPOS_P
from cnmhe.dynamics import GRAVITY, crazyflie21
from cnmhe.estimation import EKFConfig, ZeroEstimator
from cnmhe.sim import LoopConfig, SensorConfig, environment_scenario, sim_key, simulate
from cnmhe.sim._closed_loop import init_carry, run_frames
from cnmhe.world import Fan, WindField

N = 450  # 9 s at 50 Hz
FRAME = 0.02
V = 0.3  # m/s, the paper's speed
T_MOVE = 2.0  # s of hover before the ramp
P0 = np.array([1.0, 1.0, 0.5])


class TrueForce(eqx.Module):
    """A stub estimator that returns the true aerodynamic force of the last frame (no torque)."""

    def init(self, x0):
        return jnp.zeros(())

    def update(self, state, meas, info):
        return state, info.F_true_w, jnp.zeros(3)


def _scenario(ramp: bool, wind: float = 0.0):
    """Hover at P0 (started there, rotors idle), then with `ramp` a constant V along x from
    T_MOVE on; `wind` m/s along x, uniform at the vehicle (the core of a 10 m fan), no gusts."""
    sc = environment_scenario(1, "hover", n_frames=N)
    t = np.arange(N) * FRAME
    s = np.where(ramp, np.maximum(t - T_MOVE, 0.0), 0.0)
    ref_p = P0 + np.outer(V * s, [1.0, 0.0, 0.0])
    ref_v = np.outer(np.where(ramp & (t >= T_MOVE), V, 0.0), [1.0, 0.0, 0.0])
    fan = Fan(position_w=(P0[0] - 5.0, P0[1], P0[2]), direction_w=(1.0, 0.0, 0.0),
              diameter=10.0, outlet_speed=wind, turbulence_intensity=0.0)
    z = jnp.zeros((N, 3))
    return sc._replace(field=WindField.from_fans([fan]), ref_p=jnp.asarray(ref_p),
                       ref_v=jnp.asarray(ref_v), ref_a=z, ref_j=z, ref_yaw=jnp.zeros(N),
                       ref_yaw_rate=jnp.zeros(N), bounds_lo=jnp.full(3, -20.0),
                       bounds_hi=jnp.full(3, 20.0), p0=jnp.asarray(P0))


# Ideal sensors want an EKF that believes them: with the camera path's noise levels the EKF
# explains part of an unmodelled force by a tilt of its attitude (5.6 mrad at 21 mN), and the
# offset below grows by 7 % (measured); a tight attitude noise pins the attitude to the truth.
IDEAL_EKF = EKFConfig(pos_std=1e-3, vel_std=1e-3, att_std=1e-4)


def _cfg(path, drag=True, sensors=None, **kw):
    params = crazyflie21()
    if "aero_model" in {f.name for f in dataclasses.fields(params)}:
        params = dataclasses.replace(params, aero_model="drag")  # rotor drag only: K Sum(w) v
    if not drag:
        params = eqx.tree_at(lambda p: p.drag, params, jnp.zeros(3))
    return LoopConfig.default(params, path=path, sensors=sensors or SensorConfig.ideal(),
                              ekf=IDEAL_EKF, uplink_latency_s=0.0, **kw)


def _steady(x, t0=6.0):
    """Mean over the frames from t0 s on (the PD's transients, e^-2t, are gone by then)."""
    return np.asarray(x)[int(t0 / FRAME):].mean(0)


@pytest.mark.slow
def test_a_position_setpoint_lags_a_moving_reference_by_kd_over_kp_v():
    rec = simulate(_cfg("camera", drag=False), ZeroEstimator(), _scenario(True), sim_key(0))
    lag = _steady(rec.p_ref[:, 0] - rec.p_w[:, 0])
    # Kd/Kp v, plus half a frame: the setpoint is held over each 20 ms frame (a staircase that
    # trails the ramp by v T / 2 on average); the record compares with the frame's own sample.
    expect = (FW_KPOS_D / FW_KPOS_P + FRAME / 2) * V
    assert lag == pytest.approx(expect, rel=0.02), (lag, expect)
    assert lag == pytest.approx(FW_KPOS_D / FW_KPOS_P * V, rel=0.03)  # 0.171 m
    # the direct path feeds v_ref forward and runs the setpoint on within the frame: no lag
    direct = simulate(_cfg("direct", drag=False), ZeroEstimator(), _scenario(True), sim_key(0))
    assert abs(_steady(direct.p_ref[:, 0] - direct.p_w[:, 0])) < 0.01 * expect


def _hover_force(params, wind):
    """The drag of a hover in a uniform wind w along x: F = -K_x Sum(Omega) w, with Sum(Omega)
    the four rotors' speeds that carry the weight on a thrust axis tilted to balance F."""
    m, k = params.mass, params.k_thrust
    F = 0.0
    for _ in range(5):  # fixed point: the tilt needs F, F needs the rotor speeds
        thrust = np.hypot(m * GRAVITY, F)
        F = -float(params.drag[0]) * 4 * np.sqrt(thrust / 4 / k) * wind
    return F


@pytest.mark.slow
def test_a_constant_force_leaves_f_over_m_kp_and_the_feed_forward_cancels_it():
    wind = 3.0
    cfg = _cfg("camera")
    sc = _scenario(False, wind)
    base = simulate(cfg, ZeroEstimator(), sc, sim_key(1))
    F = _steady(base.F_true_w[:, 0])
    assert F == pytest.approx(_hover_force(cfg.params, wind), rel=0.01)  # about 20 mN
    offset = _steady(base.p_w[:, 0] - base.p_ref[:, 0])
    m = cfg.params.mass
    assert offset == pytest.approx(F / (m * FW_KPOS_P), rel=0.015), offset  # about 0.1 m
    aware = simulate(dataclasses.replace(cfg, disturbance_aware=True), TrueForce(), sc,
                     sim_key(1))
    assert abs(_steady(aware.p_w[:, 0] - aware.p_ref[:, 0])) < 0.02 * offset  # 0.8 mm left
    # the estimate went up as the acceleration feed-forward, not as a wrench
    np.testing.assert_allclose(_steady(aware.F_est_w[:, 0]), F, rtol=0.02)


def test_the_ekf_position_lags_the_truth_by_the_camera_latency():
    """Position only (velocity never arrives after tick 0), delayed L = 0.1 s: the filter's
    constant-velocity model tracks the delayed ramp without a lag of its own, so its estimate
    is the truth of L ago, v L behind."""
    L = 50
    sensors = dataclasses.replace(SensorConfig.ideal(), pos_latency=L, vel_period=10**6)
    rec = simulate(_cfg("camera", drag=False, sensors=sensors), ZeroEstimator(),
                   _scenario(True), sim_key(2))
    lag = _steady(rec.p_w[:, 0] - rec.p_est[:, 0])
    assert lag == pytest.approx(V * L * 0.002, rel=0.05), lag  # 0.03 m


def test_a_lost_uplink_packet_holds_the_last_setpoint():
    cfg = _cfg("camera", drag=False, loss_prob=0.5)
    sc = _scenario(True)
    step = eqx.filter_jit(run_frames)
    carry = eqx.filter_jit(init_carry)(cfg, ZeroEstimator(), sc, sim_key(3))
    held, lost = np.asarray(sc.ref_p[0]), 0
    for k in range(int(T_MOVE / FRAME), int(T_MOVE / FRAME) + 60):
        one = sc._replace(**{f: getattr(sc, f)[k:k + 1] for f in
                             ("ref_p", "ref_v", "ref_a", "ref_j", "ref_yaw", "ref_yaw_rate")})
        carry, rec = step(cfg, ZeroEstimator(), one, carry, jnp.asarray(k))
        if bool(rec.uplink_ok[0]):
            held = np.asarray(sc.ref_p[k])
        else:
            lost += 1
        sp = carry.uplink.last.sp  # what the vehicle flies to now
        np.testing.assert_array_equal(sp.p, held)
        np.testing.assert_array_equal(sp.v, 0.0)  # a position setpoint: no velocity
    assert 15 < lost < 45
