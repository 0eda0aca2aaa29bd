"""What the simulation supports and what it does not: the paper's claims in "Results", each
checked against our numbers with the numbers as evidence.

Verdicts: "supported" (our numbers go the paper's way), "not supported" (they do not),
"inconclusive" (a method or every common cell is missing). The verdict reads the sign of the
effect on the means, the way the paper states its claims; the evidence adds how many cells agree
and in how many the 95 % intervals separate, so a reader can judge the strength.
"""

from __future__ import annotations

import math
from typing import NamedTuple

from cnmhe.report._aggregate import MAX_APE_CASES, TABLE1_COLUMNS, aggregate, mean_over_cells
from cnmhe.report._paper import (
    PAPER_HEADLINE,
    PAPER_LABELS,
    TABLE1,
    Headline,
    headline,
    resolve_roles,
)
from cnmhe.report._results import EvalResults

VERDICTS: tuple[str, ...] = ("supported", "not supported", "inconclusive")
FULL_TOLERANCE_PCT = 10.0  # "comparable with the oracle": within this many percent of it


class Claim(NamedTuple):
    """One claim of the paper, our verdict and the numbers behind it."""

    claim: str
    verdict: str
    evidence: str


def excess(reference: float, value: float) -> float:
    """100 (value - reference) / reference: how much higher value is, percent of reference."""
    if not (math.isfinite(reference) and math.isfinite(value)) or reference == 0:
        return math.nan
    return 100.0 * (value - reference) / reference


PAPER_FULL_GAP = excess(sum(TABLE1["full"]) / 9, sum(TABLE1["contextual"]) / 9)  # 6.4 %


def _verdict(ok: bool | None) -> str:
    return "inconclusive" if ok is None else ("supported" if ok else "not supported")


def _cell_agreement(cells, better: str, worse: str, columns) -> str:
    """'lower in 7 of 9 cells, intervals separate in 3'."""
    pairs = [(cells[(better, *c)], cells[(worse, *c)]) for c in columns]
    pairs = [(b, w) for b, w in pairs if b.finite and w.finite]
    lower = sum(b.mean < w.mean for b, w in pairs)
    apart = sum(b.hi < w.lo for b, w in pairs if math.isfinite(b.hi) and math.isfinite(w.lo))
    return f"lower in {lower} of {len(pairs)} cells, 95 % intervals separate in {apart}"


def _reduction_claim(h: Headline, key: str, metric_means, cells, roles, columns, what: str,
                     other: str, results: EvalResults) -> Claim:
    value = getattr(h, key)
    text = (f"{PAPER_LABELS['contextual']} has a lower {what} than {PAPER_LABELS[other]} "
            f"(paper: {PAPER_HEADLINE[key]:.1f} % lower)")
    if not math.isfinite(value):
        return Claim(text, "inconclusive", "; ".join(h.notes) or "no common cells")
    a, b = metric_means[other], metric_means["contextual"]
    evidence = (f"ours: {results.label(roles[other])} {a:.3f} m, "
                f"{results.label(roles['contextual'])} {b:.3f} m, {value:.1f} % lower; "
                + _cell_agreement(cells, roles["contextual"], roles[other], columns))
    return Claim(text, _verdict(value > 0), evidence)


def assess_claims(results: EvalResults, *, roles=None,
                  full_tolerance_pct: float = FULL_TOLERANCE_PCT) -> list[Claim]:
    """Verdicts on the paper's "Results" claims from our numbers.

    Claims: the contextual method (ThreeContext) beats Base and OneContext on the mean RMSE APE
    over Table I's cells; it stays within `full_tolerance_pct` % of the FullContext oracle; it
    lowers the mean max APE of the six Fig. 6 cases against Base and OneContext; its max-APE gain
    over OneContext exceeds its RMSE gain (switching pays most at abrupt wind changes); and no
    flight crashed (the paper reports none).

    Args:
        results: the evaluation.
        roles: role -> method key overrides (see cnmhe.report.ROLES).
        full_tolerance_pct: the "comparable with the oracle" margin, percent.
    """
    if not (isinstance(full_tolerance_pct, int | float) and full_tolerance_pct >= 0):
        raise ValueError(f"full_tolerance_pct = {full_tolerance_pct!r}; allowed: a number >= 0")
    keys = resolve_roles(results, roles)
    h = headline(results, roles)
    rmse_cells = aggregate(results, "rmse_ape")
    max_cells = aggregate(results, "max_ape")
    claims = []
    for key, means, cells, cols, what, other in (
            ("rmse_vs_base", h.rmse_means, rmse_cells, TABLE1_COLUMNS, "mean RMSE APE", "base"),
            ("rmse_vs_one", h.rmse_means, rmse_cells, TABLE1_COLUMNS, "mean RMSE APE", "one"),
            ("max_vs_base", h.max_means, max_cells, MAX_APE_CASES, "mean maximum APE", "base"),
            ("max_vs_one", h.max_means, max_cells, MAX_APE_CASES, "mean maximum APE", "one")):
        claims.append(_reduction_claim(h, key, means, cells, keys, cols, what, other, results))
    claims.append(_full_claim(results, keys, rmse_cells, full_tolerance_pct))
    text = (f"Context switching pays most at abrupt wind changes: against "
            f"{PAPER_LABELS['one']} the max-APE reduction exceeds the RMSE reduction (paper: "
            f"{PAPER_HEADLINE['max_vs_one']:.1f} % vs {PAPER_HEADLINE['rmse_vs_one']:.1f} %)")
    if math.isfinite(h.max_vs_one) and math.isfinite(h.rmse_vs_one):
        # Both must be gains: a smaller loss on max APE than on RMSE is no gain from switching.
        claims.append(Claim(text, _verdict(h.max_vs_one > max(h.rmse_vs_one, 0.0)),
                            f"ours: {h.max_vs_one:.1f} % (max APE) vs {h.rmse_vs_one:.1f} % "
                            "(RMSE APE)"))
    else:
        claims.append(Claim(text, "inconclusive", "; ".join(h.notes) or "missing numbers"))
    crashed = results.crashed_rows()
    counts = {m: sum(r.method == m for r in crashed) for m in results.methods}
    totals = {m: sum(r.method == m for r in results.rows) for m in results.methods}
    claims.append(Claim(
        "Every flight completes without a crash (the paper reports no crashes)",
        _verdict(not crashed) if results.rows else "inconclusive",
        "crashed flights: " + ", ".join(f"{results.label(m)} {counts[m]}/{totals[m]}"
                                        for m in results.methods)))
    return claims


def _full_claim(results, keys, cells, tol: float) -> Claim:
    text = (f"{PAPER_LABELS['contextual']} performs comparably with the "
            f"{PAPER_LABELS['full']} oracle: mean RMSE APE within {tol:g} % of it (paper: "
            f"{PAPER_FULL_GAP:.1f} % above)")
    if "contextual" not in keys or "full" not in keys:
        return Claim(text, "inconclusive", "the contextual or the FullContext method is missing")
    k, f = keys["contextual"], keys["full"]
    means, used = mean_over_cells(cells, (k, f), TABLE1_COLUMNS)
    gap = excess(means[f], means[k])
    if not math.isfinite(gap):
        return Claim(text, "inconclusive", "no cell where both have a number")
    evidence = (f"ours over {len(used)} cells: {results.label(f)} {means[f]:.3f} m, "
                f"{results.label(k)} {means[k]:.3f} m, {gap:.1f} % above")
    if gap < 0:
        evidence += ("; the oracle is worse than the contextual method here, so it is no lower "
                     "bound in this simulation")
    return Claim(text, _verdict(gap <= tol), evidence)
