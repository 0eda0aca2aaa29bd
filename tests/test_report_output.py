"""The written report: every figure function writes a PNG, report.md holds the tables and every
figure reference, report.html embeds every image, flight records round-trip through Parquet.

One module-scoped report run (all optional inputs given) keeps this file fast; the selection
trace and study come from the real cnmhe.contextual functions on a small synthetic table.
"""

import base64
import json
import re

import numpy as np
import pytest

from cnmhe.contextual import ContextSpace, select_contexts, selection_study
from cnmhe.io._records import write_record
from cnmhe.report import (
    TABLE1_COLUMNS,
    EvalResults,
    FlightRow,
    load_records,
    plot_selection,
    read_record,
    write_report,
)
from cnmhe.sim import FlightRecord
from cnmhe.world import default_lab

pytestmark = pytest.mark.slow  # flights and pictures: `make test-fast` skips this file

PNG = b"\x89PNG\r\n\x1a\n"
METHODS = ("base", "one", "k", "full")


def fake_record(T=150, offset=0.05, crash_at=None) -> FlightRecord:
    """A flight along a circle with a constant position offset, through three contexts."""
    t = np.arange(T) * 0.02
    phi = 2 * np.pi * t / t[-1]
    p_ref = np.stack([0.75 + 0.5 * np.cos(phi), 0.75 + 0.5 * np.sin(2 * phi),
                      np.full(T, 0.5)], axis=-1)
    z3, z4 = np.zeros((T, 3)), np.tile([1.0, 0, 0, 0], (T, 1))
    crashed = np.zeros(T, bool) if crash_at is None else np.arange(T) >= crash_at
    context = np.repeat([0, 8, 1], [T // 3, T // 3, T - 2 * (T // 3)])
    return FlightRecord(t, p_ref + offset, z3, z4, z3, p_ref, p_ref, z3, z3, z3, z3, z3,
                        np.full(T, 0.3), z3, z3, context, crashed, np.ones(T, bool),
                        np.ones(T, bool), np.full(T, -1), z3, z3)


@pytest.fixture(scope="module")
def contextual():
    space = ContextSpace.paper()
    e = space.embedding
    target = 0.2 + 0.4 * np.sum((e - 0.5) ** 2, axis=1)
    V = 0.5 * (target[:, None] + target[None, :]) + 0.3 * space.distances()
    trace = select_contexts(space, 3, lambda i: V[i])
    study = selection_study(V, space, ks=(1, 2, 3), n_random=20)
    return space, trace, trace.to_table(space, "rmse_ape_m", seeds=(0,)), study


@pytest.fixture(scope="module")
def report(tmp_path_factory, contextual):
    root = tmp_path_factory.mktemp("report")
    rows = []
    level = {"base": 0.3, "one": 0.27, "k": 0.25, "full": 0.24}
    for m in METHODS:
        for e, t in TABLE1_COLUMNS:
            for s in (0, 1):
                record = None
                if s == 0 and t != "hover":
                    record = f"records/{m}_env{e}_{t}.parquet"
                    write_record(fake_record(offset=level[m] / 3), root / record)
                for c in range(4 if t == "hover" else 1):
                    v = level[m] + 0.01 * s + 0.002 * c
                    rows.append(FlightRow(m, e, t, c, s, v, 2 * v, False,
                                          None if m == "base" else 0.05, record))
    rows[0] = FlightRow("base", 1, "hover", 0, 0, None, None, True)
    results = EvalResults(rows, METHODS, {"loop": {"rate_hz": 50}}, (0, 1), "Synthetic run.")
    results.save(root / "results.json")
    records = load_records(EvalResults.load(root / "results.json"), root)
    _, trace, table, study = contextual
    out = root / "out"
    written = write_report(out, results, selection=trace, table=table, study=study,
                           records=records, manifest={"timings": {"fly": 12.5}, "git": "abc"},
                           lab=default_lab())
    return out, written, results, records


FIGURES = ["max_ape.png", "environments.png", "selection.png", "V.png", "budget.png",
           *[f"ape_over_time_env{e}_{t}.png" for e in (1, 2, 3) for t in ("square", "figure8")],
           *[f"figure8_3d_env{e}.png" for e in (1, 2, 3)],
           "wind_labels.png", "path_forces.png", "context_speeds.png"]


def test_every_figure_is_a_non_empty_png(report):
    out, written, _, _ = report
    for name in FIGURES:
        path = out / "figures" / name
        assert written[f"figures/{name}"] == path
        data = path.read_bytes()
        assert data.startswith(PNG) and len(data) > 5000, name
    assert sorted(p.name for p in (out / "figures").iterdir()) == sorted(FIGURES)  # no temps
    assert not [p for p in out.iterdir() if p.name.startswith(".")]


def test_markdown_has_the_tables_the_headline_and_every_figure(report):
    out, _, results, _ = report
    md = (out / "report.md").read_text()
    for text in ("## Headline percentages", "Ours (simulation): RMSE APE",
                 "Paper, Table I (real Crazyflie 2.1)", "**0.1379**", "14.9 %", "24.2 %",
                 "## What the simulation supports and what it does not", "Synthetic run.",
                 "Seeds: 0, 1", "| fly | 12.5 |", "\"rate_hz\": 50", "(1/8 crashed)",
                 "disturbance-force estimate RMSE"):
        assert text in md, text
    for name in FIGURES:
        assert f"](figures/{name})" in md, name
    # the claims table shows every claim with its verdict (bold)
    assert md.count("**supported**") + md.count("**not supported**") == 7
    headline = json.loads((out / "headline.json").read_text())
    assert headline["paper"]["rmse_vs_base"] == 14.9 and headline["ours"]["rmse_cells"] == 9


def test_the_lab_has_its_section_and_figures(report):
    out, written, _, _ = report
    md = (out / "report.md").read_text()
    assert "## The simulated lab" in md and "digest" in md
    for name in ("wind_labels.png", "path_forces.png", "context_speeds.png"):
        assert f"figures/{name}" in written and f"figures/{name}" in md
        assert (out / "figures" / name).read_bytes().startswith(PNG)


def test_html_is_self_contained_and_embeds_every_image(report):
    out, _, _, _ = report
    page = (out / "report.html").read_text()
    srcs = re.findall(r'src="([^"]*)"', page)
    assert len(srcs) == len(FIGURES)
    assert all(s.startswith("data:image/png;base64,") for s in srcs)
    embedded = {base64.b64decode(s.split(",", 1)[1]) for s in srcs}
    assert embedded == {(out / "figures" / n).read_bytes() for n in FIGURES}
    assert "<link" not in page and "<script" not in page and "href=" not in page
    assert "<b>0.1379</b>" in page and "Environment One" in page


def test_table1_csv_is_written_beside_the_report(report):
    out, _, results, _ = report
    lines = (out / "table1.csv").read_text().splitlines()
    assert lines[0].startswith("method,label,env,trajectory,mean")
    assert len(lines) == 1 + len(METHODS) * 9


def test_records_round_trip_through_parquet(tmp_path, report):
    rec = fake_record(crash_at=100)
    back = read_record(write_record(rec, tmp_path / "r.parquet"))
    assert back._fields == FlightRecord._fields
    for name in FlightRecord._fields:
        np.testing.assert_array_equal(getattr(back, name), np.asarray(getattr(rec, name)))
    _, _, _, records = report
    assert set(records) == {(e, t) for e in (1, 2, 3) for t in ("square", "figure8")}
    assert list(records[(1, "square")]) == list(METHODS)  # display order
    assert records[(2, "figure8")]["k"].p_w.shape == (150, 3)


def test_selection_figure_checks_its_names(contextual, tmp_path):
    _, trace, _, _ = contextual
    with pytest.raises(ValueError, match="names has 2 entries"):
        plot_selection(trace, tmp_path / "s.png", names=["a", "b"])
    with pytest.raises(ValueError, match="allowed suffix"):
        plot_selection(trace, tmp_path / "s.jpg")


def test_write_report_needs_eval_results(tmp_path):
    with pytest.raises(ValueError, match="must be an EvalResults"):
        write_report(tmp_path, {"rows": []})
