"""SO(3) helpers, parameter validation and the shared rotor geometry."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cnmhe.dynamics import (
    RotorGeometry,
    VehicleParams,
    crazyflie21,
    hat,
    quat_exp,
    quat_log,
    quat_mul,
    quat_to_rot,
    rot_to_quat,
    so3_exp,
    so3_log,
    vee,
    vehicle,
)

vec3 = st.lists(st.floats(-3.0, 3.0), min_size=3, max_size=3).map(np.array)
tiny = st.lists(st.floats(-1e-6, 1e-6), min_size=3, max_size=3).map(np.array)


@given(vec3, vec3)
def test_hat_is_cross_product(w, v):
    np.testing.assert_allclose(hat(jnp.asarray(w)) @ v, np.cross(w, v), atol=1e-12)
    np.testing.assert_allclose(vee(hat(jnp.asarray(w))), w, atol=1e-12)


@pytest.mark.slow
@given(st.one_of(vec3, tiny))
def test_exp_is_orthonormal_and_log_inverts(phi):
    phi = phi * (np.pi * 0.95 / max(np.linalg.norm(phi), np.pi))  # keep the angle below pi
    R = so3_exp(jnp.asarray(phi))
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(so3_log(R), phi, atol=1e-9)
    np.testing.assert_allclose(quat_to_rot(quat_exp(jnp.asarray(phi))), R, atol=1e-12)
    np.testing.assert_allclose(quat_log(quat_exp(jnp.asarray(phi))), phi, atol=1e-9)


@given(vec3, vec3)
def test_quaternion_product_composes_rotations(a, b):
    qa, qb = quat_exp(jnp.asarray(a)), quat_exp(jnp.asarray(b))
    np.testing.assert_allclose(quat_to_rot(quat_mul(qa, qb)),
                               quat_to_rot(qa) @ quat_to_rot(qb), atol=1e-12)
    q = rot_to_quat(quat_to_rot(qa))
    assert np.allclose(q, qa, atol=1e-10) or np.allclose(q, -qa, atol=1e-10)


@pytest.mark.slow
def test_gradients_finite_at_zero_rotation():
    g = jax.jacfwd(lambda p: so3_exp(p).sum())(jnp.zeros(3))
    assert np.all(np.isfinite(g))
    g = jax.jacfwd(lambda p: quat_log(quat_exp(p)).sum())(jnp.zeros(3))
    np.testing.assert_allclose(g, np.ones(3), atol=1e-9)


def test_known_rotation():
    R = so3_exp(jnp.array([0.0, 0.0, np.pi / 2]))
    np.testing.assert_allclose(R @ np.array([1.0, 0, 0]), [0, 1, 0], atol=1e-12)


@pytest.mark.parametrize("layout", ["x", "plus"])
def test_allocation_matches_rigid_body_moments(layout):
    p = crazyflie21(layout)
    g = RotorGeometry.from_params(p)
    T = np.array([0.05, 0.07, 0.06, 0.08])
    hubs = np.asarray(g.hubs_b)
    # moments of the thrust vectors about the centre of mass, plus reaction torques
    M = sum(np.cross(hubs[i], [0, 0, T[i]]) for i in range(4))
    M[2] += -np.sum(np.asarray(g.spins) * p.c_tau * T)
    np.testing.assert_allclose(np.asarray(g.allocation) @ T, [T.sum(), *M], atol=1e-15)
    np.testing.assert_allclose(np.asarray(g.allocation_inv) @ np.asarray(g.allocation),
                               np.eye(4), atol=1e-12)
    assert np.asarray(g.spins).sum() == 0  # yaw torques cancel at equal thrust


def test_plus_layout_is_the_papers_matrix_in_z_up():
    p = crazyflie21("plus")
    A = np.asarray(RotorGeometry.from_params(p).allocation)
    d, c = p.arm_length, p.c_tau
    # the paper prints Lee's z-down matrix; flipping y and z of the body frame gives ours
    paper = np.array([[1, 1, 1, 1], [0, -d, 0, d], [d, 0, -d, 0], [-c, c, -c, c]])
    np.testing.assert_allclose(A, np.diag([1, 1, -1, -1]) @ paper, atol=1e-15)


def test_crazyflie_hover_is_feasible():
    p = crazyflie21()
    assert 0.25 < p.hover_thrust / (4 * p.thrust_max) < 0.6
    assert p.omega_min < np.sqrt(p.hover_thrust / 4 / p.k_thrust) < p.omega_max


@pytest.mark.parametrize(
    "field,value,match",
    [("mass", -1.0, "mass"), ("mass", 500.0, "kilograms"), ("tau_motor", 0.0, "tau_motor"),
     ("arm_length", float("nan"), "arm_length"), ("thrust_max", 0.01, "cannot lift")],
)
def test_bad_parameters_are_named(field, value, match):
    import dataclasses

    kw = {f.name: getattr(crazyflie21(), f.name) for f in dataclasses.fields(VehicleParams)}
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        VehicleParams(**kw)


def test_bad_layout_and_vehicle_names():
    with pytest.raises(ValueError, match="layout"):
        crazyflie21("h")
    with pytest.raises(ValueError, match="crazyflie21"):
        vehicle("mavic")
