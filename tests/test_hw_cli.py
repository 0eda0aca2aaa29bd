"""`cnmhe hw check` and `cnmhe hw fly` over sim://, their refusals at the boundary, and the
flight written as `cnmhe fly` writes one (metrics.json, flight.parquet, log.parquet)."""

import importlib.util
import json

import pytest
from typer.testing import CliRunner

from cnmhe.cli import app
from cnmhe.dynamics import crazyflie21
from cnmhe.experiments import loop_config, resolve_method
from cnmhe.hardware import SimCrazyflie, fly_over_link
from cnmhe.hardware._write import write_link_flight
from cnmhe.io import read_log
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab

runner = CliRunner()


def test_hw_check_on_the_simulated_crazyflie():
    res = runner.invoke(app, ["hw", "check", "--uri", "sim://"])
    assert res.exit_code == 0, res.output
    assert "ready to fly" in res.output and "battery" in res.output


@pytest.mark.parametrize("args, message", [
    (["hw", "check", "--uri", "tcp://1.2.3.4"], "--uri 'tcp://1.2.3.4': use sim://"),
    (["hw", "fly", "--uri", "nothing"], "--uri 'nothing': use sim://"),
    (["hw", "fly", "--uri", "sim://", "--min-battery", "9"],
     "--min-battery 9.0: give a value in [0.0, 5.0]"),
    (["hw", "fly", "--uri", "sim://", "--max-tilt", "1"], "--max-tilt 1.0: give a value in"),
    (["hw", "fly", "--uri", "sim://", "--seed", "-1"], "--seed must be >= 0, got -1"),
    (["hw", "fly", "--uri", "sim://", "--method", "neuromhe"], "--method neuromhe needs --model"),
    (["hw", "fly", "--uri", "sim://", "--method", "k"], "--method k needs --bank BANK"),
    (["hw", "fly", "--uri", "sim://", "--context", "gale"], "gale"),
])
def test_bad_arguments_are_refused_naming_the_option(args, message, tmp_path):
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "o")] if args[1] == "fly"
                        else args)
    assert res.exit_code == 2, res.output
    assert message in " ".join(res.output.split()), res.output
    assert not (tmp_path / "o").exists()  # refused before anything was written


@pytest.mark.skipif(importlib.util.find_spec("cflib") is not None, reason="cflib installed")
def test_a_radio_uri_without_cflib_says_how_to_install_it(tmp_path):
    res = runner.invoke(app, ["hw", "fly", "--uri", "radio://0/80/2M/E7E7E7E7E7",
                              "--trajectory", "hover", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "pip install 'contextual-neuromhe[hardware]'" in " ".join(res.output.split())
    assert not (tmp_path / "o").exists()


def test_full_is_not_a_link_method(tmp_path):
    res = runner.invoke(app, ["hw", "fly", "--uri", "sim://", "--method", "full",
                              "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "full" in res.output


def test_low_battery_refusal_is_a_clean_error(tmp_path):
    # the simulated battery holds 4.1 V: a 4.5 V limit refuses the take-off
    res = runner.invoke(app, ["hw", "fly", "--uri", "sim://", "--min-battery", "4.5",
                              "--trajectory", "hover", "--out", str(tmp_path / "o")])
    assert res.exit_code == 2
    assert "battery 4.10 V is below the take-off limit 4.50 V" in " ".join(res.output.split())
    assert not (tmp_path / "o").exists()


@pytest.fixture(scope="module")
def short_flight():
    lab = default_lab()
    m = resolve_method("base", lab=lab)
    cfg = loop_config(m, lab)
    sc = environment_scenario(3, "hover", n_frames=250, lab=lab)  # the safety tests' shapes
    link = SimCrazyflie(cfg, sc, seed=1)
    link.connect()
    flight = fly_over_link(link, cfg, m.estimator, sc, n_frames=100)
    return flight, link.truth(), cfg, sc, lab


@pytest.mark.slow
@pytest.mark.parametrize("with_truth", [True, False])
def test_written_like_cnmhe_fly_and_the_log_reads_back(short_flight, tmp_path, with_truth):
    flight, truth, cfg, sc, lab = short_flight
    meta = {"uri": "sim://", "method": "base", "trajectory": "hover"}
    metrics = write_link_flight(flight, tmp_path, meta, params=crazyflie21(),
                                has_estimate=False, truth=truth if with_truth else None,
                                cfg=cfg, log_context="no_wind",
                                bounds=(sc.bounds_lo, sc.bounds_hi), lab=lab)
    for name in ("metrics.json", "flight.parquet", "log.parquet", "path3d.png", "ape.png"):
        assert (tmp_path / name).is_file(), name
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["ape_of"] == ("simulator truth" if with_truth else "vehicle's own estimate")
    assert on_disk["outcome"] == "completed" and on_disk["events"] == []
    t = on_disk["loop_timing_ms"]
    assert t["frames"] == 100 and t["p50_ms"] <= t["p99_ms"] <= t["max_ms"]
    assert on_disk["rmse_ape"] == pytest.approx(metrics["rmse_ape"]) and metrics["rmse_ape"] > 0
    log = read_log(tmp_path / "log.parquet")  # validated on the way in
    assert len(log.t) == len(flight.t) and log.meta.context == "no_wind"
    # cut short at 2 s in the air, the flight landed before the motors stopped
    assert (flight.phase[:100] == "fly").all() and (flight.phase[100:] == "land").all()
    assert len(flight.t) > 100 and truth.p_w[len(flight.t) - 1, 2] < 0.03


@pytest.mark.slow
def test_hw_fly_over_sim_writes_the_run(tmp_path):
    res = runner.invoke(app, ["hw", "fly", "--uri", "sim://", "--trajectory", "hover",
                              "--method", "base", "--out", str(tmp_path / "run")])
    assert res.exit_code == 0, res.output
    assert "completed: RMSE APE" in res.output and "off-board step per frame" in res.output
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["uri"] == "sim://" and m["outcome"] == "completed" and not m["crashed"]
