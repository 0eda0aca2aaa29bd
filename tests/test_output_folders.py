"""Output folders as a contract: checked before any work, one writer at a time, a replaced folder
never mixes two runs, and the CLI says all of it in words on standard error."""

import json
import os
import subprocess
import sys

import pytest
from typer.testing import CliRunner

from cnmhe.cli import app
from cnmhe.cli._outdir import (
    OutputFolderError,
    check_output_folder,
    lock_owner,
    output_folder,
)

runner = CliRunner()


@pytest.fixture
def live_pid():
    """A process that lives while the test runs (the 'other' writer)."""
    p = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    yield p.pid
    p.kill()
    p.wait()


def _hold_lock(out, pid):
    (out.parent / f".{out.name}.lock").write_text(
        json.dumps({"pid": pid, "command": "cnmhe train --context all", "started": "now"}))


def test_an_existing_file_is_refused_before_any_work(tmp_path):
    f = tmp_path / "taken"
    f.write_text("x")
    with pytest.raises(OutputFolderError, match="is a file, not a folder"):
        check_output_folder(f, "replace")


def test_fly_into_a_file_fails_before_flying(tmp_path, monkeypatch):
    import cnmhe.cli._sim as sim_commands

    def no_flight(*a, **k):
        raise AssertionError("flew although --out was unusable")

    monkeypatch.setattr(sim_commands, "fly_one", no_flight)
    f = tmp_path / "taken"
    f.write_text("x")
    r = runner.invoke(app, ["fly", "--trajectory", "hover", "--out", str(f)])
    assert r.exit_code == 2
    assert "is a file, not a folder" in r.stderr and "Traceback" not in r.output


def test_recognition_into_a_file_fails_before_flying(tmp_path):
    f = tmp_path / "taken"
    f.write_text("x")
    r = runner.invoke(app, ["recognition", str(tmp_path / "nobank"), "--out", str(f)])
    assert r.exit_code == 2 and "Traceback" not in r.output


def test_a_second_writer_is_refused_while_the_first_lives(tmp_path, live_pid):
    out = tmp_path / "bank"
    _hold_lock(out, live_pid)
    with pytest.raises(OutputFolderError, match=f"pid {live_pid}"):
        with output_folder(out, "update"):
            pass
    r = runner.invoke(app, ["train", "--context", "no_wind", "--out", str(out)])
    assert r.exit_code == 2
    assert "being written by another cnmhe run" in r.stderr
    assert not (out / "models").exists()


def test_a_dead_writers_lock_is_taken_over_and_released(tmp_path):
    out = tmp_path / "bank"
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    _hold_lock(out, p.pid)  # that process is gone: a killed run
    assert lock_owner(out) is None
    with output_folder(out, "update") as dest:
        assert dest == out and lock_owner(out)["pid"] == os.getpid()
    assert not (tmp_path / ".bank.lock").exists()


def test_replace_needs_force_and_swaps_the_whole_folder(tmp_path):
    out = tmp_path / "run"
    with output_folder(out, "replace") as dest:
        assert dest != out and not out.exists()  # staging until the run ends
        (dest / "a.txt").write_text("first")
        (dest / "old_only.txt").write_text("first")
    assert (out / "a.txt").read_text() == "first"
    with pytest.raises(OutputFolderError, match="--force"):
        check_output_folder(out, "replace")
    with output_folder(out, "replace", force=True) as dest:
        (dest / "a.txt").write_text("second")
    assert sorted(p.name for p in out.iterdir()) == ["a.txt"]  # nothing left of the first run
    assert (out / "a.txt").read_text() == "second"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]  # no staging, lock or old folder


def test_a_failed_run_leaves_the_previous_folder_untouched(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("previous")
    with pytest.raises(RuntimeError), output_folder(out, "replace", force=True) as dest:
        (dest / "estimates.parquet").write_text("half")
        raise RuntimeError("killed")
    assert [p.name for p in out.iterdir()] == ["summary.json"]
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


@pytest.mark.slow
def test_a_killed_run_leaves_the_previous_folder_untouched(tmp_path):
    """A SIGKILL-like exit (no clean-up) inside the run: OUT is as it was; the lock it left is
    taken over by the next run."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text("previous")
    code = ("import os, sys; from cnmhe.cli._outdir import output_folder\n"
            f"with output_folder({str(out)!r}, 'replace', force=True) as d:\n"
            "    (d / 'estimates.parquet').write_text('half'); os._exit(9)\n")
    assert subprocess.run([sys.executable, "-c", code]).returncode == 9
    assert [p.name for p in out.iterdir()] == ["summary.json"]
    with output_folder(out, "replace", force=True) as dest:
        (dest / "summary.json").write_text("new")
    assert (out / "summary.json").read_text() == "new"


def test_cli_replace_without_force_names_the_flag(tmp_path):
    out = tmp_path / "replay"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    r = runner.invoke(app, ["replay", "--example", "--out", str(out)])
    assert r.exit_code == 2 and "--force" in r.stderr
