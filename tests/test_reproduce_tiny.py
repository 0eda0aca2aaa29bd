"""The whole pipeline on a tiny configuration: two contexts, one environment, one trajectory,
one short training episode. It trains, builds V and the banks, flies every method, writes the
report; the same command twice gives the same numbers; the artifacts hold what they should."""

import json

import numpy as np
import pytest

from cnmhe.contextual._bank import load_bank
from cnmhe.experiments._reproduce import METHODS, reproduce
from test_readme_commands import REPRODUCE, SMALL, readme_commands, run_as_typed

TINY = dict(quick=True, seeds=2, executor="serial", contexts=["no_wind", "headwind_high"],
            envs=[3], trajectories=["square"], episodes=1, samples=1, windows=2, budget=2,
            say=lambda msg: None)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Runs a and b are the README's `cnmhe reproduce` line as a user types it (with the small
    options of test_readme_commands, which are TINY's), in two folders, each its own process."""
    out = []
    for name in ("user", "user_b"):
        user = tmp_path_factory.mktemp(name)
        code, output = run_as_typed(REPRODUCE, SMALL[REPRODUCE], user)
        assert code == 0, output[-3000:]
        out.append(user / "runs" / "reproduce")
    a, b = out
    return (a, json.loads((a / "manifest.json").read_text()),
            b, json.loads((b / "manifest.json").read_text()))


def test_the_readme_line_is_the_tiny_configuration():
    assert REPRODUCE in readme_commands()
    opts = SMALL[REPRODUCE]
    value = lambda flag: opts[opts.index(flag) + 1]
    assert value("--contexts").split(",") == TINY["contexts"]
    assert [int(value("--envs"))] == TINY["envs"] and [value("--trajectories")] == \
        TINY["trajectories"]
    assert "--quick" in opts and value("--executor") == TINY["executor"]
    for key in ("seeds", "episodes", "samples", "windows", "budget"):
        assert int(value(f"--{key}")) == TINY[key]


@pytest.mark.slow  # two whole reproduce runs
def test_same_command_twice_gives_the_same_numbers(runs):
    a, ma, b, mb = runs
    assert ma["input_hash"] == mb["input_hash"]
    assert ma["weights_hash"] == mb["weights_hash"]  # the same trained weights
    assert (a / "table1.csv").read_text() == (b / "table1.csv").read_text()
    assert json.loads((a / "headline.json").read_text()) == \
        json.loads((b / "headline.json").read_text())
    va = json.loads((a / "bank" / "V.json").read_text())
    vb = json.loads((b / "bank" / "V.json").read_text())
    assert va == vb


@pytest.mark.slow  # two whole reproduce runs
def test_bank_table_and_selection(runs):
    a, m, _, _ = runs
    bank = load_bank(a / "bank")
    assert bank.contexts == ["no_wind", "headwind_high"]
    V = np.asarray(bank.table.values)
    assert V.shape == (2, 2) and np.all(np.isfinite(V)) and np.all(V > 0)
    sel = bank.manifest.selection
    assert set(sel) == {"gp", "random", "kmedian"}
    assert sorted(sel["gp"]["names"]) == ["headwind_high", "no_wind"]
    assert bank.manifest.source == "sim" and bank.manifest.full and bank.manifest.budget == 2
    assert len(bank.manifest.recognizer.prototypes) == 13


@pytest.mark.slow  # two whole reproduce runs
def test_every_method_flew_every_seed_and_the_report_shows_them(runs):
    a, m, _, _ = runs
    rows = []
    for name in METHODS:
        rows += json.loads((a / "flights" / f"{name}.json").read_text())["rows"]
    assert len(rows) == len(METHODS) * 2
    assert all(r["env"] == 3 and r["trajectory"] == "square" for r in rows)
    assert all((r["rmse_ape"] or 0) < 0.3 for r in rows)
    csv = (a / "table1.csv").read_text()
    for label in ("Base Controller", "OneContext-NeuroMHE", "FullContext-NeuroMHE"):
        assert label in csv
    md = (a / "report.md").read_text()
    assert "Table I" in md and "What the simulation supports" in md
    html = (a / "report.html").read_text()
    assert "data:image/png;base64," in html and 'src="figures/' not in html
    for fig in ("V.png", "budget.png", "selection.png", "environments.png", "max_ape.png",
                "ape_over_time_env3_square.png"):
        assert (a / "figures" / fig).stat().st_size > 5_000, fig
    man = json.loads((a / "manifest.json").read_text())
    assert {"bank", "flights", "report", "total"} <= set(man["timings"])
    assert man["plan"]["contexts"] == ["no_wind", "headwind_high"]


@pytest.mark.slow  # two whole reproduce runs
def test_an_interrupted_run_resumes_without_redoing_finished_work(runs):
    a, m, _, _ = runs
    (a / "flights" / "kmedian-k.json").unlink()  # as if killed during the last method
    before = {p.name: p.stat().st_mtime_ns for p in (a / "flights").glob("*.json")}
    again = reproduce(a, **TINY)
    after = {p.name: p.stat().st_mtime_ns for p in (a / "flights").glob("*.json")}
    assert (a / "flights" / "kmedian-k.json").exists()
    assert all(after[k] == v for k, v in before.items())  # finished methods untouched
    assert again["timings"]["bank"] < m["timings"]["bank"]  # the bank was reused


def test_bad_settings_are_refused(tmp_path):
    with pytest.raises(ValueError, match="budget"):
        reproduce(tmp_path, **{**TINY, "budget": 5})
    with pytest.raises(ValueError, match="unknown settings"):
        reproduce(tmp_path, **{**TINY, "wind": 3})
