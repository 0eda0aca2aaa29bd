"""`cnmhe replay`: the example logs end to end, and clear errors for bad input."""

import json

import pytest
from typer.testing import CliRunner

import cnmhe.cli._logs as log_commands
from cnmhe.cli import app
from cnmhe.estimation._ekf_dist import DisturbanceEKF
from cnmhe.estimation._zero import ZeroEstimator
from cnmhe.logs._estimators import baseline_estimators, example_log_paths

runner = CliRunner()


def test_baselines_are_the_ekf_and_the_fixed_weight_mhe_on_the_logs_vehicle():
    from cnmhe.dynamics import crazyflie21
    from cnmhe.estimation._mhe_estimators import FixedWeightMHE

    v = crazyflie21()
    ests = baseline_estimators(v)
    assert list(ests) == ["ekf", "mhe"]
    assert isinstance(ests["ekf"], DisturbanceEKF) and isinstance(ests["mhe"], FixedWeightMHE)
    assert ests["mhe"].cfg.vehicle.mass == v.mass == ests["ekf"].vehicle.mass


@pytest.mark.slow
def test_replay_example_prints_the_rmse_table_and_writes_files(tmp_path, monkeypatch):
    # The CLI's own estimators, swapped for two cheap ones: this tests the command, not them.
    monkeypatch.setattr(log_commands, "baseline_estimators",
                        lambda vehicle, exact=False: {"ekf": DisturbanceEKF(vehicle),
                                         "zero": ZeroEstimator()})
    out = tmp_path / "replay"
    r = runner.invoke(app, ["replay", "--example", "--out", str(out)])
    assert r.exit_code == 0, r.output
    for word in ("force RMSE", "per context", "pooled", "ekf",
                 "zero", "lp2Hz", "all", "[mN]"):
        assert word in r.output
    assert "left_crosswind_high" in (out / "summary.md").read_text()
    summary = json.loads((out / "summary.json").read_text())
    assert len(summary["flights"]) == len(example_log_paths()) == 7
    assert summary["overall"]["ekf"]["mean"] < summary["overall"]["zero"]["mean"]
    assert summary["pooled"]["all"]["ekf"]["rmse"] < summary["pooled"]["all"]["zero"]["rmse"]
    assert (out / "rmse.png").is_file() and (out / "summary.md").is_file()


@pytest.mark.parametrize("args,match", [
    ([], "give one or more LOG files, or --example"),
    (["--example", "--bank", "bank/"], "is not a model bank"),
    (["nowhere.parquet"], "no flight log at"),
])
def test_replay_errors_are_clear(args, match, tmp_path):
    r = runner.invoke(app, ["replay", *args, "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert match in " ".join(r.output.split())
    assert not (tmp_path / "o").exists()


def test_replay_refuses_a_broken_log_naming_the_problem(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("t,p_x\n0.0,1.0\n0.02,1.0\n")
    r = runner.invoke(app, ["replay", str(bad), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    text = " ".join(r.output.split())
    assert "no metadata" in text and "bad.csv" in text


def test_a_model_file_becomes_a_neuromhe_with_its_weights(tmp_path):
    import jax
    import jax.numpy as jnp
    import numpy as np

    from cnmhe.dynamics import crazyflie21
    from cnmhe.estimation._mhe_estimators import NeuroMHE
    from cnmhe.estimation._protocol import DownlinkMeas
    from cnmhe.estimation._weights import WeightMap, default_theta
    from cnmhe.learning._artifact import save_model
    from cnmhe.learning._nets import build_net, net_spec
    from cnmhe.logs._estimators import model_estimator

    net = build_net("fixed", jax.random.key(0), WeightMap(horizon=10))
    path = save_model(tmp_path / "m.zip", net, {
        "kind": "fixed", "context": "headwind_low", "net": net_spec("fixed"),
        "weightmap": {"horizon": 10}, "mhe": {"horizon": 10, "dt": 0.02}})
    v = crazyflie21()
    name, est = model_estimator(path, v)
    assert name == "fixed-headwind_low" and isinstance(est, NeuroMHE)
    assert est.cfg.horizon == 10 and est.cfg.vehicle.mass == v.mass
    z3 = jnp.zeros(3)
    meas = DownlinkMeas(z3, z3, jnp.array([1.0, 0, 0, 0]), jnp.asarray(0.28), z3,
                        jnp.asarray(True))
    theta = est.theta(est.init(meas), meas)
    np.testing.assert_allclose(theta, default_theta(), rtol=1e-9)
    (tmp_path / "broken.zip").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable model archive"):
        model_estimator(tmp_path / "broken.zip", v)
