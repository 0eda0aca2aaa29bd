"""`cnmhe train --logs DIR --init TUNED`: training from logs that starts at a tuned theta.

The start is the theta of a fixed model file (`cnmhe tune`), exactly (a fixed net; a weight
network's last-layer bias), the default start is unchanged, the model file says where it
started, and a missing file, a network instead of a fixed theta, or a theta of another vehicle
is refused before any training, naming --init, the file and the fix.
"""

import json
import zipfile

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from typer.testing import CliRunner

from cnmhe.cli import app
from cnmhe.estimation import MHEConfig, WeightMap, default_theta
from cnmhe.learning import TrainConfig, build_net, model_meta, save_model
from cnmhe.logs import (
    LogTraining,
    check_log_folder,
    default_log_config,
    load_log_set,
    save_tuned,
    start_network,
    theta_of,
    training_flights,
    tuned_start,
)
from flightfixtures import write_wind_logs

runner = CliRunner()
WM = WeightMap(horizon=10)
# a tuned theta far enough from the hand-tuned one that a start at either is told apart
FIGURES = {"rw_force": 0.005, "prior_force": 0.04, "sigma_v": 0.1, "gamma": 0.8}


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("initlogs")
    write_wind_logs(d, seeds=(0, 1), seconds=3.0)  # a 2 kg generic vehicle
    return d


@pytest.fixture(scope="module")
def logset(log_dir):
    return load_log_set(check_log_folder(log_dir))


def _vehicle_record(mass, inertia):
    return {"mass": float(mass), "inertia": np.asarray(inertia, float).tolist()}


def tuned_file(path, vehicle_record):
    fit = {"theta": theta_of(FIGURES), "figures": FIGURES, "loss_n": 0.1, "start": 0.2,
           "wall_s": 1.0, "contexts": ["calm"], "logs": []}
    if vehicle_record is not None:
        fit["vehicle"] = vehicle_record
    return save_tuned(path, fit)


@pytest.fixture(scope="module")
def tuned(logset, tmp_path_factory):
    v = logset.vehicle
    return tuned_file(tmp_path_factory.mktemp("tuned") / "tuned.cnmhe",
                      _vehicle_record(v.mass, v.inertia))


def theta_at(net, features):
    return np.asarray(WM(net(features)))


def test_a_fixed_theta_starts_exactly_at_the_tuned_theta(logset, tuned):
    cfg = default_log_config(episodes=1, net="fixed")
    net, start = start_network(cfg, logset.vehicle, tuned)
    for f in (jnp.zeros(6), jnp.arange(6.0)):
        np.testing.assert_allclose(theta_at(net, f), theta_of(FIGURES), rtol=1e-12)
    assert start["kind"] == "fixed" and start["model"] == str(tuned)
    assert len(start["model_sha256"]) == 64 and start["figures"] == FIGURES
    np.testing.assert_allclose(start["theta"], theta_of(FIGURES), rtol=1e-12)


def test_a_network_starts_at_the_tuned_theta(logset, tuned):
    cfg = default_log_config(episodes=1)
    net, _ = start_network(cfg, logset.vehicle, tuned)
    # the untrained output is the last layer's bias (the tuned theta, exactly) plus small
    # random weights times the hidden layer; without those it is the tuned theta exactly
    flat = eqx.tree_at(lambda n: n.layers[2].weight, net, jnp.zeros_like(net.layers[2].weight))
    f = jnp.array([0.5, -0.2, 0.1, 0.3, 0.0, -0.4])
    np.testing.assert_allclose(theta_at(flat, f), theta_of(FIGURES), rtol=1e-10)
    np.testing.assert_allclose(theta_at(net, f), theta_of(FIGURES), rtol=0.05)


def test_the_default_start_is_the_hand_tuned_network_unchanged(logset):
    cfg = default_log_config(episodes=1)
    net, start = start_network(cfg, logset.vehicle)
    ref = build_net("weightnet", jax.random.key(cfg.init_seed), WM, 0.02, features=cfg.features)
    assert all(np.array_equal(a, b) for a, b in zip(jax.tree.leaves(net), jax.tree.leaves(ref),
                                                     strict=True))
    assert start["kind"] == "hand"
    np.testing.assert_array_equal(start["theta"], np.asarray(default_theta(0.02)))


def test_the_model_file_records_where_it_started(logset, tuned):
    idx = logset.train["calm"]
    fl = training_flights([logset.preps[i] for i in idx], [logset.names[i] for i in idx])
    cfg = default_log_config(episodes=1)
    _, start = start_network(cfg, logset.vehicle, tuned)
    meta = LogTraining(fl, "calm", cfg, logset.vehicle, start).meta(0)
    assert meta["training"]["start"] == start
    assert "logs" in meta["training"] and meta["training"]["source"] == "logs"


def test_the_tuned_model_file_records_its_vehicle(logset, tuned):
    meta = json.loads(zipfile.ZipFile(tuned).read("meta.json"))
    assert meta["kind"] == "fixed"
    assert meta["vehicle"]["mass"] == pytest.approx(2.0)


def _network_file(path):
    cfg = TrainConfig(net="weightnet", features="paper")
    net = build_net("weightnet", jax.random.key(0), WM, 0.02)
    return save_model(path, net, model_meta(cfg, MHEConfig(), "calm", [], True))


@pytest.mark.parametrize("case,match", [
    ("missing", "no such file; give the fixed model `cnmhe tune --logs DIR --out OUT` writes"),
    ("network", "a model of kind 'neuromhe', not a fixed theta"),
    ("heavier", "fitted on a vehicle of 5 kg"),
    ("no_vehicle", "does not say which vehicle it was fitted on"),
    ("not_a_model", "not a readable model archive"),
])
def test_a_bad_init_is_refused_before_training(case, match, log_dir, logset, tmp_path):
    path = tmp_path / f"{case}.cnmhe"
    if case == "network":
        _network_file(path)
    elif case == "heavier":
        tuned_file(path, _vehicle_record(5.0, logset.vehicle.inertia))
    elif case == "no_vehicle":
        tuned_file(path, None)
    elif case == "not_a_model":
        path.write_text("hello")
    with pytest.raises(ValueError, match="--init"):
        tuned_start(path, logset.vehicle, 10, 0.02)
    out = tmp_path / "o"
    r = runner.invoke(app, ["train", "--logs", str(log_dir), "--context", "calm", "--init",
                            str(path), "--out", str(out)])
    text = " ".join(r.output.split())
    assert r.exit_code == 2, r.output
    assert f"--init {path}" in text and match in text
    assert not out.exists()


def test_init_without_logs_is_refused(tuned, tmp_path):
    r = runner.invoke(app, ["train", "--context", "no_wind", "--init", str(tuned), "--out",
                            str(tmp_path / "o")])
    assert r.exit_code == 2 and "give --logs DIR too" in " ".join(r.output.split())


@pytest.mark.slow
def test_cli_trains_from_the_tuned_theta(log_dir, tuned, tmp_path):
    out = tmp_path / "bank"
    r = runner.invoke(app, ["train", "--logs", str(log_dir), "--context", "calm", "--init",
                            str(tuned), "--episodes", "1", "--out", str(out)])
    assert r.exit_code == 0, r.output
    meta = json.loads(zipfile.ZipFile(out / "models" / "calm.cnmhe").read("meta.json"))
    start = meta["training"]["start"]
    assert start["kind"] == "fixed" and start["model"] == str(tuned)
    np.testing.assert_allclose(start["theta"], theta_of(FIGURES), rtol=1e-12)
    summary = json.loads((out / "models" / "calm.logs.json").read_text())
    assert summary["start"]["model"] == str(tuned)
    assert "started at the tuned theta" in r.output


@pytest.mark.slow
def test_replay_keeps_two_models_of_one_name_apart(log_dir, tuned, tmp_path):
    """A tuned theta and a network trained from it share kind and context names often (two
    runs of one context): replay numbers the second instead of dropping the first."""
    log = sorted(log_dir.glob("calm_*.parquet"))[0]
    r = runner.invoke(app, ["replay", str(log), "--model", str(tuned), "--model", str(tuned),
                            "--out", str(tmp_path / "r")])
    assert r.exit_code == 0, r.output
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    names = summary["estimators"]
    assert "fixed-tuned" in names and "fixed-tuned-2" in names
    rmse = summary["flights"][0]["rmse"]
    assert rmse["fixed-tuned"] == rmse["fixed-tuned-2"]
