"""The weight network's feature sets: the heading-free one does not change when the flight is
turned about the vertical, and its gradient is finite at rest."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.dynamics import quat_mul
from cnmhe.estimation import DownlinkMeas, MHEConfig, WeightMap, features_of, mhe_init
from cnmhe.learning import build_net, net_spec, skeleton_from_meta

CFG = MHEConfig()


def _yaw(psi):
    c, s = np.cos(psi), np.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _packet_and_state(psi):
    """A packet and an estimator state of a flight turned by psi about z."""
    Rz = _yaw(psi)
    v = Rz @ np.array([0.25, -0.1, 0.05])
    q_tilt = np.array([np.cos(0.05), np.sin(0.05), 0.0, 0.0])
    q_yaw = np.array([np.cos(psi / 2), 0.0, 0.0, np.sin(psi / 2)])
    q = np.asarray(quat_mul(jnp.asarray(q_yaw), jnp.asarray(q_tilt)))
    meas = DownlinkMeas(jnp.asarray(v), jnp.array([0.3, -0.2, 0.1]), jnp.asarray(q),
                        jnp.asarray(0.27), jnp.zeros(3), jnp.asarray(True))
    x = np.zeros(12)
    x[0:3] = Rz @ np.array([0.24, -0.09, 0.04])
    x[3:6] = Rz @ np.array([0.012, -0.004, -0.006])
    st = mhe_init(CFG, jnp.asarray(x))
    return st, meas


@pytest.mark.parametrize("psi", [0.7, -2.0, np.pi])
def test_heading_free_features_do_not_see_the_heading(psi):
    f0 = features_of(CFG, "heading_free", *_packet_and_state(0.0))
    f1 = features_of(CFG, "heading_free", *_packet_and_state(psi))
    np.testing.assert_allclose(np.asarray(f1), np.asarray(f0), rtol=1e-12, atol=1e-12)
    paper0 = features_of(CFG, "paper", *_packet_and_state(0.0))
    paper1 = features_of(CFG, "paper", *_packet_and_state(psi))
    assert np.max(np.abs(np.asarray(paper1 - paper0))) > 0.05  # the paper's inputs do see it


def test_heading_free_features_by_hand():
    """Speeds over 0.3 m/s, force over 0.1 m g, innovation over 0.05 m/s (smoothing ~1e-3)."""
    st, meas = _packet_and_state(0.0)
    f = np.asarray(features_of(CFG, "heading_free", st, meas))
    m, g = CFG.vehicle.mass, 9.81
    assert f[0] == pytest.approx(np.hypot(0.25, -0.1) / 0.3, abs=2e-3)
    assert f[1] == pytest.approx(0.05 / 0.3, rel=1e-12)
    assert f[2] == pytest.approx(np.linalg.norm([0.3, -0.2, 0.1]), abs=2e-3)
    assert f[3] == pytest.approx(np.hypot(0.012, -0.004) / (0.1 * m * g), abs=2e-3, rel=1e-3)
    assert f[4] == pytest.approx(-0.006 / (0.1 * m * g), rel=1e-3)


def test_gradient_at_rest_is_finite():
    st = mhe_init(CFG, jnp.zeros(12))
    meas0 = DownlinkMeas(jnp.zeros(3), jnp.zeros(3), jnp.array([1.0, 0, 0, 0]),
                         jnp.asarray(CFG.vehicle.hover_thrust), jnp.zeros(3), jnp.asarray(True))
    g = jax.grad(lambda v: jnp.sum(features_of(CFG, "heading_free", st,
                                               meas0._replace(v_w=v))))(jnp.zeros(3))
    assert np.all(np.isfinite(np.asarray(g)))


def test_model_files_rebuild_the_feature_set():
    wm = WeightMap()
    net = build_net("weightnet", jax.random.key(1), wm, features="heading_free")
    meta = {"net": net_spec("weightnet", "heading_free")}
    assert skeleton_from_meta(meta, wm).features == "heading_free"
    assert skeleton_from_meta({"net": net_spec("weightnet")}, wm).features == "paper"
    with pytest.raises(ValueError, match="features = 'compass'"):
        build_net("weightnet", jax.random.key(1), wm, features="compass")
    assert net.features == "heading_free"
