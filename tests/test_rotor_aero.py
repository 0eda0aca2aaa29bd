"""Rotor inflow aerodynamics against hand-solved momentum / blade-element answers.

Physics numbers (Crazyflie 2.1 defaults, rotors at hover speed 1935 rad/s, v_h = 4.18 m/s, thrust
change of the four rotors as a fraction of the weight m g = 0.284 N; measured by the tests below):

    downdraft 2 m/s  -19.4 %      updraft 2 m/s  +7.7 %
    downdraft 4 m/s  -43.0 %      updraft 4 m/s  +14.9 %
    translational lift (in-plane airspeed) 2 m/s +4.0 %, 4 m/s +14.1 %
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from cnmhe.dynamics import (
    GRAVITY,
    RotorGeometry,
    VehicleParams,
    axial_drag_near_hover,
    crazyflie21,
    crazyflie21_rotorpy,
)
from cnmhe.sim._plant import hover_state, plant_output
from cnmhe.sim._rotor_aero import axial_curve, flapping_moment, rotor_thrust

P = crazyflie21()
OMEGA_HOVER = float(np.sqrt(P.hover_thrust / 4 / P.k_thrust))


def hand_constants(p):
    """Blade element + momentum constants, derived here independently of the module."""
    A = np.pi * p.rotor_radius**2
    c2 = p.air_density * A * p.rotor_radius * p.rotor_solidity * p.lift_slope / 4
    c1 = p.k_thrust + c2 * np.sqrt(p.k_thrust / (2 * p.air_density * A))
    return A, c1, c2


def thrust(Omega, v_air):
    T, dT = rotor_thrust(P, jnp.asarray(Omega, float), jnp.asarray(v_air, float))
    return np.asarray(T), np.asarray(dT)


def test_still_air_thrust_is_the_thrust_map():
    Omega = np.array([P.omega_min, 800.0, OMEGA_HOVER, 2500.0, P.omega_max])
    T, dT = thrust(Omega, np.zeros((5, 3)))
    np.testing.assert_allclose(T, P.k_thrust * Omega**2, rtol=1e-12)
    np.testing.assert_array_equal(dT, 0.0)  # the inflow change vanishes exactly


def test_new_terms_vanish_at_zero_airspeed():
    geom = RotorGeometry.from_params(P)
    s = hover_state(P, (0.0, 0.0, 1.0))
    s = s._replace(rotor_speed=s.rotor_speed * jnp.array([0.8, 1.2, 1.1, 0.9]))
    out = plant_output(P, geom, s, jnp.zeros((4, 3)))
    np.testing.assert_array_equal(out.F_aero_w, 0.0)
    np.testing.assert_array_equal(out.tau_aero_b, 0.0)
    np.testing.assert_array_equal(flapping_moment(P, s.rotor_speed, jnp.zeros((4, 3))), 0.0)


@pytest.mark.parametrize("Omega", [OMEGA_HOVER, 1.3 * OMEGA_HOVER])
def test_climb_thrust_matches_the_hand_solved_quadratic(Omega):
    """Axial climb / downdraft: 2 rho A v (V_c + v) = c1 W^2 - c2 W (V_c + v), a quadratic in v."""
    A, c1, c2 = hand_constants(P)
    k = 2 * P.air_density * A
    V_c = np.linspace(0.0, 6.0, 13)
    a, b, c = k, k * V_c + c2 * Omega, c2 * Omega * V_c - c1 * Omega**2
    v = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)  # the positive root
    T_hand = c1 * Omega**2 - c2 * Omega * (V_c + v)
    T, _ = thrust(np.full(13, Omega), np.stack([0 * V_c, 0 * V_c, V_c], -1))
    np.testing.assert_allclose(T, T_hand, rtol=1e-6)
    assert np.all(np.diff(T) < 0)  # a downdraft lowers the thrust


def _hand_axial_curve(x):
    """Leishman's / Johnson's quartic, moved by the linear seam correction; momentum outside."""
    if x >= 0:
        return -x / 2 + np.sqrt(x * x / 4 + 1)
    if x <= -2:
        return -x / 2 - np.sqrt(x * x / 4 - 1)
    quartic = 1.15 - 1.125 * x - 1.372 * x**2 - 1.718 * x**3 - 0.655 * x**4
    return quartic - 0.15 * (1 + x / 2) + (quartic_at_minus_2() - 1) * x / 2


def quartic_at_minus_2():
    return 1.15 + 1.125 * 2 - 1.372 * 4 + 1.718 * 8 - 0.655 * 16  # 1.176


@pytest.mark.parametrize("Omega", [OMEGA_HOVER, 0.7 * OMEGA_HOVER])
def test_descent_follows_the_empirical_curve(Omega):
    """Axial descent (updraft): v = v_h(T) F(V_c / v_h(T)), v_h(T) = sqrt(T / (2 rho A))."""
    A, c1, c2 = hand_constants(P)
    k = 2 * P.air_density * A
    V_c = -np.linspace(0.5, 9.0, 18)  # x0 = V_c / v_h(Omega) below the -0.1 blend

    def T_of(v, Vc):
        return c1 * Omega**2 - c2 * Omega * (Vc + v)

    def h(v, Vc):
        vhT = np.sqrt(T_of(v, Vc) / k)
        return v - vhT * _hand_axial_curve(Vc / vhT)

    v_max = c1 * Omega / c2 - V_c  # blade-element thrust zero: the residual is v > 0 there
    T_hand = [T_of(brentq(h, 1e-9, vm - 1e-9, args=(Vc,), xtol=1e-14), Vc)
              for Vc, vm in zip(V_c, v_max, strict=True)]
    T, _ = thrust(np.full(18, Omega), np.stack([0 * V_c, 0 * V_c, V_c], -1))
    np.testing.assert_allclose(T, T_hand, rtol=1e-6)
    assert np.all(T > P.k_thrust * Omega**2)  # an updraft raises the thrust


def test_axial_curve_is_continuous_at_its_seams():
    # Both branches meet at 1; below -2 the windmill root leaves with a square-root slope.
    for x, tol in ((0.0, 1e-8), (-2.0, 1e-4)):
        left, right = np.asarray(axial_curve(jnp.array([x - 1e-9, x + 1e-9])))
        assert left == pytest.approx(1.0, abs=tol) and right == pytest.approx(1.0, abs=tol)
    x = np.linspace(-4, 2, 6001)
    np.testing.assert_allclose(axial_curve(jnp.asarray(x)), [_hand_axial_curve(xi) for xi in x],
                               rtol=0, atol=1e-9)


def test_draft_thrust_changes_as_a_fraction_of_the_weight():
    """The numbers of the module docstring: four rotors at hover speed in a vertical draft."""
    W = P.mass * GRAVITY
    frac = {}
    for V in (2.0, 4.0):
        for name, Vc in (("down", V), ("up", -V)):  # a downdraft moves the rotor up relative to air
            _, dT = thrust(np.full(4, OMEGA_HOVER), np.tile([0.0, 0.0, Vc], (4, 1)))
            frac[name, V] = dT.sum() / W
    assert frac["down", 2.0] == pytest.approx(-0.194, abs=5e-4)
    assert frac["down", 4.0] == pytest.approx(-0.430, abs=5e-4)
    assert frac["up", 2.0] == pytest.approx(0.077, abs=5e-4)
    assert frac["up", 4.0] == pytest.approx(0.149, abs=5e-4)


def test_translational_lift_matches_the_hand_solved_glauert_quartic():
    """Hover speed, in-plane airspeed V: (2 rho A)^2 v^2 (V^2 + v^2) = (c1 W^2 - c2 W v)^2."""
    A, c1, c2 = hand_constants(P)
    k = 2 * P.air_density * A
    W = OMEGA_HOVER
    V = np.linspace(0.0, 5.0, 21)
    T_hand = []
    for Vi in V:
        # k^2 v^4 + k^2 V^2 v^2 - (c1 W^2 - c2 W v)^2 = 0
        poly = np.array([k * k, 0.0, k * k * Vi * Vi, 0.0, 0.0])
        poly[2:] -= np.array([c2 * c2 * W * W, -2 * c1 * c2 * W**3, c1 * c1 * W**4])
        r = np.roots(poly)
        r = r[(np.abs(r.imag) < 1e-9) & (r.real > 0) & (r.real < c1 * W / c2)].real
        assert len(r) == 1
        T_hand.append(c1 * W * W - c2 * W * r[0])
    T, _ = thrust(np.full(21, W), np.stack([V, 0 * V, 0 * V], -1))
    np.testing.assert_allclose(T, T_hand, rtol=1e-6)
    assert np.all(np.diff(T) > 0)  # monotone translational lift
    weight = P.mass * GRAVITY
    assert 4 * (T[8] - T[0]) / weight == pytest.approx(0.0401, abs=5e-4)  # 2 m/s
    assert 4 * (T[16] - T[0]) / weight == pytest.approx(0.1407, abs=5e-4)  # 4 m/s


@pytest.mark.slow
def test_thrust_is_continuous_across_the_blends():
    """Fine sweeps through x0 = 0, -0.1, -2 and mu0 = 0.8, 1.3: no jumps, only slope changes."""
    vh = OMEGA_HOVER * np.sqrt(P.k_thrust / (2 * P.air_density * np.pi * P.rotor_radius**2))
    V_c = np.linspace(-3.0 * vh, 1.0 * vh, 40001)
    for V_p in (0.0, 0.5 * vh, 0.8 * vh, 1.0 * vh, 1.3 * vh, 2.0 * vh):
        T, _ = thrust(np.full_like(V_c, OMEGA_HOVER),
                      np.stack([np.full_like(V_c, V_p), 0 * V_c, V_c], -1))
        # A jump of 1e-4 N would read as a slope of 0.24 N/(m/s) on this grid; the steepest
        # true slope (the windmill seam) is about 0.022 N/(m/s).
        slope = np.abs(np.diff(T)).max() / (V_c[1] - V_c[0])
        assert slope < 0.05, (V_p, slope)
    V_p = np.linspace(0.0, 2.0 * vh, 20001)
    for V_c in (-0.05 * vh, -0.5 * vh, -1.5 * vh):
        T, _ = thrust(np.full_like(V_p, OMEGA_HOVER),
                      np.stack([V_p, 0 * V_p, np.full_like(V_p, V_c)], -1))
        assert np.abs(np.diff(T)).max() / (V_p[1] - V_p[0]) < 0.05, V_c


def _grad(p, Omega, v_air):
    f = lambda O, v: rotor_thrust(p, O, v)[0].sum()
    return jax.grad(f, argnums=(0, 1))(jnp.asarray(Omega, float), jnp.asarray(v_air, float))


@pytest.mark.slow
def test_gradients_are_finite_everywhere():
    p0 = dataclasses.replace(P, thrust_min=0.0)
    vh = OMEGA_HOVER * np.sqrt(P.k_thrust / (2 * P.air_density * np.pi * P.rotor_radius**2))
    cases = [
        (OMEGA_HOVER, [0.0, 0.0, 0.0]), (P.omega_min, [0.0, 0.0, 0.0]),
        (P.omega_min, [3.0, -1.0, 4.0]), (P.omega_min, [0.0, 0.0, -5.0]),
        (OMEGA_HOVER, [0.0, 0.0, -0.1 * vh]), (OMEGA_HOVER, [0.0, 0.0, -2.0 * vh]),
        (OMEGA_HOVER, [0.8 * vh, 0.0, -vh]), (OMEGA_HOVER, [1.3 * vh, 0.0, -vh]),
        (OMEGA_HOVER, [0.0, 0.0, 15.0]), (OMEGA_HOVER, [0.0, 0.0, -15.0]),
        (0.0, [0.0, 0.0, 0.0]), (0.0, [1.0, 2.0, -3.0]),
    ]
    for Omega, v in cases:
        gO, gv = _grad(p0, [Omega] * 4, [v] * 4)
        assert np.all(np.isfinite(gO)) and np.all(np.isfinite(gv)), (Omega, v)


@pytest.mark.slow
@pytest.mark.parametrize("v", [[0.0, 0.0, 0.0], [1.5, -0.5, 1.0], [0.5, 0.3, -2.5]])
def test_gradient_matches_finite_differences(v):
    """The implicit-function gradient of the Newton solve equals central differences."""
    Omega = np.array([OMEGA_HOVER, 1500.0, 2200.0, 1800.0])
    v_air = np.tile(v, (4, 1)) + np.array([[0.0, 0.0, 0.0], [0.1, 0, 0], [0, 0.2, 0], [0, 0, 0.3]])
    gO, gv = _grad(P, Omega, v_air)
    f = lambda O, va: rotor_thrust(P, jnp.asarray(O), jnp.asarray(va))[0].sum()
    h = 1e-5
    for i in range(4):
        e = np.zeros(4)
        e[i] = h * 100
        fd = (f(Omega + e, v_air) - f(Omega - e, v_air)) / (2 * h * 100)
        assert float(gO[i]) == pytest.approx(float(fd), rel=1e-6)
        for j in range(3):
            E = np.zeros((4, 3))
            E[i, j] = h
            fd = (f(Omega, v_air + E) - f(Omega, v_air - E)) / (2 * h)
            assert float(gv[i, j]) == pytest.approx(float(fd), rel=1e-5, abs=1e-10)


def test_flapping_moment_pitches_the_nose_up_in_forward_flight():
    """Airspeed +x (flying forward): the discs tilt back, M = k_flap W (v x e3) = -k_flap W v e2."""
    Omega = jnp.full(4, OMEGA_HOVER)
    M = np.asarray(flapping_moment(P, Omega, jnp.tile(jnp.array([2.0, 0.0, 0.7]), (4, 1))))
    np.testing.assert_allclose(M, np.tile([0.0, -P.k_flap * OMEGA_HOVER * 2.0, 0.0], (4, 1)),
                               rtol=1e-14)
    assert np.all(M[:, 1] < 0)  # about -y: nose up (x forward, z up)


@pytest.mark.parametrize(
    "field,value,match",
    [("aero_model", "bem", "aero_model"), ("rotor_radius", 0.046, "rotor_radius"),
     ("rotor_radius", -0.01, "rotor_radius"), ("air_density", 0.0, "air_density"),
     ("rotor_solidity", 1.5, "rotor_solidity"), ("lift_slope", float("nan"), "lift_slope"),
     ("k_flap", -1e-8, "k_flap")],
)
def test_bad_aero_parameters_are_named(field, value, match):
    kw = {f.name: getattr(P, f.name) for f in dataclasses.fields(VehicleParams)}
    kw[field] = value
    with pytest.raises(ValueError, match=match):
        VehicleParams(**kw)


def test_axial_drag_near_hover_is_the_slope_of_the_thrust():
    """The closed-form linearisation the recogniser divides by equals the solver's slope: a
    central difference of the four rotors' thrust over +-1 cm/s of climb at hover speed."""
    p = crazyflie21()
    omega = jnp.full(4, np.sqrt(p.hover_thrust / 4 / p.k_thrust))
    h = 0.01

    def total(vz):
        v_air = jnp.zeros((4, 3)).at[:, 2].set(vz)
        return float(jnp.sum(rotor_thrust(p, omega, v_air)[0]))

    slope = (total(h) - total(-h)) / (2 * h)
    assert axial_drag_near_hover(p) == pytest.approx(-slope, rel=2e-2)
    assert 0.02 < axial_drag_near_hover(p) < 0.03  # about 25 mN per m/s
    assert axial_drag_near_hover(crazyflie21_rotorpy()) == 0.0
