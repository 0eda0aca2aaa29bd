"""The attitude-and-thrust path: Lee's attitude and thrust off board against hand-derived cases,
the legacy setpoint's units and thrust map both ways, the cflib calls (the thrust unlock), and
flights over the simulated Crazyflie that accept the same path and land."""

import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.control import Setpoint
from cnmhe.dynamics import GRAVITY, crazyflie21
from cnmhe.experiments import flight_metrics, loop_config, resolve_method
from cnmhe.hardware import (
    AttitudeSetpoint,
    OffboardStep,
    SimCrazyflie,
    SimFaults,
    as_rpyt,
    attitude_command,
    fly_over_link,
    from_rpyt,
)
from cnmhe.hardware._attitude import (
    RPYT_THRUST_MAX,
    YAW_GAIN,
    pwm_of_thrust,
    thrust_axis_w,
    thrust_map_for,
)
from cnmhe.hardware._records import link_record
from cnmhe.io import ThrustMap
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab
from test_hw_cflib import connected  # noqa: F401  (the fake-cflib fixture)

FRAMES = 250  # the safety tests' hover length: the same shapes reuse the vehicle's frame
MAP = ThrustMap.crazyflie_forster()


@pytest.fixture(scope="module")
def world():
    lab = default_lab()
    m = resolve_method("base", lab=lab)
    return m, loop_config(m, lab), lab


def _sp(p=(0.5, 0.5, 0.6), v=(0, 0, 0), a=(0, 0, 0), yaw=0.0, yaw_rate=0.0):
    f = lambda x: jnp.asarray(x, dtype=float)
    return Setpoint(f(p), f(v), f(a), f([0, 0, 0]), f(yaw), f(yaw_rate))


def _yaw_quat(yaw):
    return jnp.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def test_on_the_reference_at_rest_it_commands_level_hover(world):
    _, cfg, _ = world
    sp = _sp()
    att = attitude_command(cfg, sp.p, sp.v, _yaw_quat(0.0), sp, jnp.zeros(3))
    m = float(cfg.params.mass)
    assert float(att.roll) == pytest.approx(0.0, abs=1e-12)
    assert float(att.pitch) == pytest.approx(0.0, abs=1e-12)
    assert float(att.yaw_rate) == pytest.approx(0.0, abs=1e-12)
    assert float(att.thrust) == pytest.approx(m * GRAVITY)


def test_position_error_and_force_estimate_tilt_the_thrust_axis(world):
    # vehicle 0.1 m ahead (+x) of the reference and an estimated push of 0.05 N along +y:
    # F_des = (-k_x 0.1, -0.05, m g), so the thrust axis leans to -x (pitch < 0) and to -y
    # (roll > 0); thrust = F_des . e3 for a level vehicle
    _, cfg, _ = world
    m, kx = float(cfg.params.mass), float(cfg.gains.k_x[0])
    sp = _sp()
    F_hat = jnp.array([0.0, 0.05, 0.0])
    att = attitude_command(cfg, sp.p + jnp.array([0.1, 0, 0]), sp.v, _yaw_quat(0.0), sp, F_hat)
    F_des = np.array([-kx * 0.1, -0.05, m * GRAVITY])
    assert float(att.pitch) < 0 < float(att.roll)
    np.testing.assert_allclose(thrust_axis_w(att.roll, att.pitch, 0.0),
                               F_des / np.linalg.norm(F_des), atol=1e-12)
    assert float(att.thrust) == pytest.approx(F_des[2])


@pytest.mark.parametrize("yaw", [0.0, 0.7, -2.5, np.pi - 1e-3])
def test_roll_and_pitch_rebuild_the_thrust_axis_at_any_heading(world, yaw):
    _, cfg, _ = world
    rng = np.random.default_rng(int(abs(yaw) * 100))
    sp = _sp(a=rng.normal(0, 2, 3), yaw=yaw)
    p = sp.p + jnp.asarray(rng.normal(0, 0.2, 3))
    att = attitude_command(cfg, p, sp.v, _yaw_quat(yaw), sp, jnp.zeros(3))
    m, kx = float(cfg.params.mass), np.asarray(cfg.gains.k_x)
    F_des = -kx * np.asarray(p - sp.p) + m * GRAVITY * np.array([0, 0, 1]) + m * np.asarray(sp.a)
    np.testing.assert_allclose(thrust_axis_w(att.roll, att.pitch, yaw),
                               F_des / np.linalg.norm(F_des), atol=1e-10)


def test_yaw_rate_flies_the_heading(world):
    _, cfg, _ = world
    sp = _sp(yaw=0.5, yaw_rate=0.1)
    att = attitude_command(cfg, sp.p, sp.v, _yaw_quat(0.3), sp, jnp.zeros(3))
    assert float(att.yaw_rate) == pytest.approx(0.1 + YAW_GAIN * 0.2)
    # the error is wrapped: from 3.1 rad to -3.1 rad is +0.083 rad, not -6.2
    att = attitude_command(cfg, sp.p, sp.v, _yaw_quat(3.1), _sp(yaw=-3.1), jnp.zeros(3))
    assert float(att.yaw_rate) == pytest.approx(YAW_GAIN * (2 * np.pi - 6.2))


def test_thrust_map_inverse():
    F = np.linspace(MAP.c0, 0.15, 50)
    np.testing.assert_allclose(MAP(pwm_of_thrust(MAP, F)), F, rtol=1e-12, atol=1e-15)
    assert float(pwm_of_thrust(MAP, 0.0)) == 0.0  # below the map's thrust at zero command
    assert thrust_map_for(crazyflie21()) == MAP


def test_legacy_setpoint_units_and_round_trip():
    m = float(crazyflie21().mass)
    att = AttitudeSetpoint(np.radians(10.0), np.radians(-5.0), 0.5, m * GRAVITY)
    roll, pitch, yawrate, thrust = as_rpyt(att, MAP)
    assert (roll, pitch) == (pytest.approx(10.0), pytest.approx(-5.0))  # degrees
    assert yawrate == pytest.approx(-np.degrees(0.5))  # deg/s, clockwise-positive
    assert isinstance(thrust, int)
    assert MAP(np.asarray(float(thrust))) == pytest.approx(m * GRAVITY / 4, abs=3e-6)  # per motor
    back = from_rpyt(roll, pitch, yawrate, thrust, MAP)
    np.testing.assert_allclose(back[:3], att[:3], atol=1e-12)
    assert back.thrust == pytest.approx(m * GRAVITY, abs=1e-5)  # 16-bit quantisation
    # the firmware's cap and floor
    assert as_rpyt(att._replace(thrust=5.0), MAP)[3] == RPYT_THRUST_MAX
    assert from_rpyt(0.0, 0.0, 0.0, 999, MAP).thrust == 0.0


def test_cflib_unlocks_the_thrust_once_then_sends_the_legacy_setpoint(connected):  # noqa: F811
    link, cf, _, _ = connected
    att = AttitudeSetpoint(0.1, -0.05, 0.2, 0.3)
    link.send_attitude(att)
    link.send_attitude(att)
    rpyt = [a for _, w, a in cf.calls if w == "rpyt"]
    assert rpyt == [(0.0, 0.0, 0.0, 0), as_rpyt(att, MAP), as_rpyt(att, MAP)]
    link.land(0.0, 1.0)  # the hand-over locks the thrust again: the next stream unlocks
    link.send_attitude(att)
    assert [a for _, w, a in cf.calls if w == "rpyt"][-2:] == [(0.0, 0.0, 0.0, 0),
                                                             as_rpyt(att, MAP)]


def test_offboard_step_refuses_an_unknown_setpoint(world):
    m, cfg, _ = world
    with pytest.raises(ValueError, match=r"setpoint = 'rates'; use one of \['full_state', "
                                         r"'attitude'\]"):
        OffboardStep(cfg, m.estimator, "rates")  # type: ignore[arg-type]


def _fly(world, trajectory, setpoint, faults=None):
    m, cfg, lab = world
    sc = environment_scenario(3, trajectory, n_frames=FRAMES, lab=lab)
    link = SimCrazyflie(cfg, sc, seed=5, faults=faults)
    link.connect()
    flight = fly_over_link(link, cfg, m.estimator, sc, setpoint=setpoint)
    truth = link.truth()
    rec = link_record(flight, truth)
    return link, flight, truth, flight_metrics(rec, has_estimate=False)["rmse_ape"]


@pytest.fixture(scope="module")
def figure8_pair(world):
    return {kind: _fly(world, "figure8", kind) for kind in ("full_state", "attitude")}


@pytest.mark.slow
def test_sim_flies_the_attitude_path_and_lands(figure8_pair):
    link, flight, truth, rmse = figure8_pair["attitude"]
    assert flight.outcome == "completed" and flight.events == []
    assert link.sent["attitude"] == FRAMES and link.sent["full_state"] == 0
    fly = flight.phase == "fly"
    assert truth.p_w[:len(flight.t)][fly, 2].max() > 0.5  # it rose to the path's height
    assert (flight.phase[FRAMES:] == "land").all() and link.calls[-1][0] == "stop"
    assert truth.p_w[-1, 2] < 0.03 and not truth.crashed.any()
    # as good as the full-state path, which holds the same reference on board
    rmse_fs = figure8_pair["full_state"][3]
    assert np.isfinite(rmse) and 0 < rmse < 0.3 and rmse < rmse_fs + 0.05, (rmse, rmse_fs)


@pytest.mark.slow
def test_a_state_loss_on_the_attitude_path_holds_on_board_then_lands(world):
    link, flight, truth, _ = _fly(world, "hover", "attitude",
                                  faults=SimFaults(state_outage_s=(3.6, 99.0)))
    assert flight.outcome == "landed: state_lost"
    hold = flight.phase == "hold"
    assert hold.sum() == 25 and link.sent["full_state"] == 25  # the hold is full-state
    k0, k1 = np.flatnonzero(hold)[[0, -1]]
    assert np.ptp(truth.p_w[k0:k1 + 1, 2]) < 0.03  # the vehicle held its height by itself
    assert truth.p_w[-1, 2] < 0.02 and not truth.crashed.any()


@pytest.mark.slow
def test_hw_fly_attitude_over_a_lossy_slow_sim_radio_writes_the_run(tmp_path):
    import json

    from typer.testing import CliRunner

    from cnmhe.cli import app
    res = CliRunner().invoke(app, ["hw", "fly", "--uri", "sim://", "--trajectory", "hover",
                                   "--setpoint", "attitude", "--latency", "0.04",
                                   "--packet-loss", "0.2", "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    assert "completed: RMSE APE" in res.output and "radio: " in res.output
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["setpoint"] == "attitude" and m["outcome"] == "completed" and not m["crashed"]
    assert m["radio"]["state_age_ms"]["p50"] == pytest.approx(40.0)
    assert m["radio"]["link_quality"] == pytest.approx(0.8, abs=0.08)
    assert 0 < m["rmse_ape"] < 0.5
