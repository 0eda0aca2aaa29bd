"""Lee geometric controller: hand-derived cases, exact disturbance entry, flatness rate by
finite differences, yaw, singular branches and gain validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.control import (
    FREE_FALL_FRACTION,
    LeeGains,
    Setpoint,
    attitude_error,
    commanded_rotation,
    commanded_rotation_and_rate,
    lee_control,
)
from cnmhe.dynamics import GRAVITY, crazyflie21, quat_exp, quat_to_rot, rot_to_quat, rot_z, so3_exp
from cnmhe.estimation._nav import NavState

PARAMS = crazyflie21()
GAINS = LeeGains.from_params(PARAMS)
M_G = PARAMS.mass * GRAVITY
Z3 = jnp.zeros(3)
LEVEL = jnp.array([1.0, 0.0, 0.0, 0.0])


def _sp(p=(0, 0, 1.0), v=(0, 0, 0), a=(0, 0, 0), j=(0, 0, 0), yaw=0.0, yaw_rate=0.0):
    f = lambda x: jnp.asarray(x, float)
    return Setpoint(f(p), f(v), f(a), f(j), f(yaw), f(yaw_rate))


def _nav(p=(0, 0, 1.0), v=(0, 0, 0), q=LEVEL, w=(0, 0, 0)):
    return NavState(jnp.asarray(p, float), jnp.asarray(v, float), jnp.asarray(q, float),
                    jnp.asarray(w, float))


# jitted once each: eager JAX would compile every primitive separately, which is slower
control = jax.jit(lee_control)
rotation = jax.jit(commanded_rotation)
rotation_and_rate = jax.jit(commanded_rotation_and_rate)


def test_firmware_default_gains():
    m = PARAMS.mass
    np.testing.assert_allclose(GAINS.k_x, 7.0 * m * np.ones(3))
    np.testing.assert_allclose(GAINS.k_v, 4.0 * m * np.ones(3))
    np.testing.assert_allclose(GAINS.k_R, [0.007, 0.007, 0.008])
    np.testing.assert_allclose(GAINS.k_W, [0.00115, 0.00115, 0.002])


@pytest.mark.parametrize("field", ["k_x", "k_v", "k_R", "k_W"])
def test_gains_must_be_positive(field):
    kw = dict(k_x=1.0, k_v=1.0, k_R=1.0, k_W=1.0)
    kw[field] = [1.0, -2.0, 1.0]
    with pytest.raises(ValueError, match=f"LeeGains.{field} must be positive"):
        LeeGains(**kw)
    kw[field] = float("nan")
    with pytest.raises(ValueError, match=field):
        LeeGains(**kw)


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5])
def test_hover_with_zero_error_gives_weight_and_no_moment(yaw):
    q = rot_to_quat(rot_z(jnp.asarray(yaw)))
    f, M = control(PARAMS, GAINS, _nav(q=q), _sp(yaw=yaw), Z3, Z3)
    assert float(f) == pytest.approx(M_G, rel=1e-12)
    np.testing.assert_allclose(M, 0.0, atol=1e-15)


def test_position_error_along_x_tilts_thrust_back_and_pitches_nose_up():
    e = 0.1
    nav = _nav(p=(e, 0, 1.0))
    F_des = -GAINS.k_x * jnp.array([e, 0, 0]) + M_G * jnp.array([0, 0, 1.0])
    R_c = rotation(F_des, 0.0, jnp.array([0, 0, 1.0]), 1e-3)
    assert float(R_c[0, 2]) < 0  # b3c leans toward -x
    np.testing.assert_allclose(R_c[:, 2], F_des / jnp.linalg.norm(F_des), atol=1e-15)
    f, M = control(PARAMS, GAINS, nav, _sp(), Z3, Z3)
    assert float(f) == pytest.approx(M_G, rel=1e-12)  # level body: f = F_des . e3
    # rotating the thrust axis toward -x is a negative rotation about body y
    assert float(M[1]) < 0
    assert abs(float(M[0])) < 1e-15 and abs(float(M[2])) < 1e-15
    # hand value: R = I, R_c = R_y(-phi): e_R = 1/2 vee(R_c^T - R_c) = (0, -sin phi, 0)
    phi = np.arctan2(float(GAINS.k_x[0]) * e, M_G)
    assert float(M[1]) == pytest.approx(-float(GAINS.k_R[1]) * np.sin(phi), rel=1e-10)


def test_disturbance_force_enters_as_minus_F_dist():
    q = quat_exp(jnp.array([0.2, -0.1, 0.4]))
    b3 = quat_to_rot(q)[:, 2]
    F_dist = jnp.array([0.03, -0.02, 0.05])
    sp = _sp(a=(0.3, -0.2, 0.1), j=(0.5, 0.1, -0.2), yaw=0.3, yaw_rate=0.2)
    nav = _nav(p=(0.05, -0.02, 1.1), v=(0.1, 0.2, -0.1), q=q, w=(0.3, -0.2, 0.1))
    f0, M0 = control(PARAMS, GAINS, nav, sp, Z3, Z3)
    f1, M1 = control(PARAMS, GAINS, nav, sp, F_dist, Z3)
    assert float(f1 - f0) == pytest.approx(-float(F_dist @ b3), rel=1e-12)
    # F_dist acts only through F_des: feeding it equals shifting the position error by F/k_x
    nav_shift = nav._replace(p_w=nav.p_w + F_dist / GAINS.k_x)
    f2, M2 = control(PARAMS, GAINS, nav_shift, sp, Z3, Z3)
    assert float(f2) == pytest.approx(float(f1), rel=1e-12)
    np.testing.assert_allclose(M2, M1, rtol=1e-9, atol=1e-16)


def test_disturbance_torque_enters_as_minus_tau_dist():
    nav = _nav(q=quat_exp(jnp.array([0.1, 0.2, -0.3])), w=(0.5, -0.4, 0.2))
    tau = jnp.array([1e-4, -2e-4, 3e-5])
    sp = _sp(j=(0.2, 0.1, 0.0))
    f0, M0 = control(PARAMS, GAINS, nav, sp, Z3, Z3)
    f1, M1 = control(PARAMS, GAINS, nav, sp, Z3, tau)
    assert float(f1) == float(f0)
    np.testing.assert_allclose(M1 - M0, -tau, rtol=1e-12, atol=1e-18)


def test_attitude_error_is_zero_on_R_c_and_sin_angle_off_it():
    F = jnp.array([0.05, -0.08, 0.3])
    R_c = rotation(F, 1.1, jnp.array([0, 0, 1.0]), 1e-3)
    np.testing.assert_allclose(R_c.T @ R_c, np.eye(3), atol=1e-14)
    assert float(jnp.linalg.det(R_c)) == pytest.approx(1.0, abs=1e-14)
    np.testing.assert_allclose(attitude_error(R_c, R_c), 0.0, atol=1e-16)
    # R = R_c Exp(phi): e_R = 1/2 vee(Exp(phi) - Exp(phi)^T) = sin|phi| phi/|phi|
    phi = jnp.array([0.3, -0.2, 0.5])
    th = float(jnp.linalg.norm(phi))
    e_R = attitude_error(R_c @ so3_exp(phi), R_c)
    np.testing.assert_allclose(e_R, np.sin(th) * phi / th, atol=1e-14)
    # the controller sees the same: on R_c at rest with W_c = 0, only J-free terms vanish
    sp = _sp(yaw=1.1)
    nav = _nav(q=rot_to_quat(rot_z(jnp.asarray(1.1))))
    _, M = control(PARAMS, GAINS, nav, sp, Z3, Z3)
    np.testing.assert_allclose(M, 0.0, atol=1e-15)


def _fig8_force(t):
    """F_des and yaw along a figure-8 with the vehicle on the reference (e_x = e_v = 0)."""
    w = 2 * np.pi / 4.0
    a = jnp.stack([-1.5 * w**2 * jnp.sin(w * t), -4 * 0.6 * w**2 * jnp.sin(2 * w * t),
                   0.3 * w**2 * jnp.cos(w * t)])
    j = jnp.stack([-1.5 * w**3 * jnp.cos(w * t), -8 * 0.6 * w**3 * jnp.cos(2 * w * t),
                   -0.3 * w**3 * jnp.sin(w * t)])
    yaw, yaw_rate = 0.8 * jnp.sin(w * t), 0.8 * w * jnp.cos(w * t)
    m = PARAMS.mass
    return m * GRAVITY * jnp.array([0, 0, 1.0]) + m * a, m * j, yaw, yaw_rate


@pytest.mark.parametrize("t", [0.0, 0.37, 1.3, 2.9])
def test_flatness_rate_matches_finite_difference_of_R_c(t):
    up, f_min = jnp.array([0, 0, 1.0]), 1e-3
    F, dF, yaw, yaw_rate = _fig8_force(jnp.asarray(t))
    R_c, W_c = rotation_and_rate(F, dF, yaw, yaw_rate, up, f_min)
    h = 1e-5
    Rp = rotation(*(_fig8_force(jnp.asarray(t + h))[::2]), up, f_min)
    Rm = rotation(*(_fig8_force(jnp.asarray(t - h))[::2]), up, f_min)
    dR = (Rp - Rm) / (2 * h)
    Wfd = 0.5 * np.array([(R_c.T @ dR)[2, 1] - (R_c.T @ dR)[1, 2],
                          (R_c.T @ dR)[0, 2] - (R_c.T @ dR)[2, 0],
                          (R_c.T @ dR)[1, 0] - (R_c.T @ dR)[0, 1]])
    assert float(jnp.linalg.norm(W_c)) > 0.3  # a real rate, not a trivial zero
    np.testing.assert_allclose(W_c, Wfd, atol=1e-7)


def test_flatness_rate_at_hover_is_yaw_rate_and_tilt_from_jerk():
    # Hover, jerk along +x: b3c starts tipping toward +x, a positive rotation about y at j m / f.
    F = M_G * jnp.array([0, 0, 1.0])
    _, W_c = rotation_and_rate(F, PARAMS.mass * jnp.array([0.5, 0, 0]), 0.0, 0.4,
                                         jnp.array([0, 0, 1.0]), 1e-3)
    np.testing.assert_allclose(W_c, [0.0, 0.5 / GRAVITY, 0.4], atol=1e-14)


def test_yaw_setpoint_is_respected():
    up = jnp.array([0, 0, 1.0])
    yaw = 0.9
    R_c = rotation(0.3 * up, yaw, up, 1e-3)
    np.testing.assert_allclose(R_c, rot_z(jnp.asarray(yaw)), atol=1e-15)
    # tilted thrust: b2c is perpendicular to the heading vector b1d, b1c points along it
    F = jnp.array([0.1, 0.05, 0.25])
    R_c = rotation(F, yaw, up, 1e-3)
    b1d = jnp.array([np.cos(yaw), np.sin(yaw), 0.0])
    assert abs(float(R_c[:, 1] @ b1d)) < 1e-15 and float(R_c[:, 0] @ b1d) > 0
    # level body with heading 0 and a yaw setpoint 0.9: e_R = (0, 0, -sin 0.9), M_z > 0
    _, M = control(PARAMS, GAINS, _nav(), _sp(yaw=yaw), Z3, Z3)
    assert float(M[2]) == pytest.approx(float(GAINS.k_R[2]) * np.sin(yaw), rel=1e-12)


def test_free_fall_command_is_finite_and_holds_the_thrust_axis():
    q = quat_exp(jnp.array([0.3, 0.0, 0.0]))
    nav = _nav(q=q, w=(0.2, 0.0, 0.0))
    sp = _sp(a=(0, 0, -GRAVITY), j=(1.0, 0.0, 0.0))  # F_des = 0 exactly
    f, M = control(PARAMS, GAINS, nav, sp, Z3, Z3)
    assert float(f) == pytest.approx(0.0, abs=1e-15)
    # R_c equals R here (roll only, heading 0), so only the rate damping is left
    W = nav.omega_b
    np.testing.assert_allclose(M, -GAINS.k_W * W + jnp.cross(W, PARAMS.inertia * W), atol=1e-16)
    # R_c keeps the body's own thrust axis: no roll/pitch attitude error, only rate damping
    b3 = quat_to_rot(q)[:, 2]
    R_c = rotation(jnp.zeros(3), 0.0, b3, FREE_FALL_FRACTION * M_G)
    np.testing.assert_allclose(R_c[:, 2], b3, atol=1e-15)
    grad = jax.jit(jax.jacfwd(lambda p: lee_control(PARAMS, GAINS, nav._replace(p_w=p), sp, Z3,
                                                    Z3)[1]))
    assert np.all(np.isfinite(np.asarray(grad(nav.p_w))))


def test_thrust_along_heading_is_not_singular():
    up = jnp.array([0, 0, 1.0])
    for yaw in (0.0, 1.2):
        F = jnp.array([np.cos(yaw), np.sin(yaw), 0.0])  # b3c == b1d
        R_c, W_c = rotation_and_rate(F, jnp.ones(3), yaw, 0.1, up, 1e-3)
        np.testing.assert_allclose(R_c.T @ R_c, np.eye(3), atol=1e-14)
        np.testing.assert_allclose(R_c[:, 2], F, atol=1e-15)
        assert np.all(np.isfinite(np.asarray(W_c)))


def test_a_trajectory_reference_is_a_valid_setpoint():
    from cnmhe.trajectories import Reference

    assert Reference._fields == Setpoint._fields
    vals = dict(p=np.array([0.1, 0.2, 0.9]), v=np.array([0.3, 0.0, 0.1]),
                a=np.array([0.2, -0.1, 0.0]), j=np.array([0.0, 0.4, 0.0]), yaw=np.array(0.2),
                yaw_rate=np.array(0.1))
    nav = _nav(q=quat_exp(jnp.array([0.05, 0.02, 0.1])))
    f1, M1 = control(PARAMS, GAINS, nav, Reference(**vals), Z3, Z3)
    f2, M2 = control(PARAMS, GAINS, nav, Setpoint(**vals), Z3, Z3)
    assert float(f1) == float(f2)
    np.testing.assert_array_equal(M1, M2)
