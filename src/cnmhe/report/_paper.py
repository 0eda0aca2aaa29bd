"""The paper's own numbers (section "Real-World Evaluation") and the headline percentages.

Sources, all in the paper's LaTeX source:
    Table I ("RMSE Absolute Position Error (APE) across environments and trajectories"), m,
        rows Base Controller, OneContext-, ThreeContext-, FullContext-NeuroMHE; columns
        Environment One/Two/Three x Hover/Square/Figure-8; bold cells as printed.
    "Results", first paragraph: ThreeContext has "a 14.9 % and a 4.9 % reduction in absolute
        tracking error on average over the Base Controller and OneContext-NeuroMHE".
    "Results", second paragraph (Fig. 6, six cases: square and figure-8 in each environment):
        average maximum APE 0.62 (Base), 0.59 (OneContext), 0.47 (ThreeContext) m, "a 24.2 % and
        20.3 % decrease in Maximum APE".

How the paper computes the percentages (checked in tests/test_report_paper.py):
    reduction(a, b) = 100 (a - b) / a, the drop of b relative to a.
    RMSE: a, b = the mean of a method's nine Table I cells. From the printed table this gives
        14.93 % and 4.91 %, i.e. the paper's 14.9 % and 4.9 %. (The mean of the nine per-cell
        reductions gives 9.5 % and 5.2 % instead; the ratio to the ThreeContext mean 17.5 %.)
    Max APE: a, b = the averages over the six cases: (0.62 - 0.47) / 0.62 = 24.19 % and
        (0.59 - 0.47) / 0.59 = 20.34 %, the paper's 24.2 % and 20.3 %.
`headline(results)` computes ours the same way from our cell means (mean over seeds per cell).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from cnmhe.report._aggregate import MAX_APE_CASES, TABLE1_COLUMNS, aggregate, mean_over_cells
from cnmhe.report._results import EvalResults

# Method roles of the paper's comparison -> our method keys (cnmhe.experiments.METHODS).
ROLES: dict[str, str] = {"base": "base", "one": "one", "contextual": "k", "full": "full"}
PAPER_LABELS: dict[str, str] = {"base": "Base Controller", "one": "OneContext-NeuroMHE",
                                "contextual": "ThreeContext-NeuroMHE",
                                "full": "FullContext-NeuroMHE"}
# Table I, m, by role; the nine values in TABLE1_COLUMNS order (env 1..3 x hover, square, fig-8).
TABLE1: dict[str, tuple[float, ...]] = {
    "base": (0.4524, 0.2743, 0.4119, 0.1612, 0.2256, 0.3560, 0.1249, 0.2887, 0.3446),
    "one": (0.1679, 0.3174, 0.3966, 0.1650, 0.2435, 0.3363, 0.1483, 0.2313, 0.3553),
    "contextual": (0.1379, 0.2693, 0.3896, 0.1528, 0.2218, 0.3397, 0.1479, 0.2561, 0.3305),
    "full": (0.1240, 0.2622, 0.3641, 0.1344, 0.2036, 0.3344, 0.1205, 0.2467, 0.3207),
}
# The cells Table I prints in bold (1 = bold), same layout. The rule that reproduces them: the
# lowest of the three deployable rows, and the FullContext (oracle, shaded) row wherever it is
# at or below that lowest value; see _table1.best_marks.
TABLE1_BOLD: dict[str, tuple[int, ...]] = {
    "base": (0, 0, 0, 0, 0, 0, 1, 0, 0),
    "one": (0, 0, 0, 0, 0, 1, 0, 1, 0),
    "contextual": (1, 1, 1, 1, 1, 0, 0, 0, 1),
    "full": (1, 1, 1, 1, 1, 1, 1, 0, 1),
}
# Fig. 6 / "Results": average maximum APE over the six square and figure-8 cases, m.
PAPER_MAX_APE_MEAN: dict[str, float] = {"base": 0.62, "one": 0.59, "contextual": 0.47}
# "Results": the headline percentages as printed.
PAPER_HEADLINE: dict[str, float] = {"rmse_vs_base": 14.9, "rmse_vs_one": 4.9,
                                    "max_vs_base": 24.2, "max_vs_one": 20.3}
HEADLINE_TEXT: dict[str, str] = {
    "rmse_vs_base": "mean RMSE APE, ThreeContext vs Base (reduction)",
    "rmse_vs_one": "mean RMSE APE, ThreeContext vs OneContext (reduction)",
    "max_vs_base": "mean max APE (6 cases), ThreeContext vs Base (reduction)",
    "max_vs_one": "mean max APE (6 cases), ThreeContext vs OneContext (reduction)",
}


def reduction(a: float, b: float) -> float:
    """100 (a - b) / a: how much lower b is than a, percent of a (NaN when a is 0 or NaN)."""
    if not (math.isfinite(a) and math.isfinite(b)) or a == 0:
        return math.nan
    return 100.0 * (a - b) / a


@dataclass(frozen=True)
class Headline:
    """The four headline percentages and the means they come from.

    Attributes:
        rmse_vs_base, rmse_vs_one, max_vs_base, max_vs_one: reductions, percent (NaN if a
            method or every common cell is missing).
        rmse_means: role -> mean over the common Table I cells of the cell means, m.
        max_means: role -> mean over the common Fig. 6 cases of the max-APE cell means, m.
        rmse_cells, max_cells: how many cells the means use (9 and 6 when complete).
        notes: why a number is missing or uses fewer cells.
    """

    rmse_vs_base: float
    rmse_vs_one: float
    max_vs_base: float
    max_vs_one: float
    rmse_means: dict[str, float] = field(default_factory=dict)
    max_means: dict[str, float] = field(default_factory=dict)
    rmse_cells: int = 0
    max_cells: int = 0
    notes: tuple[str, ...] = ()

    def percentages(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in PAPER_HEADLINE}

    def as_dict(self) -> dict:
        return {**self.percentages(), "rmse_means": dict(self.rmse_means),
                "max_means": dict(self.max_means), "rmse_cells": self.rmse_cells,
                "max_cells": self.max_cells, "notes": list(self.notes)}


def _from_means(rmse: dict[str, float], mx: dict[str, float], rmse_cells: int, max_cells: int,
                notes=()) -> Headline:
    nan = math.nan
    return Headline(
        reduction(rmse.get("base", nan), rmse.get("contextual", nan)),
        reduction(rmse.get("one", nan), rmse.get("contextual", nan)),
        reduction(mx.get("base", nan), mx.get("contextual", nan)),
        reduction(mx.get("one", nan), mx.get("contextual", nan)),
        dict(rmse), dict(mx), rmse_cells, max_cells, tuple(notes))


def paper_headline() -> Headline:
    """The percentages recomputed from the paper's own Table I and max-APE averages."""
    rmse = {role: sum(v) / len(v) for role, v in TABLE1.items()}
    return _from_means(rmse, PAPER_MAX_APE_MEAN, len(TABLE1_COLUMNS), len(MAX_APE_CASES))


def resolve_roles(results: EvalResults, roles: dict[str, str] | None = None) -> dict[str, str]:
    """Role -> method key, for the roles whose method is in `results` (defaults: ROLES)."""
    roles = {**ROLES, **(roles or {})}
    unknown = sorted(set(roles) - set(ROLES))
    if unknown:
        raise ValueError(f"roles {unknown} are not known; allowed: {sorted(ROLES)}")
    return {role: key for role, key in roles.items() if key in results.methods}


def headline(results: EvalResults, roles: dict[str, str] | None = None) -> Headline:
    """Our headline percentages, by the paper's definitions (see the module docstring).

    Means are taken over the cells where Base, OneContext and the contextual method all have a
    finite mean (crashed-out cells drop from all three), so the comparison is like for like.

    Args:
        results: the evaluation.
        roles: role -> method key overrides of ROLES ("base", "one", "contextual", "full").
    """
    keys = resolve_roles(results, roles)
    compared = [r for r in ("base", "one", "contextual") if r in keys]
    notes = [f"method {ROLES[r]!r} ({PAPER_LABELS[r]}) is not in the results"
             for r in ("base", "one", "contextual") if r not in keys]
    rmse_cells = aggregate(results, "rmse_ape")
    max_cells = aggregate(results, "max_ape")
    methods = [keys[r] for r in compared]
    rmse, used_rmse = mean_over_cells(rmse_cells, methods, TABLE1_COLUMNS)
    mx, used_max = mean_over_cells(max_cells, methods, MAX_APE_CASES)
    for what, used, full in (("RMSE", used_rmse, TABLE1_COLUMNS), ("max APE", used_max,
                                                                   MAX_APE_CASES)):
        if len(used) < len(full):
            missing = [f"env{e} {t}" for e, t in full if (e, t) not in used]
            notes.append(f"{what} means use {len(used)} of {len(full)} cells; missing or "
                         f"fully crashed for a compared method: {', '.join(missing)}")
    by_role = {r: keys[r] for r in compared}
    return _from_means({r: rmse[k] for r, k in by_role.items()},
                       {r: mx[k] for r, k in by_role.items()}, len(used_rmse), len(used_max),
                       notes)
