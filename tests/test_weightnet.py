"""WeightNet, the loss of Eq. 8 and the chain rule of Eq. 9 against autodiff end to end."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.estimation import WeightMap, check_theta, default_theta, weight_schedule
from cnmhe.estimation._mhe_solver import solve_window
from cnmhe.learning import (
    BlendLoss,
    ConstantNet,
    ForceLoss,
    LossConfig,
    PaperLoss,
    SupervisedLoss,
    WeightNet,
    as_weightnet,
    blend_target,
    build_net,
    chain_rule,
    constant_part,
)
from test_mhe_data import CFG, DT, MODEL, N, fly, quick_jit, run_flight, sensitivity, solve, take

WM = WeightMap(horizon=N)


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


def test_a_fixed_theta_as_a_weightnet_has_the_same_output_and_gradient():
    theta = default_theta() * np.linspace(0.5, 0.9, 25)
    fixed = build_net("fixed", None, WM, theta0=theta)
    assert isinstance(fixed, ConstantNet)
    carrier = as_weightnet(fixed, "heading_free")
    trained = build_net("weightnet", jax.random.key(3), WM, features="heading_free")
    # same skeleton (static fields included) as the network stage: one compiled program
    assert jax.tree.structure(carrier) == jax.tree.structure(trained)
    feats = jax.random.normal(jax.random.key(1), (5, 6)) * 3.0
    for f in feats:  # the same bits whatever the input
        assert np.array_equal(np.asarray(carrier(f)), np.asarray(fixed(f)))
    w = jnp.linspace(-1.0, 1.0, 25)
    loss = lambda net, f: jnp.sum(w * jnp.log(WM(net(f))))
    g_fixed = jax.grad(loss)(fixed, feats[0])
    g_carrier = jax.grad(loss)(carrier, feats[0])
    np.testing.assert_allclose(constant_part(g_carrier), g_fixed.z, rtol=1e-14, atol=0)
    assert np.any(np.asarray(g_fixed.z) != 0)
    assert as_weightnet(trained) is trained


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


def test_window_losses_hand_values():
    """Eq. 8 divided by the window's N + 1 points, on the states, W and target of each kind."""
    xhat = jnp.zeros((3, 12)).at[:, 0].set(1.0).at[:, 3].set(0.5).at[:, 9].set(2e-5)
    zero = jnp.zeros((3, 6))
    # paper: v_x error 1 m/s at W = 1 / (0.5 m/s)^2
    assert float(PaperLoss(v_scale=0.5)(xhat, zero, zero)) == pytest.approx(4.0)
    # blend: the target is 0.6 reference + 0.4 measurement; a measured v_x of 1 m/s is 0.4 of it
    y = zero.at[:, 0].set(1.0)
    assert float(BlendLoss(v_scale=0.5)(xhat, zero, y)) == pytest.approx(4.0 * 0.6**2)
    # supervised: d_f,x error 0.5 N at 1 / (0.5 N)^2, d_t,x error 2e-5 N m at 1 / (1e-5 N m)^2
    sup = SupervisedLoss(force_scale=0.5, torque_scale=1e-5)
    assert float(sup(xhat, zero, zero)) == pytest.approx(1.0 + 4.0)
    # force: the torque rows weigh nothing
    assert float(ForceLoss(force_scale=0.5)(xhat, zero, zero)) == pytest.approx(1.0)
    ref, meas = jnp.ones((3, 6)), jnp.zeros((3, 6))
    np.testing.assert_allclose(blend_target(ref, meas), 0.6)
    with pytest.raises(ValueError, match="ref_weight = 1.5"):
        blend_target(ref, meas, 1.5)


def test_loss_config_builds_each_kind_with_its_scales():
    built = {k: LossConfig(kind=k, force_scale=0.02).as_loss()
             for k in ("paper", "blend", "supervised", "force")}
    assert [type(v) for v in built.values()] == [PaperLoss, BlendLoss, SupervisedLoss, ForceLoss]
    assert all(v.kind == k for k, v in built.items())
    np.testing.assert_allclose(built["supervised"].W, [2500.0] * 3 + [1e10] * 3)
    np.testing.assert_allclose(built["force"].W, [2500.0] * 3 + [0.0] * 3)
    np.testing.assert_allclose(built["paper"].W, [400.0] * 3 + [4.0] * 3)
    assert LossConfig().kind == "closed_loop"  # the command line's default
    with pytest.raises(ValueError, match="closed-loop loss is not a window loss"):
        LossConfig().as_loss()
    # value objects: equal settings are equal and hash alike (static fields of a compiled step)
    sup = LossConfig(kind="supervised").as_loss()
    assert sup == SupervisedLoss() and hash(sup) == hash(SupervisedLoss())
    with pytest.raises(ValueError, match="LossConfig.kind = 'position'"):
        LossConfig(kind="position")
    with pytest.raises(ValueError, match="BlendLoss.blend = 1.5"):
        BlendLoss(blend=1.5)
    with pytest.raises(ValueError, match="ForceLoss.force_scale = 0.0"):
        ForceLoss(force_scale=0.0)


@pytest.fixture(scope="module")
def problem():
    fl = fly(40, [0.02, -0.015, 0.01], [2e-6, -1e-6, 1e-6], seed=1, sigma_v=0.05,
             sigma_omega=0.05, excite=2.0)
    win = take(run_flight(fl.meas, CFG_THETA)[1][6], 30)
    win = win._replace(X_bar=jnp.zeros_like(win.X_bar))
    net = WeightNet(jax.random.PRNGKey(3), CFG_THETA, WM, init_scale=0.3)
    features = win.y[-1]
    rows = jnp.zeros((N + 1, 6))  # hover reference (the blend adds the measurements)
    return fl, win, net, features, rows


CFG_THETA = default_theta(CFG.dt)
LOSS = BlendLoss(v_scale=1.0, omega_scale=10**0.5)  # W = diag(1, 1, 1, 0.1, 0.1, 0.1)


@quick_jit
def end_to_end_grad(net, win, features, rows, x0, w0):
    """jax.grad of Eq. 8 through the network, the weight map and 3 unrolled Gauss-Newton
    iterations (warm-started at the solution, so the unrolled derivative has converged: each
    iteration contracts its error by about 1e-4)."""
    def loss(net):
        weights = weight_schedule(WM(net(features)), N, CFG.r11, CFG.eps)
        res = solve_window(MODEL, DT, win, weights, x0, w0, 3)
        return LOSS(res.x, rows, win.y)

    return eqx.filter_value_and_grad(loss)(net)


@pytest.mark.slow
def test_chain_rule_matches_autodiff_through_the_solver(problem):
    _, win, net, features, rows = problem
    theta = WM(net(features))
    sol = solve(win, theta, jnp.tile(win.xbar, (N + 1, 1)), jnp.zeros((N, 6)))
    X = sensitivity(win, theta, sol.x, sol.w, sol.lam)

    @eqx.filter_jit
    def eq9(net, xhat, X):  # what LearningNeuroMHE.update runs: a VJP through the network
        _, vjp = eqx.filter_vjp(lambda n: WM(n(features)), net)
        return chain_rule(LOSS, xhat, rows, win.y, X, vjp, decouple=False)

    L, _, grads = eq9(net, sol.x, X)
    L_ref, grads_ref = end_to_end_grad(net, win, features, rows, sol.x, sol.w)
    assert float(L) == pytest.approx(float(L_ref), rel=1e-12)
    leaves = jax.tree.leaves(eqx.filter(grads, eqx.is_array))
    leaves_ref = jax.tree.leaves(eqx.filter(grads_ref, eqx.is_array))
    assert len(leaves) == 6
    for g, g_ref in zip(leaves, leaves_ref, strict=True):
        scale = float(jnp.max(jnp.abs(g_ref)))
        assert scale > 0
        np.testing.assert_allclose(g, g_ref, atol=1e-6 * scale)


@pytest.mark.slow
def test_decoupled_chain_rule_keeps_torque_rows_off_the_shared_factors(problem):
    """With decouple (the trainer's default) dL/dgamma comes from the force chains alone; every
    other column is the plain Eq. 9's."""
    _, win, net, features, rows = problem
    theta = WM(net(features))
    sol = solve(win, theta, jnp.tile(win.xbar, (N + 1, 1)), jnp.zeros((N, 6)))
    X = sensitivity(win, theta, sol.x, sol.w, sol.lam)
    _, vjp = eqx.filter_vjp(lambda n: WM(n(features)), net)
    plain = chain_rule(LOSS, sol.x, rows, win.y, X, vjp, decouple=False).dL_dtheta
    dec = chain_rule(LOSS, sol.x, rows, win.y, X, vjp).dL_dtheta
    _, dL_dx = jax.value_and_grad(LOSS)(sol.x, rows, win.y)
    force_only = jnp.einsum("ki,kij->j", dL_dx[:, :6], X[:, :6])
    others = np.setdiff1d(np.arange(25), [12, 18])
    dec, plain, force_only = (np.asarray(a) for a in (dec, plain, force_only))
    np.testing.assert_allclose(dec[others], plain[others], rtol=1e-13, atol=0)
    np.testing.assert_allclose(dec[[12, 18]], force_only[[12, 18]], rtol=1e-13, atol=1e-300)
    assert abs(float(plain[12] - dec[12])) > 1e-9 * abs(float(plain[12]))  # torque rows did count
