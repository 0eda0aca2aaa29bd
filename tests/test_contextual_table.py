"""Performance table V: round trips, validation on load, Weight Usage picks, the heat map."""

import json

import numpy as np
import pytest

from cnmhe.contextual import PerformanceTable, plot_table

CONTEXTS = ("no_wind", "headwind_low", "headwind_high", "updraft_high")


@pytest.fixture(scope="module")
def table():
    # hand-made: no_wind is best on average (mean 0.25); headwind_high wins its own column and
    # updraft_high wins its own; headwind_low has a context it was not evaluated on (NaN)
    values = [[0.10, 0.20, 0.40, 0.30],
              [0.30, 0.15, 0.30, np.nan],
              [0.50, 0.30, 0.20, 0.45],
              [0.40, 0.35, 0.50, 0.2 + 1e-17]]
    return PerformanceTable(np.array(values), CONTEXTS, CONTEXTS, "rmse_ape_m", seeds=(0, 1, 2),
                            command="cnmhe evaluate --grid full", notes="hand-made,\n2 lines")


def test_best_model_for_and_best_on_average(table):
    assert table.best_model_for("no_wind") == "no_wind"
    assert table.best_model_for("headwind_low") == "headwind_low"
    assert table.best_model_for(2) == "headwind_high"
    assert table.best_model_for("updraft_high") == "updraft_high"  # the NaN entry is skipped
    assert table.best_models() == dict(zip(CONTEXTS, CONTEXTS, strict=True))
    # headwind_low's mean over its evaluated cells (0.25) would tie; its row is incomplete
    assert table.best_on_average() == "no_wind"
    assert table.value("headwind_high", "no_wind") == 0.5
    with pytest.raises(ValueError, match="unknown context 'gale'"):
        table.best_model_for("gale")


def test_ties_and_unevaluated_columns():
    t = PerformanceTable(np.array([[1.0, np.nan], [1.0, np.nan]]), ("a", "b"), ("a", "b"), "m")
    assert t.best_model_for("a") == "a"  # tie: first model
    assert t.best_models() == {"a": "a"}
    with pytest.raises(ValueError, match="no model was evaluated on context 'b'"):
        t.best_model_for("b")
    with pytest.raises(ValueError, match="no model was evaluated on every context"):
        t.best_on_average()


@pytest.mark.parametrize("suffix", [".csv", ".json"])
def test_round_trip(tmp_path, table, suffix):
    path = table.save(tmp_path / f"sub/V{suffix}")
    back = PerformanceTable.load(path)
    np.testing.assert_array_equal(back.values, table.values)  # bit-exact, NaN included
    assert back.model_names == table.model_names and back.context_names == table.context_names
    assert (back.metric, back.seeds, back.command, back.notes) == (
        table.metric, table.seeds, table.command, table.notes)
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary left behind
    table.save(path)  # overwriting is fine
    assert PerformanceTable.load(path).best_on_average() == "no_wind"


def test_construction_validation():
    ok = dict(model_names=("a",), context_names=("a", "b"), metric="m")
    with pytest.raises(ValueError, match=r"shape \(models, contexts\) = \(1, 2\)"):
        PerformanceTable(np.ones((1, 3)), **ok)
    with pytest.raises(ValueError, match="infinite entries"):
        PerformanceTable(np.array([[1.0, np.inf]]), **ok)
    with pytest.raises(ValueError, match=r"model_names \['z'\] are not contexts"):
        PerformanceTable(np.ones((1, 2)), ("z",), ("a", "b"), "m")
    with pytest.raises(ValueError, match=r"context_names: duplicate names \['a'\]"):
        PerformanceTable(np.ones((1, 2)), ("a",), ("a", "a"), "m")
    with pytest.raises(ValueError, match="metric must be a non-empty"):
        PerformanceTable(np.ones((1, 2)), ("a",), ("a", "b"), "")
    with pytest.raises(ValueError, match="seeds must be integers"):
        PerformanceTable(np.ones((1, 2)), ("a",), ("a", "b"), "m", seeds=(1.5,))
    with pytest.raises(ValueError, match="suffix must be .csv or .json"):
        PerformanceTable(np.ones((1, 2)), **ok).save("V.txt")


def _csv(body: str, meta=None) -> str:
    meta = meta or {"format": "cnmhe-performance-table", "version": 1, "metric": "m"}
    return "# " + json.dumps(meta) + "\n" + body


BAD_FILES = [
    ("V.csv", _csv("model,a,b\na,1.0\n"), "every row needs 2 values"),
    ("V.csv", _csv("model,a,b\na,1.0,inf\n"), "infinite entries"),
    ("V.csv", _csv("model,a,b\na,1.0,\n"), "value '' is not a number"),
    ("V.csv", _csv("model,a,b\na,1.0,fast\n"), "value 'fast' is not a number"),
    ("V.csv", _csv("model,a,b\nq,1.0,2.0\n"), "are not contexts"),
    ("V.csv", _csv("model,a,a\na,1.0,2.0\n"), "duplicate names"),
    ("V.csv", _csv("name,a,b\na,1.0,2.0\n"), "header row must be"),
    ("V.csv", "model,a,b\na,1.0,2.0\n", "first line must be"),
    ("V.csv", _csv("model,a,b\n", {"format": "other"}), "not a cnmhe-performance-table"),
    ("V.json", json.dumps({"format": "cnmhe-performance-table", "version": 2}), "version 2"),
    ("V.json", json.dumps({"format": "cnmhe-performance-table", "version": 1, "metric": "m",
                           "model_names": ["a"], "context_names": ["a", "b"],
                           "values": [[1.0, True]]}), "not a number"),
    ("V.json", json.dumps({"format": "cnmhe-performance-table", "version": 1, "metric": "m",
                           "model_names": ["a"], "values": [[1.0]]}), "KeyError"),
    ("V.json", "{", "JSONDecodeError"),
]


@pytest.mark.parametrize("name,text,match", BAD_FILES)
def test_load_validation(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(ValueError, match=f"performance table {name}: .*{match}"):
        PerformanceTable.load(path)


def test_explicit_nan_loads_as_not_evaluated(tmp_path):
    path = tmp_path / "V.csv"
    path.write_text(_csv("model,a,b\nb,nan,0.5\n"))
    t = PerformanceTable.load(path)
    assert np.isnan(t.value("b", "a")) and t.best_model_for("b") == "b"


def test_plot_table_writes_an_image(tmp_path, table):
    path = plot_table(table, tmp_path / "V.png")
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert [p.name for p in tmp_path.iterdir()] == ["V.png"]
