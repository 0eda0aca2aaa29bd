"""The performance table V: every trained model's loss on every context (Fig. 2, "Weight Usage").

V is a first-class artifact: models x contexts, the metric, the seeds and the command that produced
it. Lower is better (the project stores losses). At run time the deployed model for a context is
the argmin of its column (the paper's arg max over V of a performance).
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle

from cnmhe.io import atomic_write_bytes

FORMAT = "cnmhe-performance-table"
VERSION = 1


@dataclass(frozen=True, eq=False)
class PerformanceTable:
    """Losses of trained models (rows) on contexts (columns).

    Attributes:
        values: (m, n) loss of model i on context j, in `metric` units; NaN = not evaluated.
        model_names: (m,) the context each model was trained on (a subset of context_names).
        context_names: (n,) the evaluation contexts.
        metric: what the numbers are (e.g. "rmse_ape_m"), lower is better.
        seeds: the random seeds of the runs that produced the table.
        command: the command line that produced it.
        notes: free text.
    """

    values: np.ndarray
    model_names: tuple[str, ...]
    context_names: tuple[str, ...]
    metric: str
    seeds: tuple[int, ...] = ()
    command: str = ""
    notes: str = ""

    def __post_init__(self):
        values = np.array(self.values, dtype=float)
        object.__setattr__(self, "values", values)
        object.__setattr__(self, "model_names", tuple(self.model_names))
        object.__setattr__(self, "context_names", tuple(self.context_names))
        object.__setattr__(self, "seeds", tuple(self.seeds))
        m, n = len(self.model_names), len(self.context_names)
        for field, names in (("model_names", self.model_names),
                             ("context_names", self.context_names)):
            if not names or not all(isinstance(s, str) and s for s in names):
                raise ValueError(f"PerformanceTable.{field} must be non-empty strings, got "
                                 f"{list(names)}")
            dup = sorted({s for s in names if names.count(s) > 1})
            if dup:
                raise ValueError(f"PerformanceTable.{field}: duplicate names {dup}")
        unknown = [s for s in self.model_names if s not in self.context_names]
        if unknown:
            raise ValueError(f"PerformanceTable.model_names {unknown} are not contexts; a model "
                             "is named by the context it was trained on")
        if values.shape != (m, n):
            raise ValueError(f"PerformanceTable.values must have shape (models, contexts) = "
                             f"({m}, {n}), got {values.shape}")
        if np.any(np.isinf(values)):
            raise ValueError("PerformanceTable.values: infinite entries; use a finite loss or "
                             "NaN for 'not evaluated'")
        if not isinstance(self.metric, str) or not self.metric:
            raise ValueError(f"PerformanceTable.metric must be a non-empty string, got "
                             f"{self.metric!r}")
        if not all(isinstance(s, int | np.integer) and not isinstance(s, bool)
                   for s in self.seeds):
            raise ValueError(f"PerformanceTable.seeds must be integers, got {list(self.seeds)}")
        values.setflags(write=False)

    def _index(self, names: tuple[str, ...], key: str | int, what: str) -> int:
        if isinstance(key, int | np.integer) and not isinstance(key, bool):
            if not 0 <= key < len(names):
                raise ValueError(f"{what} index {key} outside 0..{len(names) - 1}")
            return int(key)
        if key not in names:
            raise ValueError(f"unknown {what} {key!r}; known: {', '.join(names)}")
        return names.index(key)

    def value(self, model: str | int, context: str | int) -> float:
        """V[model, context]."""
        return float(self.values[self._index(self.model_names, model, "model"),
                                 self._index(self.context_names, context, "context")])

    def best_model_for(self, context: str | int) -> str:
        """The model with the lowest loss on `context` (Weight Usage); NaN entries are skipped,
        ties go to the first model."""
        col = self.values[:, self._index(self.context_names, context, "context")]
        if np.all(np.isnan(col)):
            raise ValueError(f"no model was evaluated on context {context!r}")
        return self.model_names[int(np.nanargmin(col))]

    def best_models(self) -> dict[str, str]:
        """context -> best model, for every context that some model was evaluated on."""
        return {c: self.best_model_for(c) for j, c in enumerate(self.context_names)
                if not np.all(np.isnan(self.values[:, j]))}

    def best_on_average(self) -> str:
        """The single model with the lowest mean loss over all contexts (the OneContext pick).

        Only models evaluated on every context compete; a partial row cannot be averaged fairly.
        """
        complete = ~np.any(np.isnan(self.values), axis=1)
        if not np.any(complete):
            raise ValueError("best_on_average: no model was evaluated on every context")
        means = np.where(complete, np.nan_to_num(self.values).mean(axis=1), np.inf)
        return self.model_names[int(np.argmin(means))]

    # ---- persistence -------------------------------------------------------------------------
    def _meta(self) -> dict:
        return {"format": FORMAT, "version": VERSION, "metric": self.metric,
                "seeds": [int(s) for s in self.seeds], "command": self.command,
                "notes": self.notes}

    def to_json(self) -> str:
        """JSON text; NaN ("not evaluated") is written as null."""
        rows = [[None if math.isnan(v) else float(v) for v in row] for row in self.values]
        return json.dumps(self._meta() | {"model_names": list(self.model_names),
                                          "context_names": list(self.context_names),
                                          "values": rows}, indent=1)

    def to_csv(self) -> str:
        """CSV text: a `# {metadata json}` line, a header `model,<contexts>`, one row per model;
        values in full precision, `nan` for not evaluated."""
        buf = io.StringIO()
        buf.write("# " + json.dumps(self._meta()) + "\n")
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(["model", *self.context_names])
        for name, row in zip(self.model_names, self.values, strict=True):
            writer.writerow([name, *(repr(float(v)) for v in row)])
        return buf.getvalue()

    def save(self, path: str | os.PathLike) -> Path:
        """Write as .csv or .json (by suffix), atomically (`cnmhe.io.atomic_write_bytes`)."""
        path = Path(path)
        text = {".csv": self.to_csv, ".json": self.to_json}.get(path.suffix)
        if text is None:
            raise ValueError(f"PerformanceTable.save: suffix must be .csv or .json, got "
                             f"{path.suffix!r}")
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, text().encode())
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> PerformanceTable:
        """Read a table written by `save`; ValueError naming the file and the problem."""
        path = Path(path)
        if path.suffix not in (".csv", ".json"):
            raise ValueError(f"PerformanceTable.load: suffix must be .csv or .json, got "
                             f"{path.suffix!r}")
        try:
            text = path.read_text()
            data = _parse_csv(text) if path.suffix == ".csv" else json.loads(text)
            if not isinstance(data, dict) or data.get("format") != FORMAT:
                raise ValueError(f"not a {FORMAT} file")
            if data.get("version") != VERSION:
                raise ValueError(f"version {data.get('version')!r} unsupported; this is "
                                 f"version {VERSION}")
            values = [[math.nan if v is None else _number(v) for v in row]
                      for row in data["values"]]
            n = len(data["context_names"])
            if any(len(row) != n for row in values):
                raise ValueError(f"every row needs {n} values (one per context)")
            return cls(np.array(values, dtype=float).reshape(len(values), n),
                       data["model_names"], data["context_names"], data["metric"],
                       tuple(data.get("seeds", ())), data.get("command", ""),
                       data.get("notes", ""))
        except (KeyError, TypeError, json.JSONDecodeError, csv.Error, ValueError) as err:
            raise ValueError(f"performance table {path.name}: {type(err).__name__}: {err}"
                             ) from None


def _number(v) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float | str):
        raise ValueError(f"value {v!r} is not a number")
    if isinstance(v, str) and v.strip().lower() != "nan":
        try:
            v = float(v)
        except ValueError:
            raise ValueError(f"value {v!r} is not a number (use nan for not evaluated)") from None
    return float(v)


def _parse_csv(text: str) -> dict:
    first, _, body = text.partition("\n")
    if not first.startswith("# "):
        raise ValueError("the first line must be '# {metadata json}'")
    meta = json.loads(first[2:])
    rows = list(csv.reader(io.StringIO(body)))
    if not rows or not rows[0] or rows[0][0] != "model":
        raise ValueError("the header row must be 'model,<context names>'")
    body_rows = [r for r in rows[1:] if r]
    return meta | {"context_names": rows[0][1:], "model_names": [r[0] for r in body_rows],
                   "values": [r[1:] for r in body_rows]}


def plot_table(table: PerformanceTable, path: str | os.PathLike) -> Path:
    """Heat map of V (models x contexts) with every cell annotated and the best model per
    context (column) boxed and bold; written atomically (format from the suffix, e.g. .png).

    Uses matplotlib's object API on an Agg canvas: no pyplot state, no display needed.
    """
    path = Path(path)
    m, n = table.values.shape
    fig = Figure(figsize=(1.0 + 0.75 * n, 1.2 + 0.45 * m), layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    masked = np.ma.masked_invalid(table.values)
    image = ax.imshow(masked, cmap="viridis_r", aspect="auto")
    fig.colorbar(image, ax=ax, label=f"{table.metric} (lower is better)")
    best = {j: table.model_names.index(table.best_model_for(j)) for j in range(n)
            if not np.all(np.isnan(table.values[:, j]))}
    lo, hi = np.nanmin(table.values), np.nanmax(table.values)
    for i in range(m):
        for j in range(n):
            v = table.values[i, j]
            dark = not np.isnan(v) and hi > lo and (v - lo) / (hi - lo) > 0.6
            ax.text(j, i, "-" if np.isnan(v) else f"{v:.3g}", ha="center", va="center",
                    fontsize=7, color="white" if dark else "black",
                    fontweight="bold" if best.get(j) == i else "normal")
    for j, i in best.items():
        ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="red", lw=2))
    ax.set_xticks(range(n), table.context_names, rotation=45, ha="right", fontsize=7)
    ax.set_yticks(range(m), table.model_names, fontsize=7)
    ax.set_xlabel("evaluated on context")
    ax.set_ylabel("model trained on")
    ax.set_title(f"Performance table V ({table.metric}); box = best model per context",
                 fontsize=9)
    buf = io.BytesIO()
    fig.savefig(buf, format=path.suffix.lstrip(".") or "png", dpi=120)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    return path
