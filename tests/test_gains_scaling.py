"""The Lee gains follow the vehicle (`LeeGains.from_params`): a Crazyflie 2.1 keeps the
firmware's numbers exactly, any vehicle gets the Crazyflie's natural frequencies and damping
(position gains times the mass, attitude gains times the inertia), and with them a 2.6 kg
quadrotor hovers and tracks the training line in the simulator as a Crazyflie does."""

import dataclasses

import numpy as np
import pytest

from cnmhe.control import LeeGains
from cnmhe.control._gains import FW_INERTIA, FW_KOMEGA, FW_KR
from cnmhe.dynamics import crazyflie21, generic_quadrotor
from cnmhe.estimation._zero import ZeroEstimator
from cnmhe.sim import LoopConfig, sim_key, simulate, training_scenario

CF = crazyflie21()


def froude(mass: float):
    """A generic quadrotor of `mass` kg, inertia m L^2 scaled from the Crazyflie (L ~ m^1/3)."""
    s = (mass / CF.mass) ** (1 / 3)
    return generic_quadrotor(mass, np.asarray(CF.inertia) * (mass / CF.mass) * s**2)


def test_the_crazyflie_keeps_the_firmware_gains_exactly():
    np.testing.assert_array_equal(np.asarray(CF.inertia), FW_INERTIA)
    g = LeeGains.from_params(CF)
    np.testing.assert_array_equal(g.k_R, FW_KR)
    np.testing.assert_array_equal(g.k_W, FW_KOMEGA)
    np.testing.assert_array_equal(g.k_x, np.full(3, 7.0 * CF.mass))
    np.testing.assert_array_equal(g.k_v, np.full(3, 4.0 * CF.mass))


@pytest.mark.parametrize("mass", [1.0, 2.6, 3.0])
def test_gains_keep_the_crazyflies_natural_frequencies(mass):
    p, g_cf = froude(mass), LeeGains.from_params(CF)
    g = LeeGains.from_params(p)
    J, J_cf = np.asarray(p.inertia), np.asarray(CF.inertia)
    np.testing.assert_allclose(np.asarray(g.k_x) / mass, np.asarray(g_cf.k_x) / CF.mass,
                               rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g.k_v) / mass, np.asarray(g_cf.k_v) / CF.mass,
                               rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g.k_R) / J, np.asarray(g_cf.k_R) / J_cf, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g.k_W) / J, np.asarray(g_cf.k_W) / J_cf, rtol=1e-12)


def _errors(cfg):
    """|p - p_ref| (m) per frame over 16 s of the calm training line: the climb (0-2 s), the
    line (2-12 s) and a hover at its end (12-16 s)."""
    rec = simulate(cfg, ZeroEstimator(), training_scenario("no_wind", n_frames=800),
                   sim_key(0), chunk_frames=400)
    return np.linalg.norm(np.asarray(rec.p_w) - np.asarray(rec.p_ref), axis=-1)


@pytest.mark.slow
def test_a_heavy_quadrotor_hovers_and_tracks_a_line_with_the_default_gains():
    e = _errors(LoopConfig.default(froude(2.6)))
    # measured 16.5 mm at most on the line (9 mm RMS), 3.4 mm in the last 2 s of the hover;
    # a Crazyflie on the same line: 16 mm, 9 mm
    assert np.all(np.isfinite(e))
    assert e[100:600].max() < 0.03 and np.sqrt(np.mean(e[100:600] ** 2)) < 0.015
    assert e[-100:].max() < 0.01


@pytest.mark.slow
def test_unscaled_attitude_gains_cannot_fly_the_heavy_quadrotor():
    """The contrast: the firmware's attitude gains as they are, the position gains scaled."""
    p = froude(2.6)
    cfg = LoopConfig.default(p)
    soft = LeeGains(cfg.gains.k_x, cfg.gains.k_v, FW_KR, FW_KOMEGA)
    e = _errors(dataclasses.replace(cfg, gains=soft))  # measured 0.72 m RMS over 18 s
    assert not np.all(np.isfinite(e)) or np.sqrt(np.nanmean(e[100:600] ** 2)) > 0.3
