"""Fan jets, wind fields and gusts: hand-computed jet values, continuity, superposition, the
gust process's statistics and determinism, shapes under jit/vmap, and input validation."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cnmhe.world import (
    Fan,
    WindField,
    centreline_speed,
    gust_init,
    gust_scale,
    gust_step,
    half_width,
    jet_speed,
    mean_wind,
    wind_at,
)

# A fan at the origin blowing +x: D = 0.2 m, U0 = 3 m/s, B = 5.9, S = 0.094, core 5.5 D = 1.1 m,
# so x0 = 1.1 - 5.9 * 0.2 = -0.08 m.
D, U0 = 0.2, 3.0
FAN = Fan((0.0, 0.0, 0.0), (1.0, 0.0, 0.0), D, U0, turbulence_intensity=0.2)


def _unit(v):
    v = np.asarray(v, float)
    return v / np.linalg.norm(v)


def _frame(d):
    """Two unit vectors orthogonal to d and to each other."""
    a = np.array([1.0, 0.0, 0.0]) if abs(d[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = _unit(np.cross(d, a))
    return e1, np.cross(d, e1)


def test_centreline_inside_and_beyond_the_core():
    pts = jnp.array([[0.5, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [3.0, 0, 0]])
    # Inside the core the outlet speed; beyond it B U0 D / (x - x0) = 3.54 / (x + 0.08).
    expected = [3.0, 3.0, 3.54 / 2.08, 3.54 / 3.08]
    np.testing.assert_allclose(jet_speed(FAN, pts), expected, rtol=1e-12)
    np.testing.assert_allclose(centreline_speed(FAN, jnp.array([0.5, 2.0])), [3.0, 3.54 / 2.08],
                               rtol=1e-12)


def test_half_width_gives_half_the_centreline_speed():
    # Near field: r_half = D/2 = 0.1 m; far field at x = 2 m: r_half = 0.094 * 2.08 = 0.19552 m.
    np.testing.assert_allclose(half_width(FAN, jnp.array([0.5, 2.0])), [0.1, 0.19552],
                               rtol=1e-12)
    pts = jnp.array([[0.5, 0.1, 0.0], [0.5, 0.0, -0.1], [2.0, 0.0, 0.19552]])
    np.testing.assert_allclose(jet_speed(FAN, pts), [1.5, 1.5, 0.5 * 3.54 / 2.08], rtol=1e-12)
    # At twice the half-width a sixteenth: exp(-ln2 * 4).
    np.testing.assert_allclose(jet_speed(FAN, jnp.array([0.5, 0.2, 0.0])), 3.0 / 16, rtol=1e-12)


def test_zero_behind_the_fan_with_a_smooth_onset():
    behind = jnp.array([[-0.01, 0, 0], [-1.0, 0.05, 0], [0.0, 0, 0], [-0.3, 0, 0.3]])
    np.testing.assert_array_equal(jet_speed(FAN, behind), 0.0)
    # Smoothstep over the first D/4 = 0.05 m: at x = 0.025 m half the outlet speed.
    xs = jnp.linspace(0.0, 0.06, 61)
    u = np.asarray(jet_speed(FAN, jnp.stack([xs, 0 * xs, 0 * xs], -1)))
    assert u[25] == pytest.approx(1.5, rel=1e-12)
    assert np.all(np.diff(u) >= 0) and u[-1] == pytest.approx(U0)
    assert np.max(np.diff(u)) < 0.1  # no jump: at most 0.1 m/s per millimetre


def test_continuous_at_the_end_of_the_core():
    Lc = 5.5 * D
    for eps in (1e-4, 1e-7):
        u = centreline_speed(FAN, jnp.array([Lc - eps, Lc, Lc + eps]))
        np.testing.assert_allclose(u, U0, atol=2 * eps * U0 / (5.9 * D))
    assert float(half_width(FAN, jnp.array(Lc))) == pytest.approx(max(0.1, 0.094 * 1.18))


def test_gradient_is_finite_on_the_axis_and_behind_the_fan():
    g = jax.grad(lambda p: jet_speed(FAN, p))
    for p in ([0.5, 0.0, 0.0], [2.0, 0.0, 0.0], [-0.5, 0.0, 0.0]):
        assert np.all(np.isfinite(g(jnp.array(p))))
    # On the axis the speed is a maximum across the jet: no radial slope.
    np.testing.assert_allclose(g(jnp.array([2.0, 0.0, 0.0]))[1:], 0.0, atol=1e-12)


@given(st.lists(st.floats(-1, 1), min_size=3, max_size=3).filter(lambda v: np.linalg.norm(v) > .1),
       st.floats(-0.5, 4.0), st.floats(0.0, 0.6), st.floats(0.0, 2 * np.pi))
def test_speed_depends_only_on_axial_and_radial_distance(d, x, r, phi):
    d = _unit(d)
    pos = np.array([0.3, -0.2, 0.7])
    fan = Fan(pos, d, D, U0)
    e1, e2 = _frame(d)
    p = pos + x * d + r * (np.cos(phi) * e1 + np.sin(phi) * e2)
    x0 = 5.5 * D - 5.9 * D
    uc = U0 if x <= 5.5 * D else 5.9 * U0 * D / (x - x0)
    t = np.clip(x / (0.25 * D), 0, 1)
    r_half = max(D / 2, 0.094 * (x - x0))
    expected = t * t * (3 - 2 * t) * uc * np.exp(-np.log(2) * (r / r_half) ** 2)
    assert float(jet_speed(fan, jnp.asarray(p))) == pytest.approx(expected, rel=1e-9, abs=1e-12)


def test_direction_is_normalised():
    fan = Fan((0, 0, 0), (0.0, 0.0, 2.5), D, U0)
    np.testing.assert_allclose(fan.direction_w, [0.0, 0.0, 1.0])
    moved = fan.placed((1.0, 2.0, 3.0), (3.0, 4.0, 0.0))
    np.testing.assert_allclose(moved.direction_w, [0.6, 0.8, 0.0])
    assert float(moved.outlet_speed) == U0


def test_a_fan_can_be_built_from_traced_values():
    # d speed / d U0 on the axis in the core is 1; the traced path skips the Python checks.
    dU = jax.jit(jax.grad(lambda u: jet_speed(Fan((0, 0, 0), (2.0, 0, 0), D, u), jnp.array(
        [0.5, 0.0, 0.0]))))(3.0)
    assert float(dU) == pytest.approx(1.0, rel=1e-12)


def test_two_fans_superpose():
    a = Fan((0.0, 0.0, 0.5), (1.0, 0.0, 0.0), 0.2, 2.0)
    b = Fan((0.5, -0.5, 0.0), (0.0, 1.0, 1.0), 0.3, 4.0)
    field = WindField.from_fans([a, b])
    assert field.n_fans == 2 and field.fans.position_w.shape == (2, 3)
    pts = jnp.asarray(np.random.default_rng(0).uniform(-0.5, 1.5, (5, 7, 3)))
    expected = (jet_speed(a, pts)[..., None] * a.direction_w
                + jet_speed(b, pts)[..., None] * b.direction_w)
    w = mean_wind(field, pts)
    assert w.shape == (5, 7, 3)
    np.testing.assert_allclose(w, expected, rtol=1e-12, atol=1e-15)
    # Both axes pass through (0.5, 0, 0.5), each within its potential core there: the outlet
    # speeds add as vectors, 2 e_x + 4 (e_y + e_z) / sqrt(2).
    np.testing.assert_allclose(mean_wind(field, jnp.array([0.5, 0.0, 0.5])),
                               [2.0, 2 * np.sqrt(2), 2 * np.sqrt(2)], rtol=1e-12)


def test_calm_field_has_valid_shapes_and_no_wind():
    calm = WindField.calm()
    pts = jnp.ones((3, 4, 3))
    g = gust_init(calm, jax.random.key(0))
    assert g.shape == (1, 3)
    np.testing.assert_array_equal(wind_at(calm, g, pts), 0.0)
    assert mean_wind(calm, pts).shape == (3, 4, 3)


def test_gust_process_has_unit_variance_and_the_right_autocorrelation():
    T, dt, n = 0.1, 0.02, 20000
    fans = [Fan((0, 0, 0), (1, 0, 0), D, U0)] * 4  # 4 fans x 3 axes = 12 independent series
    field = WindField.from_fans(fans, turbulence_time_constant=T)
    key0, key = jax.random.split(jax.random.key(42))

    @jax.jit
    def run(key0, key):
        def step(g, k):
            g = gust_step(field, g, jax.random.normal(k, g.shape), dt)
            return g, g
        return jax.lax.scan(step, gust_init(field, key0), jax.random.split(key, n))[1]

    g = np.asarray(run(key0, key)).reshape(n, -1)
    a = np.exp(-dt / T)
    assert g.var(axis=0).mean() == pytest.approx(1.0, abs=0.05)
    assert np.abs(g.mean(axis=0)).max() < 0.1
    lag1 = np.mean(np.sum(g[1:] * g[:-1], 0) / np.sum(g * g, 0))
    assert lag1 == pytest.approx(a, abs=0.01)
    lag5 = np.mean(np.sum(g[5:] * g[:-5], 0) / np.sum(g * g, 0))
    assert lag5 == pytest.approx(a**5, abs=0.02)  # first order: correlation a^k at lag k
    # Same keys, same gusts; another key, other gusts.
    np.testing.assert_array_equal(np.asarray(run(key0, key)).reshape(n, -1), g)
    assert not np.allclose(np.asarray(run(key0, jax.random.key(7))).reshape(n, -1), g)


def test_gust_step_is_exact_for_any_step():
    field = WindField.from_fans([FAN], turbulence_time_constant=0.2)
    g, noise = jnp.array([[1.0, -2.0, 0.5]]), jnp.array([[0.3, 0.0, -1.0]])
    a = np.exp(-0.05 / 0.2)
    np.testing.assert_allclose(gust_step(field, g, noise, 0.05),
                               a * g + np.sqrt(1 - a * a) * noise, rtol=1e-12)
    # Two half steps with zero noise equal one full step.
    half = gust_step(field, gust_step(field, g, 0 * g, 0.025), 0 * g, 0.025)
    np.testing.assert_allclose(half, gust_step(field, g, 0 * g, 0.05), rtol=1e-12)
    assert jnp.array_equal(gust_init(field, jax.random.key(3)), gust_init(field, jax.random.key(3)))


def test_gust_scale_follows_the_local_speed_and_the_shear_layer():
    field = WindField.from_fans([FAN])
    # On the axis in the core: I U0; at the half-width the mean halves and the shear weight
    # (1 + eta^2) doubles, so again I U0; at eta = 2: I U0 / 16 * 5.
    pts = jnp.array([[0.5, 0, 0], [0.5, 0.1, 0], [0.5, 0, 0.2], [-0.5, 0, 0]])
    np.testing.assert_allclose(gust_scale(field, pts)[:, 0], [0.6, 0.6, 0.6 * 5 / 16, 0.0],
                               rtol=1e-12)
    g = jnp.array([[0.5, -1.0, 2.0]])
    np.testing.assert_allclose(wind_at(field, g, pts[0]), [3.0 + 0.3, -0.6, 1.2], rtol=1e-12)


def test_jit_and_vmap_shapes_for_a_batch_of_drones():
    field = WindField.from_fans([FAN, FAN.placed((0.0, 1.0, 0.0), (0.0, -1.0, 0.0))])
    hubs = jnp.asarray(np.random.default_rng(1).uniform(0, 1, (1024, 4, 3)))
    gusts = jax.vmap(lambda k: gust_init(field, k))(jax.random.split(jax.random.key(0), 1024))
    w = jax.jit(jax.vmap(lambda g, p: wind_at(field, g, p)))(gusts, hubs)
    assert w.shape == (1024, 4, 3) and w.dtype == jnp.float64
    np.testing.assert_allclose(w[3], wind_at(field, gusts[3], hubs[3]), rtol=1e-12)
    # Compile once, run many: new values of the same shapes reuse the compiled function.
    n_compiled = wind_at._cache_size()
    wind_at(field, gusts[4], hubs[4] + 0.1)
    wind_at(WindField.from_fans([FAN, FAN], turbulence_time_constant=0.3), gusts[5], hubs[5])
    assert wind_at._cache_size() == n_compiled


@pytest.mark.parametrize("kwargs, match", [
    ({"direction_w": (0.0, 0.0, 0.0)}, "direction_w"),
    ({"direction_w": (1.0, np.nan, 0.0)}, "direction_w"),
    ({"direction_w": (1.0, 0.0)}, "direction_w"),
    ({"position_w": (0.0, np.inf, 0.0)}, "position_w"),
    ({"diameter": 0.0}, "diameter"),
    ({"diameter": -0.2}, "diameter"),
    ({"outlet_speed": -1.0}, "outlet_speed"),
    ({"turbulence_intensity": np.nan}, "turbulence_intensity"),
    ({"spread_S": 0.0}, "spread_S"),
    ({"decay_B": -5.9}, "decay_B"),
])
def test_bad_fans_are_rejected(kwargs, match):
    args = {"position_w": (0.0, 0.0, 0.0), "direction_w": (1.0, 0.0, 0.0), "diameter": 0.2,
            "outlet_speed": 2.0} | kwargs
    with pytest.raises(ValueError, match=match):
        Fan(**args)


def test_bad_fields_are_rejected():
    with pytest.raises(ValueError, match="turbulence_time_constant"):
        WindField.from_fans([FAN], turbulence_time_constant=0.0)
    with pytest.raises(ValueError, match="non-empty list"):
        WindField.from_fans([])
    with pytest.raises(ValueError, match="from_fans"):
        WindField(FAN, jnp.asarray(0.1))
    stacked = WindField.from_fans([FAN, FAN]).fans
    with pytest.raises(ValueError, match="single fan"):
        WindField.from_fans([stacked])
    field = WindField.from_fans([FAN])
    for dt in (0.0, -0.002, np.nan):
        with pytest.raises(ValueError, match="dt must be a positive"):
            gust_step(field, jnp.zeros((1, 3)), jnp.zeros((1, 3)), dt)
