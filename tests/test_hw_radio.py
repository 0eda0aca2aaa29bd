"""The simulated Crazyflie's radio (`--latency`, `--packet-loss` of `cnmhe hw fly --uri sim://`):
loss shows in the link quality, latency in the measured ages of the packets; the options are
checked on entry, and a real URI or a motion-capture source on sim:// is refused."""

import numpy as np
import pytest
from typer.testing import CliRunner

import cnmhe.cli._hw as hw
from cnmhe.cli import app
from cnmhe.experiments import loop_config, resolve_method
from cnmhe.hardware import FlightRefused, SimCrazyflie, fly_over_link
from cnmhe.hardware._write import radio_figures
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab

pytestmark = pytest.mark.slow  # whole flights: `make test-fast` skips this file

runner = CliRunner()


@pytest.fixture(scope="module")
def world():
    lab = default_lab()
    m = resolve_method("base", lab=lab)
    # 250 rows, as the safety tests' hover: the same shapes reuse the vehicle's compiled frame
    return m, lab, environment_scenario(3, "hover", n_frames=250, lab=lab)


def _fly(world, n_frames=100, **radio):
    m, lab, sc = world
    cfg = loop_config(m, lab, **radio)
    link = SimCrazyflie(cfg, sc, seed=11)
    link.connect()
    qualities = []
    flight = fly_over_link(link, cfg, m.estimator, sc, n_frames=n_frames,
                           progress=lambda s: qualities.append(s.link))
    return flight, link, radio_figures(flight, link.truth()), np.array(qualities)


def test_packet_loss_shows_in_the_link_quality(world):
    flight, link, radio, q = _fly(world, loss_prob=0.3)
    assert radio["link_quality"] == pytest.approx(0.7, abs=0.07)
    assert q[-1] == pytest.approx(link.link_quality())  # the progress line's figure
    assert q[50:].mean() == pytest.approx(0.7, abs=0.1)
    clean = _fly(world, loss_prob=0.0)[2]
    assert clean["link_quality"] >= 0.98  # all but the frame 0 packet, still in the air


@pytest.mark.parametrize("latency_s", [0.0, 0.06])
def test_latency_shows_in_the_measured_ages(world, latency_s):
    flight, _, radio, _ = _fly(world, loss_prob=0.0, uplink_latency_s=latency_s,
                               downlink_latency_s=latency_s)
    ms = 1e3 * latency_s
    assert radio["state_age_ms"]["p50"] == pytest.approx(ms, abs=1e-6)
    assert radio["state_age_ms"]["max"] == pytest.approx(ms, abs=1e-6)
    assert radio["setpoint_age_ms"]["p50"] == pytest.approx(ms, abs=1e-6)
    assert radio["state_to_setpoint_ms"] == pytest.approx(2 * ms, abs=1e-6)
    # the vehicle's packets are stamped when sent: the age is the radio's, measured
    ok = flight.valid
    np.testing.assert_allclose((flight.t - flight.packets.t)[ok], latency_s, atol=1e-9)


def test_with_loss_the_delivered_packets_keep_the_radios_age(world):
    _, _, radio, _ = _fly(world, loss_prob=0.3)
    assert radio["state_age_ms"]["p50"] == pytest.approx(20.0, abs=1e-6)  # one frame
    assert radio["setpoint_age_ms"]["max"] == pytest.approx(20.0, abs=1e-6)  # as delivered


@pytest.mark.parametrize("args, message", [
    (["--uri", "sim://", "--latency", "-0.1"], "--latency -0.1: give a latency in [0, 1.28] s"),
    (["--uri", "sim://", "--latency", "2"], "--latency 2.0: give a latency in [0, 1.28] s"),
    (["--uri", "sim://", "--packet-loss", "1"], "--packet-loss 1.0: a probability lies in [0, 1)"),
    (["--uri", "radio://0/80/2M/E7E7E7E7E7", "--latency", "0.04"],
     "--latency and --packet-loss set the simulated Crazyflie's radio (--uri sim://); "
     "radio://0/80/2M/E7E7E7E7E7 flies over its own radio"),
    (["--uri", "sim://", "--mocap", "vicon:1.2.3.4:cf"],
     "--mocap feeds a real Crazyflie's estimator; the simulated one (sim://)"),
    (["--uri", "radio://0/80/2M/E7E7E7E7E7", "--mocap", "vicon"],
     "--mocap 'vicon': give TYPE:HOST[:BODY]"),
])
@pytest.mark.parametrize("command", ["fly", "check"])
def test_radio_and_mocap_options_are_checked_on_entry(args, message, command, tmp_path):
    extra = ["--out", str(tmp_path / "o")] if command == "fly" else []
    res = runner.invoke(app, ["hw", command, *args, *extra])
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.split()), res.output
    assert not (tmp_path / "o").exists()


def test_an_unknown_setpoint_is_refused(tmp_path):
    res = runner.invoke(app, ["hw", "fly", "--uri", "sim://", "--setpoint", "rates", "--out",
                              str(tmp_path / "o")])
    assert res.exit_code == 2 and "'rates' is not one of" in " ".join(res.output.split())


def test_hw_check_reports_the_simulated_radio():
    res = runner.invoke(app, ["hw", "check", "--uri", "sim://", "--latency", "0.06",
                              "--packet-loss", "0.2"])
    assert res.exit_code == 0, res.output
    assert "latency 60 ms each way, loss 20.0%" in " ".join(res.output.split())


def test_hw_fly_hands_the_radio_and_the_setpoint_to_the_flight(monkeypatch, tmp_path):
    seen = {}

    def fake_fly(link, cfg, estimator, sc, **kw):
        seen.update(link=link, cfg=cfg, **kw)
        raise FlightRefused("stopped by the test")

    monkeypatch.setattr(hw, "fly_over_link", fake_fly)
    res = runner.invoke(app, ["hw", "fly", "--uri", "sim://", "--trajectory", "hover",
                              "--latency", "0.06", "--packet-loss", "0.25", "--setpoint",
                              "attitude", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "stopped by the test" in res.output
    link, cfg = seen["link"], seen["cfg"]
    assert isinstance(link, SimCrazyflie) and link.cfg is cfg
    for way in (cfg.uplink, cfg.downlink):
        assert int(way.latency_frames) == 3 and float(way.loss_prob) == pytest.approx(0.25)
    assert seen["setpoint"] == "attitude"
