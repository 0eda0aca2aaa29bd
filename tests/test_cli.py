"""The `cnmhe` command: listings, a real flight with its files, and clear errors."""

import json
import subprocess
import sys
from pathlib import Path

import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from cnmhe.cli import app

runner = CliRunner()


def test_contexts_and_envs_list_everything():
    r = runner.invoke(app, ["contexts"])
    assert r.exit_code == 0
    for name in ("no_wind", "left_crosswind_low", "downdraft_high"):
        assert name in r.output
    r = runner.invoke(app, ["envs"])
    assert r.exit_code == 0 and all(str(i) in r.output for i in (1, 2, 3))


@pytest.mark.slow
def test_the_installed_cnmhe_command_runs_in_a_fresh_process():
    """The `cnmhe` entry point itself (the other tests call the app in this process)."""
    exe = Path(sys.executable).with_name("cnmhe")
    assert exe.is_file(), f"no cnmhe script beside {sys.executable}: pip install -e ."
    r = subprocess.run([str(exe), "contexts"], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "no_wind" in r.stdout and "downdraft_high" in r.stdout


@pytest.mark.slow
def test_fly_writes_metrics_log_and_pictures(tmp_path):
    out = tmp_path / "hover"
    r = runner.invoke(app, ["fly", "--env", "2", "--trajectory", "hover", "--corner", "1",
                            "--seed", "7", "--out", str(out)])
    assert r.exit_code == 0, r.output
    m = json.loads((out / "metrics.json").read_text())
    for key in ("rmse_ape", "max_ape", "crashed", "duration_s"):
        assert key in m
    # the calibrated lab: position setpoints lag the climb and the fans push (paper: 0.16 m)
    assert m["crashed"] is False and 0 < m["rmse_ape"] < 0.3 and m["max_ape"] >= m["rmse_ape"]
    assert 10 < m["duration_s"] < 13
    t = pq.read_table(out / "flight.parquet")
    assert t.num_rows == m["n_frames"]
    assert {"p_w_x", "p_ref_z", "F_true_w_y", "context", "crashed"} <= set(t.column_names)
    for png in ("path3d.png", "ape.png"):
        assert (out / png).stat().st_size > 10_000


def _words(text: str) -> str:
    """A message as one line of words (Typer boxes a usage error and wraps it)."""
    return " ".join(text.replace("\u2502", " ").split())


@pytest.mark.parametrize("args,match", [
    (["--env", "4"], "allowed: [1, 2, 3]"),
    (["--trajectory", "circle"], "'circle' is not one of 'hover', 'square', 'figure8', 'line'"),
    (["--method", "pid"], "'pid' is not one of 'base', 'mhe', 'neuromhe'"),
    (["--vehicle", "x9"], "'x9' is not one of 'crazyflie21'"),
    (["--context", "storm"], "no_wind"),
    (["--seed", "-1"], "--seed"),
    (["--packet-loss", "1.0"], "--packet-loss 1.0: a probability lies in [0, 1)"),
    (["--latency", "-0.1"], "--latency -0.1: give a latency >= 0 s"),
    (["--method", "base", "--model", "m.eqx"], "uses no model"),
])
def test_bad_input_is_named(args, match):
    r = runner.invoke(app, ["fly", *args])
    assert r.exit_code == 2
    assert match in _words(r.stderr)  # errors go to standard error
    assert "Config" not in r.stderr  # in the user's words, not an internal class


@pytest.mark.parametrize("args,match", [
    (["--method", "neuromhe"], "needs --model"),
    (["--method", "k"], "needs --bank"),
    (["--method", "full", "--bank", "nowhere"], "no manifest.json"),
    (["--method", "mhe", "--bank", "b"], "takes --model"),
])
def test_methods_that_need_files_say_so(args, match):
    r = runner.invoke(app, ["fly", *args])
    assert r.exit_code == 2
    assert match in " ".join(r.output.split())


def test_select_and_train_refuse_bad_input(tmp_path):
    r = runner.invoke(app, ["select", "--budget", "0", "--out", str(tmp_path), "--executor",
                            "serial"])
    assert r.exit_code == 2 and "1..13" in " ".join(r.output.split())
    r = runner.invoke(app, ["select", "--executor", "slurm"])
    assert r.exit_code == 2 and "'slurm' is not one of 'serial', 'local', 'ray'" in _words(r.output)
    r = runner.invoke(app, ["train", "--context", "monsoon"])
    assert r.exit_code == 2 and "no_wind" in r.output
    r = runner.invoke(app, ["train", "--context", "no_wind", "--loss", "vibes"])
    assert r.exit_code == 2
    assert "'vibes' is not one of 'closed_loop', 'paper', 'blend'" in _words(r.output)
    r = runner.invoke(app, ["table", str(tmp_path)])
    assert r.exit_code == 2 and "no manifest.json" in " ".join(r.output.split())
