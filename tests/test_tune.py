"""`cnmhe tune --logs`: one fixed theta fitted to the training logs (issue 14, item 3)."""

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from cnmhe.cli import app
from cnmhe.estimation import default_theta
from cnmhe.logs import (
    check_log_folder,
    fit_theta,
    load_log_set,
    model_estimator,
    pooled_by_context,
    save_tuned,
    theta_of,
    training_digests,
)
from cnmhe.logs._tune import TUNED
from flightfixtures import write_wind_logs


@pytest.fixture(scope="module")
def logset(tmp_path_factory):
    d = tmp_path_factory.mktemp("tune")
    # noisy velocity: the hand-tuned force random walk is then too eager
    write_wind_logs(d, seeds=(0, 1), seconds=5.0, sigma_v=0.03)
    return load_log_set(check_log_folder(d))


def test_the_reference_figures_give_the_hand_tuned_theta():
    np.testing.assert_array_equal(theta_of(TUNED), default_theta(0.02))


@pytest.mark.slow
def test_fit_lowers_the_training_loss_and_writes_a_replayable_model(logset, tmp_path):
    fit = fit_theta(logset, factors=(0.25, 1.0, 4.0), gammas=(0.9,), sweeps=1)
    assert fit["loss_n"] <= fit["start"] and fit["evaluations"] >= 5
    assert [d["name"] for d in fit["logs"]] == [logset.names[i] for c in logset.contexts
                                                for i in logset.train[c]]
    path = save_tuned(tmp_path / "models" / "tuned.cnmhe", fit)
    name, est = model_estimator(path, logset.vehicle)
    assert name == "fixed-tuned"
    np.testing.assert_allclose(np.asarray(est.weightmap(est.net(np.zeros(6)))), fit["theta"],
                               rtol=1e-9)
    assert training_digests(path) == {d["sha256"] for d in fit["logs"]}
    rows = pooled_by_context(logset, est)
    assert set(rows) == {*logset.contexts, "all"} and all(v > 0 for v in rows.values())


@pytest.mark.slow
def test_tune_command_prints_the_validation_table(logset, tmp_path):
    folder = logset.paths[0].parent
    r = CliRunner().invoke(app, ["tune", "--logs", str(folder), "--out", str(tmp_path / "t")])
    assert r.exit_code == 0, r.output
    s = json.loads((tmp_path / "t" / "tuned.json").read_text())
    assert s["train_loss_n"] <= s["hand_tuned_train_loss_n"]
    assert set(s["pooled_force_rmse_n"]) == {"zero", f"lp{s['lowpass_cutoff_hz']:g}Hz".replace(
        ".", "_"), "ekf", "mhe", "tuned"}
    assert "tuned" in r.output and "pooled force RMSE on the validation logs" in r.output


def test_tune_refuses_no_sweeps(logset, tmp_path):
    folder = logset.paths[0].parent
    r = CliRunner().invoke(app, ["tune", "--logs", str(folder), "--sweeps", "0", "--out",
                                 str(tmp_path / "t")])
    assert r.exit_code == 2 and "--sweeps 0: give at least one sweep" in r.output
    assert not (tmp_path / "t").exists()
