"""WeightNet, the loss of Eq. 8 and the chain rule of Eq. 9 against autodiff end to end."""

from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation._mhe_solver import solve_window
from cnmhe.estimation._weights import WeightMap, check_theta, default_theta, weight_schedule
from cnmhe.learning._loss import blend_target, loss_and_grad, window_loss
from cnmhe.learning._weightnet import WeightNet
from test_mhe_data import CFG, DT, MODEL, N, fly, quick_jit, run_flight, sensitivity, solve, take

WM = WeightMap(horizon=N)


class _Sol(NamedTuple):  # what loss_and_grad reads from an MHESolution
    xhat: jax.Array


def test_shapes_and_initial_theta():
    theta0 = default_theta()
    net = WeightNet(jax.random.PRNGKey(0), theta0, WM)
    assert [layer.weight.shape for layer in net.layers] == [(30, 6), (30, 30), (25, 30)]
    theta_of = jax.jit(lambda net, f: WM(net(f)))
    for f in (jnp.zeros(6), jnp.array([1.0, -0.5, 0.2, 3.0, -2.0, 1.0])):
        theta = np.asarray(theta_of(net, f))
        check_theta(theta)
        np.testing.assert_allclose(theta, theta0, rtol=0.05)  # starts at the documented default
    exact = WeightNet(jax.random.PRNGKey(0), theta0, WM, init_scale=0.0)
    np.testing.assert_allclose(theta_of(exact, jnp.ones(6)), theta0, rtol=1e-10)


def test_scaled_net_has_unit_raw_outputs():
    net = WeightNet.scaled(jax.random.PRNGKey(1))
    raw = np.abs(np.asarray(WM.raw(default_theta())))
    np.testing.assert_allclose(net.out_scale, np.maximum(raw, 1.0))
    assert np.max(np.abs(np.asarray(net.layers[2].bias))) <= 1.0 + 1e-12


def test_input_and_width_checks():
    with pytest.raises(ValueError, match="in_scale must be 6 positive"):
        WeightNet(jax.random.PRNGKey(0), in_scale=-1.0)
    with pytest.raises(ValueError, match="width = 0"):
        WeightNet(jax.random.PRNGKey(0), width=0)
    net = WeightNet(jax.random.PRNGKey(0), in_scale=[2.0] * 6)
    assert net.in_scale == (2.0,) * 6


def test_window_loss_hand_values():
    xhat = jnp.zeros((3, 12)).at[:, 0].set(1.0).at[:, 3].set(0.5)
    target = jnp.zeros((3, 6))
    W = jnp.array([2.0, 1, 1, 1, 1, 1])
    assert float(window_loss(xhat, target, W)) == pytest.approx(3 * 2.0 * 1.0)
    assert float(window_loss(xhat, target, W, "disturbance")) == pytest.approx(3 * 2.0 * 0.25)
    assert float(window_loss(xhat, target, jnp.diag(W))) == pytest.approx(6.0)
    with pytest.raises(ValueError, match="states = 'position'"):
        window_loss(xhat, target, W, "position")
    ref, meas = jnp.ones((3, 6)), jnp.zeros((3, 6))
    np.testing.assert_allclose(blend_target(ref, meas), 0.6)
    with pytest.raises(ValueError, match="ref_weight = 1.5"):
        blend_target(ref, meas, 1.5)


@pytest.fixture(scope="module")
def problem():
    fl = fly(40, [0.02, -0.015, 0.01], [2e-6, -1e-6, 1e-6], seed=1, sigma_v=0.05,
             sigma_omega=0.05, excite=2.0)
    win = take(run_flight(fl.meas, CFG_THETA)[1][6], 30)
    win = win._replace(X_bar=jnp.zeros_like(win.X_bar))
    net = WeightNet(jax.random.PRNGKey(3), CFG_THETA, WM, init_scale=0.3)
    features = win.y[-1]
    target = blend_target(jnp.zeros((N + 1, 6)), win.y)  # hover reference
    return fl, win, net, features, target


CFG_THETA = default_theta(CFG.dt)
W_KIN = jnp.array([1.0, 1.0, 1.0, 0.1, 0.1, 0.1])


@quick_jit
def end_to_end_grad(net, win, features, target, x0, w0):
    """jax.grad of Eq. 8 through the network, the weight map and 3 unrolled Gauss-Newton
    iterations (warm-started at the solution, so the unrolled derivative has converged: each
    iteration contracts its error by about 1e-4)."""
    def loss(net):
        weights = weight_schedule(WM(net(features)), N, CFG.r11, CFG.eps)
        res = solve_window(MODEL, DT, win, weights, x0, w0, 3)
        return window_loss(res.x, target, W_KIN)

    return eqx.filter_value_and_grad(loss)(net)


def test_chain_rule_matches_autodiff_through_the_solver(problem):
    _, win, net, features, target = problem
    theta = WM(net(features))
    sol = solve(win, theta, jnp.tile(win.xbar, (N + 1, 1)), jnp.zeros((N, 6)))
    X = sensitivity(win, theta, sol.x, sol.w, sol.lam)
    L, grads = jax.jit(loss_and_grad, static_argnums=(1, 7))(
        net, WM, features, _Sol(sol.x), X, target, W_KIN, "kinematic")
    L_ref, grads_ref = end_to_end_grad(net, win, features, target, sol.x, sol.w)
    assert float(L) == pytest.approx(float(L_ref), rel=1e-12)
    leaves = jax.tree.leaves(eqx.filter(grads, eqx.is_array))
    leaves_ref = jax.tree.leaves(eqx.filter(grads_ref, eqx.is_array))
    assert len(leaves) == 6
    for g, g_ref in zip(leaves, leaves_ref, strict=True):
        scale = float(jnp.max(jnp.abs(g_ref)))
        assert scale > 0
        np.testing.assert_allclose(g, g_ref, atol=1e-6 * scale)
