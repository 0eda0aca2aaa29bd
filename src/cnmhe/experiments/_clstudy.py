"""Does the learning pay in the closed loop? Six estimators on every context's training route,
held-out seeds, RMSE APE and max APE with intervals.

Rows (each flown disturbance-aware except the base):
- base: the EKF + Lee controller alone (no disturbance estimate);
- hand-tuned MHE: the fixed-weight MHE at `default_theta`;
- fixed theta (closed loop): one theta trained with the closed-loop loss (a bank's
  models/fixed/<context>.cnmhe, the networks' starting points);
- NeuroMHE (paper loss): the paper's method, its Eq. 8 learned online per frame and its six
  inputs (measured v_w, omega_b);
- NeuroMHE (closed loop): the default training (a bank's models/<context>.cnmhe);
- true-force oracle: the true aerodynamic force, one frame old (the loop's latency).
Seeds: `eval_seed(c, k)` (held-out: no training, early-stop or V flight uses them).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import cast

import numpy as np

from cnmhe._intervals import mean_interval
from cnmhe.estimation import (
    FixedWeightMHE,
    MHEConfig,
    NeuroMHE,
    TrueForceOracle,
    WeightMap,
    ZeroEstimator,
)
from cnmhe.experiments._labloop import lab_loop
from cnmhe.experiments._metrics import flight_metrics
from cnmhe.experiments._seeds import eval_seed
from cnmhe.learning import load_net
from cnmhe.sim import (
    ROUTE_FRAMES,
    route_scenario,
    sim_keys,
    simulate,
    stack_estimators,
    stack_scenarios,
)
from cnmhe.world import Lab, default_lab

ROWS = ("base", "hand", "fixed_cl", "neuromhe_paper", "neuromhe_cl", "oracle")
ROW_LABELS = {"base": "base (EKF + Lee)", "hand": "hand-tuned MHE",
              "fixed_cl": "fixed theta, closed-loop loss", "neuromhe_paper":
              "NeuroMHE, paper loss (Eq. 8)", "neuromhe_cl": "NeuroMHE, closed-loop loss",
              "oracle": "true-force oracle"}


def _fly(lab: Lab, est, contexts: list[str], seeds: int, aware: bool, per_flight: bool):
    lab_ctx = [lab.context_by_name(c) for c in contexts]
    sc = stack_scenarios([route_scenario(c.name, lab=lab, n_frames=ROUTE_FRAMES)
                          for c in lab_ctx for _ in range(seeds)])
    keys = sim_keys([eval_seed(c.index, k) for c in lab_ctx for k in range(seeds)])
    return simulate(lab_loop(lab, disturbance_aware=aware), est, sc, keys, batched=True,
                    per_flight_estimator=per_flight, chunk_frames=300)


def _metrics(rec, n: int, has_estimate: bool) -> list[dict]:
    take = lambda i: type(rec)(*(np.asarray(a)[i] for a in rec))
    return [flight_metrics(take(i), has_estimate=has_estimate) for i in range(n)]


def closed_loop_study(bank: str | Path, paper_models: str | Path, *, seeds: int = 5,
                      contexts: list[str] | None = None, lab: Lab | None = None) -> dict:
    """Fly the six rows on every context (module docstring); a JSON-ready summary.

    Args:
        bank: a folder whose models/<c>.cnmhe are the closed-loop networks and
            models/fixed/<c>.cnmhe their fixed-theta starts (`cnmhe select --full`, or a
            `cnmhe reproduce` run's bank/).
        paper_models: a folder of models/<c>.cnmhe trained with the paper's loss.
        seeds: held-out flights per context and row.
    """
    lab = lab or default_lab()
    bank, paper_models = Path(bank), Path(paper_models)
    contexts = list(contexts or [c.name for c in lab.contexts])
    mhe, wm = MHEConfig.deployed(), WeightMap()

    def nets(folder: Path):
        loaded = [cast(Callable, load_net(folder / f"{c}.cnmhe")[0]) for c in contexts]
        return [NeuroMHE(mhe, wm, net) for net in loaded for _ in range(seeds)]

    n = len(contexts) * seeds
    plan = {"base": (ZeroEstimator(), False, False),
            "hand": (FixedWeightMHE(mhe), True, False),
            "fixed_cl": (stack_estimators(nets(bank / "models" / "fixed")), True, True),
            "neuromhe_paper": (stack_estimators(nets(paper_models / "models")), True, True),
            "neuromhe_cl": (stack_estimators(nets(bank / "models")), True, True),
            "oracle": (TrueForceOracle(), True, False)}
    per_row = {}
    for row, (est, aware, per_flight) in plan.items():
        rec = _fly(lab, est, contexts, seeds, aware, per_flight)
        per_row[row] = _metrics(rec, n, has_estimate=row != "base")
    out: dict = {"contexts": contexts, "seeds": seeds, "rows": list(ROWS),
                 "labels": ROW_LABELS, "seed_rule": "eval_seed(c, k) = 10000 + 100 c + k",
                 "flights": "training route per context (cnmhe.sim.route_scenario)",
                 "cells": {}}
    for row in ROWS:
        cells = {}
        for j, c in enumerate(contexts):
            ms = per_row[row][j * seeds:(j + 1) * seeds]
            cell = {}
            for metric in ("rmse_ape", "max_ape"):
                vals = [m[metric] for m in ms]
                mean, lo, hi = mean_interval(vals)
                cell[metric] = {"mean": mean, "lo": lo, "hi": hi, "values": vals}
            cell["force_rmse"] = float(np.mean([m.get("force_rmse") or np.nan for m in ms]))
            cell["crashed"] = int(sum(m["crashed"] for m in ms))
            cells[c] = cell
        out["cells"][row] = cells
    out["summary"] = summarise(out)
    return out


def summarise(study: dict) -> dict:
    """Wins over the hand-tuned MHE and the fraction of the hand-tuned-to-oracle gap closed."""
    cells, cs = study["cells"], study["contexts"]
    rm = lambda row, c, k="rmse_ape": cells[row][c][k]["mean"]
    summary = {}
    for row in ("fixed_cl", "neuromhe_paper", "neuromhe_cl"):
        wins = [c for c in cs if rm(row, c) < rm("hand", c)]
        gaps = [(rm("hand", c) - rm(row, c)) / (rm("hand", c) - rm("oracle", c)) for c in cs
                if rm("hand", c) - rm("oracle", c) > 0]
        summary[row] = {
            "wins_rmse": len(wins), "of": len(cs), "won": wins,
            "wins_max": sum(rm(row, c, "max_ape") < rm("hand", c, "max_ape") for c in cs),
            "gap_closed_mean": float(np.mean(gaps)) if gaps else None,
            "rmse_mean": float(np.mean([rm(row, c) for c in cs])),
            "max_mean": float(np.mean([rm(row, c, "max_ape") for c in cs]))}
    summary["neuromhe_cl_vs_fixed_cl_wins"] = sum(
        rm("neuromhe_cl", c) < rm("fixed_cl", c) for c in cs)
    for row in ("base", "hand", "oracle"):
        summary[row] = {"rmse_mean": float(np.mean([rm(row, c) for c in cs])),
                        "max_mean": float(np.mean([rm(row, c, "max_ape") for c in cs]))}
    return summary


def study_markdown(study: dict) -> str:
    """The study's table (mm, mean [95 % interval]) and its summary lines."""
    cs, cells = study["contexts"], study["cells"]
    fmt = lambda d: f"{1e3 * d['mean']:.1f} [{1e3 * d['lo']:.1f}, {1e3 * d['hi']:.1f}]"
    lines = []
    for metric, title in (("rmse_ape", "RMSE APE"), ("max_ape", "max APE")):
        lines += [f"### {title}, mm (mean [95 % interval], {study['seeds']} held-out seeds)", "",
                  "| context | " + " | ".join(ROW_LABELS[r] for r in ROWS) + " |",
                  "|---" * (len(ROWS) + 1) + "|"]
        for c in cs:
            lines.append(f"| {c} | " + " | ".join(fmt(cells[r][c][metric]) for r in ROWS) + " |")
        lines.append("")
    s = study["summary"]
    for row in ("fixed_cl", "neuromhe_paper", "neuromhe_cl"):
        g = s[row]["gap_closed_mean"]
        lines.append(f"- {ROW_LABELS[row]}: beats the hand-tuned MHE in {s[row]['wins_rmse']} of "
                     f"{s[row]['of']} contexts (RMSE), {s[row]['wins_max']} (max APE); closes "
                     f"{'-' if g is None else f'{100 * g:.0f} %'} of the hand-tuned-to-oracle "
                     "gap on average")
    lines.append(f"- NeuroMHE (closed loop) beats the fixed theta (closed loop) in "
                 f"{s['neuromhe_cl_vs_fixed_cl_wins']} of {len(cs)} contexts")
    means = ", ".join(f"{ROW_LABELS[r]} {1e3 * s[r]['rmse_mean']:.1f}" for r in ROWS)
    lines.append(f"- mean RMSE APE over the contexts, mm: {means}")
    return "\n".join(lines) + "\n"
