"""Table I: RMSE APE per method (rows) and environment x trajectory (columns), ours beside the
paper's.

Each of our cells is the mean over seeds with its 95 % interval (a t-interval of the log, never
below 0; 'too few' under three seeds), and the crash count when flights crashed (see
_aggregate.py). The paper's values are a second table of the same
layout (not paired cells: a 9-column table of "ours | paper" pairs is unreadable in Markdown).
Best per column follows the paper's own marking, which `best_marks` reproduces exactly on the
printed Table I: bold the lowest mean among the deployable methods (ties all bold), and bold a
reference (oracle) row, FullContext, wherever it is at or below that value.
"""

from __future__ import annotations

import csv
import io
import math
from collections.abc import Mapping, Sequence

from cnmhe.report._aggregate import INTERVAL_WORDS, TABLE1_COLUMNS, aggregate, few_caption
from cnmhe.report._paper import PAPER_LABELS, TABLE1, TABLE1_BOLD, resolve_roles
from cnmhe.report._render import Table, render_markdown
from cnmhe.report._results import EvalResults

ENV_WORDS = {1: "One", 2: "Two", 3: "Three"}
TRAJ_WORDS = {"hover": "Hover", "square": "Square", "figure8": "Figure-8"}
REFERENCE_METHODS: tuple[str, ...] = ("full",)
CSV_FIELDS = ("method", "label", "env", "trajectory", "mean", "ci_lo", "ci_hi", "n_seeds",
              "n_flights", "n_crashed", "cell", "best", "paper", "paper_bold")


def column_title(env: int, trajectory: str) -> str:
    return f"Env {ENV_WORDS[env]} {TRAJ_WORDS[trajectory]}"


def best_marks(means: Mapping[str, Sequence[float]], reference: Sequence[str] = REFERENCE_METHODS
               ) -> dict[str, tuple[bool, ...]]:
    """Which cells to mark best, column by column (NaN cells never).

    Args:
        means: row name -> its value in every column (lower is better).
        reference: rows that are bounds rather than contenders (the FullContext oracle).
    Returns:
        row name -> one flag per column.
    """
    rows = list(means)
    ncol = {len(v) for v in means.values()}
    if len(ncol) > 1:
        raise ValueError(f"best_marks: rows have different lengths {sorted(ncol)}")
    n = ncol.pop() if ncol else 0
    marks = {r: [False] * n for r in rows}
    for j in range(n):
        col = {r: float(means[r][j]) for r in rows if math.isfinite(float(means[r][j]))}
        contenders = {r: v for r, v in col.items() if r not in reference}
        pool = contenders or col
        if not pool:
            continue
        best = min(pool.values())
        for r, v in col.items():
            if v == best or (r in reference and v <= best):
                marks[r][j] = True
    return {r: tuple(m) for r, m in marks.items()}


def cell_table(results: EvalResults, metric: str, columns, caption: str, digits: int = 3,
               reference: Sequence[str] = REFERENCE_METHODS) -> Table:
    """Our cells of `metric` as a Table (rows = results.methods), best per column in bold."""
    cells = aggregate(results, metric)
    marks = best_marks({m: [cells[(m, *c)].mean for c in columns] for m in results.methods},
                       reference)
    rows = tuple((results.label(m), *(cells[(m, *c)].format(digits) for c in columns))
                 for m in results.methods)
    bold = tuple((False, *marks[m]) for m in results.methods)
    caption += few_caption([cells[(m, *c)] for m in results.methods for c in columns])
    groups = _groups(columns)
    header = ("Method", *(column_title(e, t) for e, t in columns))
    return Table(header, rows, bold, caption, (("", 1), *groups) if groups else ())


def _groups(columns) -> tuple[tuple[str, int], ...]:
    """Environment header spans for columns grouped by environment (HTML); () otherwise."""
    groups: list[list] = []
    for e, _ in columns:
        if groups and groups[-1][0] == e:
            groups[-1][1] += 1
        else:
            groups.append([e, 1])
    if len({e for e, _ in groups}) != len(groups):
        return ()
    return tuple((f"Environment {ENV_WORDS[e]}", k) for e, k in groups)


def paper_table() -> Table:
    """The paper's Table I as printed (m, bold as printed)."""
    rows = tuple((PAPER_LABELS[r], *(f"{v:.4f}" for v in TABLE1[r])) for r in TABLE1)
    bold = tuple((False, *(bool(b) for b in TABLE1_BOLD[r])) for r in TABLE1)
    return Table(("Method", *(column_title(e, t) for e, t in TABLE1_COLUMNS)), rows, bold,
                 "Paper, Table I (real Crazyflie 2.1): RMSE APE, m.",
                 (("", 1), *_groups(TABLE1_COLUMNS)))


def table1_blocks(results: EvalResults, digits: int = 3, roles=None) -> tuple[Table, Table]:
    """(ours, paper's) Table I as report tables (column titles 'Env One Hover' etc.)."""
    ours = cell_table(results, "rmse_ape", TABLE1_COLUMNS,
                      f"Ours (simulation): RMSE APE, m, {INTERVAL_WORDS} "
                      "(hover: the four corners averaged per seed); bold = best per column.",
                      digits, _reference(results, roles))
    return ours, paper_table()


def _reference(results: EvalResults, roles) -> tuple[str, ...]:
    keys = resolve_roles(results, roles)
    return (keys["full"],) if "full" in keys else ()


def table1(results: EvalResults, digits: int = 3, roles=None) -> tuple[str, str]:
    """Table I of `results`: (csv_text, md_text).

    CSV: one line per (method, env, trajectory) in Table I order, fields CSV_FIELDS: the mean,
    the interval, seed / flight / crash counts, the formatted cell, `best` (1 = marked best in
    its column), and the paper's value and bold flag for the methods the paper has (roles).
    Markdown: our table, then the paper's table, each with a caption line.
    """
    cells = aggregate(results, "rmse_ape")
    reference = _reference(results, roles)
    marks = best_marks({m: [cells[(m, *c)].mean for c in TABLE1_COLUMNS]
                        for m in results.methods}, reference)
    role_of = {key: role for role, key in resolve_roles(results, roles).items()}
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(CSV_FIELDS)
    for m in results.methods:
        role = role_of.get(m)
        for j, (e, t) in enumerate(TABLE1_COLUMNS):
            c = cells[(m, e, t)]
            writer.writerow([m, results.label(m), e, t, _num(c.mean), _num(c.lo), _num(c.hi),
                             c.n, c.n_flights, c.n_crashed, c.format(digits), int(marks[m][j]),
                             _num(TABLE1[role][j]) if role else "",
                             TABLE1_BOLD[role][j] if role else ""])
    ours, paper = table1_blocks(results, digits, roles)
    return buf.getvalue(), render_markdown([ours, paper])


def _num(x: float) -> str:
    return repr(float(x)) if math.isfinite(x) else ""
