"""The closed-loop loss's gradient (reverse mode through plant, sensors, EKF, Lee controller,
link and the MHE's KKT derivative) against central finite differences of the same rollout loss,
for a fixed theta and for a heading-free weight network, in the calibrated lab. The fixed theta
is flown as the trainer flies it: as the WeightNet of the same output (`as_weightnet`), so both
checks run one compiled gradient.

Two 2 s windows of the tailwind_high route (4-6 s: climbing into the jet; 16-18 s: crossing
it), flown as one batch of two: the programs `cnmhe train --windows 2` compiles, so the suite
compiles them once."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation import MHEConfig, NeuroMHE, WeightMap
from cnmhe.experiments._labloop import lab_loop
from cnmhe.learning import as_weightnet, build_net, constant_part
from cnmhe.sim import route_scenario, sim_keys, stack_estimators, stack_scenarios
from cnmhe.sim._windows import (
    fly_windows,
    window_starts,
    window_value_and_grad,
    window_values,
)

pytestmark = pytest.mark.slow
FRAMES = 100
PICK = np.array([2, 8])


@pytest.fixture(scope="module")
def loop():
    return lab_loop(None, disturbance_aware=True)


def _check(loop, net, rel_tol=1e-4):
    est = NeuroMHE(MHEConfig.deployed(), WeightMap(), net)
    sc = stack_scenarios([route_scenario("tailwind_high", n_frames=9 * FRAMES)])
    wins = window_starts(loop, stack_estimators([est]), sc, sim_keys([7]), FRAMES, 9)
    take = lambda t: jax.tree.map(lambda a: a[PICK], t)
    batch = stack_estimators([est] * PICK.size)
    spec = jax.tree.map(lambda _: False, batch)
    spec = eqx.tree_at(lambda e: e.net, spec, replace=jax.tree.map(eqx.is_array, batch.net))
    tr, rest = eqx.partition(batch, spec)
    args = (rest, loop, take(wins.scenario), take(wins.carry), wins.k0[PICK], 0.1)
    value, grad = window_value_and_grad(tr, *args)
    leaves, treedef = jax.tree.flatten(grad)
    direction = [jax.random.normal(jax.random.key(i), a.shape[1:]) for i, a in enumerate(leaves)]
    analytic = np.array([sum(float(jnp.vdot(g[w], d)) for g, d in zip(leaves, direction,
                                                                      strict=True))
                         for w in range(PICK.size)])
    d_tree = jax.tree.unflatten(treedef, direction)
    h = 1e-6
    shift = lambda s: jax.tree.map(lambda a, d: a + s * h * d[None], tr, d_tree)
    fd = (np.asarray(window_values(shift(1.0), *args))
          - np.asarray(window_values(shift(-1.0), *args))) / (2 * h)
    np.testing.assert_allclose(np.asarray(value), np.asarray(window_values(tr, *args)),
                               rtol=1e-12)
    assert np.all(np.abs(analytic) > 1e-9)  # the weights do move the tracking error
    err = np.abs(fd - analytic) / np.abs(analytic)
    assert np.all(err <= rel_tol), (fd, analytic, err)
    return grad, err


def test_fixed_theta_gradient_matches_finite_differences(loop):
    fixed = build_net("fixed", jax.random.key(0), WeightMap())
    grad, _ = _check(loop, as_weightnet(fixed, "heading_free"))
    g = np.asarray(constant_part(grad.net))
    # on the camera path the torque estimate reaches nothing: the rotational block's own
    # weights (its P, R of omega, Q of d_t) get exactly no gradient
    assert np.all(g[:, [6, 7, 8, 9, 10, 11, 15, 16, 17, 22, 23, 24]] == 0.0)
    assert np.all(np.abs(g[:, 19:22]) > 0)  # Q of the force states does


def test_weight_network_gradient_matches_finite_differences(loop):
    """A heading-free WeightNet, its last layer drawn larger so that theta varies with the
    features."""
    net = build_net("weightnet", jax.random.key(3), WeightMap(), features="heading_free")
    net = eqx.tree_at(lambda n: n.layers[2].weight, net, net.layers[2].weight * 20.0)
    _check(loop, net)


def test_held_out_flights_are_the_flights_the_windows_start_from(loop):
    """`fly_windows` (the trainer's held-out flights) flies what `window_starts` flies, with
    the program it compiled: each window's starting carry is the record at its first frame."""
    est = stack_estimators([NeuroMHE(MHEConfig.deployed(), WeightMap(),
                                     as_weightnet(build_net("fixed", jax.random.key(0),
                                                            WeightMap()), "heading_free"))])
    sc = stack_scenarios([route_scenario("tailwind_high", n_frames=9 * FRAMES)])
    wins = window_starts(loop, est, sc, sim_keys([7]), FRAMES, 9)
    rec = fly_windows(loop, est, sc, sim_keys([7]), FRAMES, 9)
    assert rec.p_w.shape == (1, 9 * FRAMES, 3)
    starts = np.arange(9) * FRAMES
    np.testing.assert_array_equal(rec.p_w[0, starts], np.asarray(wins.carry.onboard.plant.p_w))
    np.testing.assert_array_equal(rec.v_w[0, starts], np.asarray(wins.carry.onboard.plant.v_w))
    assert np.all(np.diff(rec.t[0]) > 0)  # the windows in order, none repeated
