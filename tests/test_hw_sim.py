"""The simulated Crazyflie's own manoeuvres and its radio, against the simulator's truth, and
the geofence's shape."""

import numpy as np
import pytest

from cnmhe.experiments import loop_config, resolve_method
from cnmhe.hardware import SimCrazyflie, VehicleLink, tilt_deg
from cnmhe.hardware._loop import _outside
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab


@pytest.fixture(scope="module")
def world():
    lab = default_lab()
    cfg = loop_config(resolve_method("base", lab=lab), lab)
    # 250 rows, as the safety tests' hover: the same shapes reuse the vehicle's compiled frame
    return cfg, environment_scenario(3, "hover", n_frames=250, lab=lab)


def test_take_off_and_land_on_its_own(world):
    cfg, sc = world
    link = SimCrazyflie(cfg, sc, seed=2)
    assert isinstance(link, VehicleLink)
    link.connect()
    link.take_off(0.4, 2.0)
    for _ in range(150):  # 3 s: 2 s of ramp, 1 s of hold, no setpoint from the radio
        link.wait_frame()
    z_top = link.truth().p_w[-1, 2]
    assert z_top == pytest.approx(0.4, abs=0.03)
    link.land(0.0, 2.0)
    for _ in range(150):
        link.wait_frame()
    assert link.truth().p_w[-1, 2] < 0.03  # down to the floor but for the estimator's offset
    link.stop()
    for _ in range(25):  # motors off: it settles on the floor
        link.wait_frame()
    truth = link.truth()
    assert truth.p_w[-1, 2] == pytest.approx(0.0, abs=1e-9) and not truth.crashed.any()
    assert [w for w, _ in link.calls] == ["take_off", "land", "stop"]
    assert np.max(np.abs(truth.p_w[:, :2] - truth.p_w[0, :2])) < 0.05  # straight up and down


def test_radio_loss_shows_in_the_link_quality(world):
    cfg, sc = world
    link = SimCrazyflie(cfg, sc, seed=4)  # the lab's radio loses 10 % of the packets
    link.connect()
    arrived = []
    for _ in range(250):
        link.wait_frame()
        arrived.append(link.latest_state() is not None)
    loss = float(cfg.downlink.loss_prob)
    assert 1 - np.mean(arrived) == pytest.approx(loss, abs=0.05)
    assert link.link_quality() == pytest.approx(np.mean(arrived[-50:]))


def test_battery_drains_with_the_flight_time(world):
    cfg, sc = world
    link = SimCrazyflie(cfg, sc, vbat0=4.0, drain_v_per_s=0.01)
    link.connect()
    for _ in range(100):  # 2 s
        link.wait_frame()
    assert link.battery_v() == pytest.approx(4.0 - 0.02)


def test_geofence_is_the_space_plus_margin_but_not_the_floor():
    lo, hi = np.zeros(3), np.array([1.5, 1.5, 1.0])
    assert not _outside([0.75, 0.75, -0.01], lo, hi, 0.0)  # on the floor, a few mm below it
    assert _outside([-0.01, 0.75, 0.5], lo, hi, 0.0)
    assert not _outside([-0.29, 0.75, 0.5], lo, hi, 0.3)
    assert _outside([0.75, 1.81, 0.5], lo, hi, 0.3)
    assert _outside([0.75, 0.75, 1.31], lo, hi, 0.3)


def test_tilt_of_known_attitudes():
    assert tilt_deg([1, 0, 0, 0]) == pytest.approx(0.0)
    a = np.radians(40.0)
    assert tilt_deg([np.cos(a / 2), np.sin(a / 2), 0, 0]) == pytest.approx(40.0)
    assert tilt_deg([np.cos(a / 2), 0, 0, np.sin(a / 2)]) == pytest.approx(0.0)  # yaw only
    assert tilt_deg([0, 1, 0, 0]) == pytest.approx(180.0)
