"""Table I (CSV and Markdown, ours beside the paper's) and the automatic claim verdicts."""

import csv
import io

import pytest

from cnmhe.report import (
    TABLE1,
    TABLE1_COLUMNS,
    VERDICTS,
    EvalResults,
    FlightRow,
    assess_claims,
    table1,
)

METHODS = ("base", "one", "k", "full")


def grid(cell_value, seeds=(0, 1, 2), crash=None, methods=METHODS) -> EvalResults:
    """Every method x cell x seed (hover: 4 corners); cell_value(method, env, traj, seed) -> m,
    max APE = 2 x RMSE; `crash` = set of (method, env, traj, seed) that crashed."""
    crash = crash or set()
    rows = []
    for m in methods:
        for e, t in TABLE1_COLUMNS:
            for s in seeds:
                for c in range(4 if t == "hover" else 1):
                    dead = (m, e, t, s) in crash
                    v = cell_value(m, e, t, s)
                    rows.append(FlightRow(m, e, t, c, s, None if dead else v,
                                          None if dead else 2 * v, dead))
    return EvalResults(rows, methods, {"k": 3}, seeds)


LEVEL = {"base": 0.40, "one": 0.34, "k": 0.30, "full": 0.29}


def good(m, e, t, s):
    # k beats base and one everywhere and sits 3.4 % above full; env 2 square: one is best
    v = LEVEL[m] + 0.01 * s
    return 0.25 + 0.01 * s if (m, e, t) == ("one", 2, "square") else v


@pytest.fixture(scope="module")
def results():
    return grid(good, crash={("base", 1, "figure8", 2)})


def test_csv_has_one_line_per_cell_with_means_flags_and_paper_values(results):
    csv_text, _ = table1(results)
    lines = list(csv.DictReader(io.StringIO(csv_text)))
    assert len(lines) == len(METHODS) * 9
    by = {(r["method"], int(r["env"]), r["trajectory"]): r for r in lines}
    r = by[("k", 1, "hover")]
    assert float(r["mean"]) == pytest.approx(0.31)  # seeds 0.30, 0.31, 0.32
    assert int(r["n_seeds"]) == 3 and int(r["n_flights"]) == 12
    assert float(r["paper"]) == TABLE1["contextual"][0]
    # k is the best contender and the oracle row, lower still, is marked as well (the paper's
    # convention), in every column but env 2 square, where one is the best contender
    assert r["best"] == "1" and by[("full", 1, "hover")]["best"] == "1"
    best_k = {c for c in TABLE1_COLUMNS if by[("k", *c)]["best"] == "1"}
    assert best_k == set(TABLE1_COLUMNS) - {(2, "square")}
    assert by[("one", 2, "square")]["best"] == "1" and by[("one", 1, "hover")]["best"] == "0"
    crashed = by[("base", 1, "figure8")]
    assert (crashed["n_crashed"], crashed["n_seeds"]) == ("1", "2")
    assert crashed["cell"].endswith("(1/3 crashed)")
    assert float(crashed["mean"]) == pytest.approx(0.405)


def test_markdown_has_our_table_and_the_papers_with_best_cells_bold(results):
    _, md = table1(results)
    ours, paper = md.split("Paper, Table I")
    assert "Ours (simulation)" in ours and "Env Three Figure-8" in ours
    k_line = next(line for line in ours.splitlines() if line.startswith("| ThreeContext"))
    cells = [c.strip() for c in k_line.strip("|").split("|")][1:]
    assert len(cells) == 9
    bold = [c.startswith("**") for c in cells]
    assert bold == [c != (2, "square") for c in TABLE1_COLUMNS]
    assert "(1/3 crashed)" in ours
    assert "**0.1379**" in paper and "0.4524" in paper and "**0.4524**" not in paper


def test_all_claims_supported_on_results_built_to_pass(results):
    ok = grid(lambda m, e, t, s: LEVEL[m] + 0.01 * s + (0.0 if t == "hover" else 0.1))
    # make max APE gains larger than RMSE gains: scale max APE of base/one up
    rows = [FlightRow(r.method, r.env, r.trajectory, r.corner, r.seed, r.rmse_ape,
                      r.max_ape * (1.5 if r.method in ("base", "one") else 1.0), r.crashed)
            for r in ok.rows]
    ok = EvalResults(rows, ok.methods, ok.config, ok.seeds)
    claims = assess_claims(ok)
    assert len(claims) == 7
    assert [c.verdict for c in claims] == ["supported"] * 7, claims
    first = claims[0]
    assert "14.9 %" in first.claim and "lower in 9 of 9 cells" in first.evidence
    # the fixture has one crashed flight: only the crash claim changes
    verdicts = [c.verdict for c in assess_claims(results)]
    assert verdicts[-1] == "not supported"


def test_claims_fail_when_the_contextual_method_is_worse():
    bad = grid(lambda m, e, t, s: {"base": 0.30, "one": 0.31, "k": 0.40, "full": 0.29}[m]
               + 0.001 * s)
    claims = assess_claims(bad)
    verdicts = [c.verdict for c in claims]
    assert verdicts[:5] == ["not supported"] * 5
    assert verdicts[-1] == "supported"  # no crash
    assert "-33.2 % lower" in claims[0].evidence  # (0.301 - 0.401) / 0.301
    assert "37.8 % above" in claims[4].evidence  # (0.401 - 0.291) / 0.291
    assert all(v in VERDICTS for v in verdicts)
    loose = assess_claims(bad, full_tolerance_pct=50.0)
    assert loose[4].verdict == "supported"
    with pytest.raises(ValueError, match="full_tolerance_pct"):
        assess_claims(bad, full_tolerance_pct=-1)


def test_claims_are_inconclusive_without_the_methods():
    only_base = grid(lambda m, e, t, s: 0.3 + 0.01 * s, methods=("base",))
    claims = assess_claims(only_base)
    assert [c.verdict for c in claims[:6]] == ["inconclusive"] * 6
    assert "'k'" in claims[0].evidence
