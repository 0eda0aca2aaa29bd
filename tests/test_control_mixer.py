"""Mixer: allocation round trip for both layouts, saturation priority, rotor speed command."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from cnmhe.control import mix, thrust_to_omega
from cnmhe.dynamics import RotorGeometry, crazyflie21

VEHICLES = {layout: crazyflie21(layout) for layout in ("x", "plus")}
GEOMS = {layout: RotorGeometry.from_params(p) for layout, p in VEHICLES.items()}
mix_jit = jax.jit(mix)

small = st.floats(-1.0, 1.0)


@pytest.mark.parametrize("layout", ["x", "plus"])
@given(st.floats(0.1, 0.5), small, small, small)
def test_round_trip_when_unsaturated(layout, f, mx, my, mz):
    p, g = VEHICLES[layout], GEOMS[layout]
    M = jnp.array([2e-3 * mx, 2e-3 * my, 1e-3 * mz])  # N m
    raw = g.allocation_inv @ jnp.concatenate([jnp.array([f]), M])
    assume(bool(jnp.all(raw > p.thrust_min + 1e-9) & jnp.all(raw < p.thrust_max - 1e-9)))
    T = mix_jit(g, p, f, M)
    np.testing.assert_allclose(g.allocation @ T, np.concatenate([[f], M]), rtol=1e-12,
                               atol=1e-16)


def _rp_moment(g, T):
    return np.asarray(g.allocation @ T)[1:3]


@pytest.mark.parametrize("layout", ["x", "plus"])
def test_yaw_gives_way_to_roll_pitch_and_collective(layout):
    p, g = VEHICLES[layout], GEOMS[layout]
    f, M = p.hover_thrust, jnp.array([1.5e-3, -1.0e-3, 5e-3])  # yaw far beyond authority
    T = mix_jit(g, p, f, M)
    assert np.all(np.asarray(T) >= p.thrust_min) and np.all(np.asarray(T) <= p.thrust_max)
    w = np.asarray(g.allocation @ T)
    np.testing.assert_allclose(w[:3], [f, *M[:2]], rtol=1e-10)  # f, Mx, My kept
    assert 0 < w[3] < float(M[2])  # yaw reduced, same sign
    # and as much yaw as fits: some rotor sits on a bound
    assert np.isclose(np.asarray(T), p.thrust_max).any() or np.isclose(np.asarray(T),
                                                                      p.thrust_min).any()


@pytest.mark.parametrize("layout", ["x", "plus"])
def test_collective_gives_way_to_roll_pitch(layout):
    p, g = VEHICLES[layout], GEOMS[layout]
    M = jnp.array([-2e-3, 1e-3, 0.0])
    for f in (10.0, -1.0):  # far above the maximum; a negative (impossible) thrust
        T = mix_jit(g, p, f, M)
        assert np.all(np.asarray(T) >= p.thrust_min - 1e-15)
        assert np.all(np.asarray(T) <= p.thrust_max + 1e-15)
        np.testing.assert_allclose(_rp_moment(g, T), M[:2], rtol=1e-10)


@pytest.mark.parametrize("layout", ["x", "plus"])
def test_oversized_roll_pitch_keeps_its_direction(layout):
    p, g = VEHICLES[layout], GEOMS[layout]
    M = jnp.array([0.3, -0.2, 0.0])  # about 50 times the authority
    T = np.asarray(mix_jit(g, p, p.hover_thrust, M))
    assert np.all(T >= p.thrust_min - 1e-15) and np.all(T <= p.thrust_max + 1e-15)
    rp = _rp_moment(g, T)
    np.testing.assert_allclose(rp / np.linalg.norm(rp), M[:2] / jnp.linalg.norm(M[:2]),
                               atol=1e-12)
    # the whole range is used: the spread of the roll/pitch pattern equals thrust_max - min
    assert T.max() - T.min() == pytest.approx(p.thrust_max - p.thrust_min, rel=1e-12)


def test_layouts_use_different_rotors_for_roll():
    # plus: rotors 2 (right) and 4 (left) make roll; x: all four rotors share it
    f, M = 0.28, jnp.array([1e-3, 0.0, 0.0])
    dT_plus = np.asarray(mix(GEOMS["plus"], VEHICLES["plus"], f, M)) - f / 4
    dT_x = np.asarray(mix(GEOMS["x"], VEHICLES["x"], f, M)) - f / 4
    np.testing.assert_allclose(dT_plus[[0, 2]], 0.0, atol=1e-16)
    assert dT_plus[3] > 0 > dT_plus[1]  # the left rotor (+y) lifts for a positive roll moment
    assert np.all(np.abs(dT_x) > 1e-4)


def test_thrust_to_omega():
    p = VEHICLES["x"]
    T = jnp.array([0.07, 0.0, -0.01, p.thrust_max])
    w = np.asarray(thrust_to_omega(p, T))
    np.testing.assert_allclose(p.k_thrust * w[[0, 3]] ** 2, T[jnp.array([0, 3])], rtol=1e-12)
    assert w[1] == 0.0 and w[2] == 0.0
    assert w[3] == pytest.approx(p.omega_max, rel=1e-12)
    assert np.all(np.isfinite(np.asarray(jax.jacfwd(lambda t: thrust_to_omega(p, t))(T))))
