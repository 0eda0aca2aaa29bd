"""The closed-loop study's summary (wins, the gap closed) and its table, on a hand-made study."""

import pytest

from cnmhe.experiments._clstudy import ROWS, study_markdown, summarise


def _cell(rmse, mx):
    d = lambda v: {"mean": v, "lo": 0.9 * v, "hi": 1.1 * v, "values": [v]}
    return {"rmse_ape": d(rmse), "max_ape": d(mx), "force_rmse": 0.01, "crashed": 0}


def _study():
    # context a: hand 0.20, oracle 0.10, CL net 0.15 (half the gap), fixed 0.18
    # context b: hand 0.30, oracle 0.20, CL net 0.32 (worse), fixed 0.25
    rm = {"a": dict(base=0.3, hand=0.2, fixed_cl=0.18, neuromhe_paper=0.21, neuromhe_cl=0.15,
                    oracle=0.1),
          "b": dict(base=0.4, hand=0.3, fixed_cl=0.25, neuromhe_paper=0.31, neuromhe_cl=0.32,
                    oracle=0.2)}
    cells = {r: {c: _cell(rm[c][r], 2 * rm[c][r]) for c in rm} for r in ROWS}
    return {"contexts": ["a", "b"], "seeds": 1, "cells": cells}


def test_summary_counts_wins_and_the_gap_closed_by_hand():
    s = summarise(_study())
    assert s["neuromhe_cl"]["wins_rmse"] == 1 and s["neuromhe_cl"]["won"] == ["a"]
    # (0.2 - 0.15) / 0.1 = 0.5 and (0.3 - 0.32) / 0.1 = -0.2: mean 0.15
    assert s["neuromhe_cl"]["gap_closed_mean"] == pytest.approx(0.15)
    assert s["fixed_cl"]["gap_closed_mean"] == pytest.approx((0.2 + 0.5) / 2)
    assert s["neuromhe_cl_vs_fixed_cl_wins"] == 1
    assert s["hand"]["rmse_mean"] == pytest.approx(0.25)


def test_markdown_has_every_row_and_context():
    study = _study()
    study["summary"] = summarise(study)
    md = study_markdown(study)
    assert "| a | 300.0 [270.0, 330.0] | 200.0" in md
    assert "beats the hand-tuned MHE in 1 of 2 contexts" in md
    assert md.count("| b |") == 2  # the RMSE and the max-APE tables
