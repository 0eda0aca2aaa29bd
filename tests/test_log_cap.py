"""The per-update cap on each weight's log-change (`learning.cap_log_change`)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation import WeightMap, default_theta
from cnmhe.learning import build_net, cap_log_change


def _fixed():
    wm = WeightMap()
    net = build_net("fixed", jax.random.key(0), wm)
    theta_of = lambda p: wm(p.z * jnp.asarray(net.scale))[None]
    return net, theta_of


def test_a_large_step_is_scaled_to_the_cap():
    net, theta_of = _fixed()
    step = jax.tree.map(lambda a: 0.5 * jnp.ones_like(a), net)  # raw +0.5: log changes of ~1
    capped, change = cap_log_change(theta_of, net, step, cap=0.25)
    log0 = np.log(np.asarray(theta_of(net)))
    log1 = np.log(np.asarray(theta_of(jax.tree.map(lambda a, u: a + u, net, capped))))
    assert float(change) == pytest.approx(np.max(np.abs(log1 - log0)))
    assert float(change) <= 0.25 + 1e-12 and float(change) > 0.2  # capped, not shrunk to 0
    # one direction, scaled: every component by the same factor
    ratio = np.asarray(capped.z) / np.asarray(step.z)
    np.testing.assert_allclose(ratio, ratio[0], rtol=1e-12)


def test_a_small_step_is_left_alone():
    net, theta_of = _fixed()
    step = jax.tree.map(lambda a: 1e-4 * jnp.ones_like(a), net)
    capped, change = cap_log_change(theta_of, net, step, cap=0.25)
    np.testing.assert_array_equal(np.asarray(capped.z), np.asarray(step.z))
    assert 0 < float(change) < 0.25
    assert np.allclose(np.asarray(theta_of(net))[0], default_theta(), rtol=1e-9)
