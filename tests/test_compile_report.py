"""CNMHE_COMPILE_LOG and scripts/compile_report.py: a process records what it traced and
compiled, and the report sums a run's lines by test file, command and program."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

import compile_report  # noqa: E402


def test_a_process_appends_its_compiles_at_exit(tmp_path):
    log = tmp_path / "compiles.jsonl"
    code = ("import cnmhe; cnmhe.configure(); import jax\n"
            "def twice(x): return 2.0 * x\n"
            "jax.jit(twice)(1.0)")
    env = {**os.environ, "CNMHE_COMPILE_LOG": str(log), "CNMHE_JAX_CACHE": "",
           "PYTEST_CURRENT_TEST": "tests/test_x.py::test_y (call)"}
    subprocess.run([sys.executable, "-c", code], env=env, check=True, timeout=120)
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    mine = [r for r in rows if "twice" in r["fun"]]
    assert {r["kind"] for r in mine} == {"trace", "lower", "compile"}
    assert all(r["s"] >= 0 and r["test"] == "tests/test_x.py::test_y (call)" for r in mine)
    assert all(r["command"].endswith("-c") for r in rows)


@pytest.mark.slow
def test_a_process_killed_by_a_signal_keeps_what_it_flushed(tmp_path):
    """A worker that dies by a signal runs no exit hook: every FLUSH_EVERY events are written
    as they come, so the log keeps all but its last few (here 70 programs make at least 210
    events: the first 200 are written at the flush, the rest die with the process)."""
    log = tmp_path / "compiles.jsonl"
    code = ("import os, signal; import cnmhe; cnmhe.configure(); import jax\n"
            "from cnmhe.runtime import _setup\n"
            "assert _setup.FLUSH_EVERY == 200\n"
            "for k in range(70): jax.jit(lambda x, k=k: x * k)(1.0)\n"
            "os.kill(os.getpid(), signal.SIGKILL)")
    env = {**os.environ, "CNMHE_COMPILE_LOG": str(log), "CNMHE_JAX_CACHE": ""}
    r = subprocess.run([sys.executable, "-c", code], env=env, timeout=120)
    assert r.returncode == -9
    rows = [json.loads(line) for line in log.read_text().splitlines()]
    lambdas = [x for x in rows if "lambda" in x["fun"]]
    assert len(rows) == 200 and 150 <= len(lambdas) <= 200  # one flush, no exit hook


def test_the_report_sums_by_file_command_and_program(tmp_path, capsys):
    log = tmp_path / "compiles.jsonl"
    lines = [
        {"kind": "trace", "s": 1.0, "fun": "f", "test": "tests/test_a.py::t (call)"},
        {"kind": "compile", "s": 4.0, "fun": "jit(f)", "test": "tests/test_a.py::t (call)"},
        {"kind": "compile", "s": 2.5, "fun": "jit(f)", "test": "tests/test_a.py::u (call)"},
        {"kind": "lower", "s": 0.5, "fun": "jit(g)", "test": ""},
    ]
    log.write_text("".join(json.dumps({**r, "pid": 1, "command": "cnmhe fly"}) + "\n"
                           for r in lines) + "{not json\n")
    assert compile_report.main([str(log)]) == 0
    out = capsys.readouterr()
    assert "not a JSON line" in out.err
    assert "trace 1 s, lower 0 s, compile 6 s (2 compiles or cache loads)" in out.out
    rows = {line.split()[0]: line.split()[1:] for line in out.out.splitlines() if line.strip()}
    assert rows["tests/test_a.py"] == ["1.0", "0.0", "6.5", "2"]
    assert rows["f"] == ["1.0", "0.0", "6.5", "2"]  # a trace of f and the compiles of jit(f)
    assert rows["(no"] == ["test)", "0.0", "0.5", "0.0", "0"]
    assert compile_report.main([str(tmp_path / "missing.jsonl")]) == 2
