"""The results of the paper's evaluation grid (section "Real-World Evaluation", Table I, Fig. 6):
one row per flight, with the configuration and the seeds that produced them. JSON on disk.

The `cnmhe reproduce` pipeline fills an `EvalResults`; the report layer only reads it. Every
field is checked when the object is built (and therefore when a file is loaded), with a
ValueError naming the field, the value and what is allowed.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from cnmhe.io import atomic_write_text

FORMAT = "cnmhe-eval-results"
VERSION = 1
ENVS: tuple[int, ...] = (1, 2, 3)
EVAL_TRAJECTORIES: tuple[str, ...] = ("hover", "square", "figure8")
HOVER_CORNERS: tuple[int, ...] = (0, 1, 2, 3)

# The paper's row names for the method keys of cnmhe.experiments.METHODS (Table I order).
DEFAULT_LABELS: dict[str, str] = {
    "base": "Base Controller", "mhe": "MHE (fixed weights)", "neuromhe": "NeuroMHE",
    "one": "OneContext-NeuroMHE", "k": "ThreeContext-NeuroMHE",
    "full": "FullContext-NeuroMHE", "random-k": "RandomK-NeuroMHE",
    "kmedian-k": "KMedianK-NeuroMHE",
}


def _is_int(x) -> bool:
    return isinstance(x, int) and not isinstance(x, bool)


def _check_value(name: str, value, optional: bool) -> float | None:
    if value is None:
        if optional:
            return None
        raise ValueError(f"FlightRow.{name} is None; a flight that did not crash needs a number")
    if isinstance(value, bool) or not isinstance(value, int | float) \
            or not math.isfinite(value) or value < 0:
        raise ValueError(f"FlightRow.{name} = {value!r}; allowed: a finite number >= 0 (m or N)"
                         " or None")
    return float(value)


@dataclass(frozen=True)
class FlightRow:
    """One evaluated flight.

    Attributes:
        method: method key (e.g. "base", "one", "k", "full"; see cnmhe.experiments.METHODS).
        env: test environment 1, 2 or 3.
        trajectory: "hover", "square" or "figure8".
        corner: hover start corner 0..3 (quadrant order of cnmhe.world); 0 for the others.
        seed: the flight's random seed.
        rmse_ape: RMSE of the absolute position error over the flight, m; None if crashed.
        max_ape: maximum APE over the flight, m (Fig. 6); None if crashed.
        crashed: whether the flight crashed (its numbers are then None, never averaged).
        force_rmse: RMSE of the disturbance-force estimate, N; None without an estimate.
        record: optional path of the flight's 50 Hz FlightRecord (Parquet), relative to the
            results file's folder.
    """

    method: str
    env: int
    trajectory: str
    corner: int
    seed: int
    rmse_ape: float | None
    max_ape: float | None
    crashed: bool
    force_rmse: float | None = None
    record: str | None = None

    def __post_init__(self):
        if not isinstance(self.method, str) or not self.method:
            raise ValueError(f"FlightRow.method = {self.method!r}; allowed: a non-empty string")
        if not _is_int(self.env) or self.env not in ENVS:
            raise ValueError(f"FlightRow.env = {self.env!r}; allowed: {ENVS}")
        if self.trajectory not in EVAL_TRAJECTORIES:
            raise ValueError(f"FlightRow.trajectory = {self.trajectory!r}; allowed: "
                             f"{EVAL_TRAJECTORIES}")
        corners = HOVER_CORNERS if self.trajectory == "hover" else (0,)
        if not _is_int(self.corner) or self.corner not in corners:
            raise ValueError(f"FlightRow.corner = {self.corner!r} for a {self.trajectory} "
                             f"flight; allowed: {corners}")
        if not _is_int(self.seed):
            raise ValueError(f"FlightRow.seed = {self.seed!r}; allowed: an integer")
        if not isinstance(self.crashed, bool):
            raise ValueError(f"FlightRow.crashed = {self.crashed!r}; allowed: True or False")
        for name in ("rmse_ape", "max_ape"):
            value = getattr(self, name)
            if self.crashed and value is not None:
                raise ValueError(f"FlightRow.{name} = {value!r} on a crashed flight; allowed: "
                                 "None (a crashed flight is reported as crashed, not a number)")
            object.__setattr__(self, name, _check_value(name, value, optional=self.crashed))
        object.__setattr__(self, "force_rmse", _check_value("force_rmse", self.force_rmse, True))
        if self.record is not None and (not isinstance(self.record, str) or not self.record):
            raise ValueError(f"FlightRow.record = {self.record!r}; allowed: a relative path "
                             "string or None")

    @classmethod
    def from_metrics(cls, row: dict, record: str | None = None) -> FlightRow:
        """From one row of the evaluation grid: method, env, trajectory, corner, seed plus the
        `cnmhe.experiments.flight_metrics` dict; other keys are ignored, NumPy scalars become
        Python numbers."""
        missing = [k for k in ("method", "env", "trajectory", "corner", "seed", "crashed",
                               "rmse_ape", "max_ape") if k not in row]
        if missing:
            raise ValueError(f"FlightRow.from_metrics: the row lacks {missing}")

        def num(x):
            return None if x is None else float(x)

        return cls(str(row["method"]), int(row["env"]), str(row["trajectory"]),
                   int(row["corner"]), int(row["seed"]), num(row["rmse_ape"]),
                   num(row["max_ape"]), bool(row["crashed"]), num(row.get("force_rmse")),
                   record)

    @property
    def key(self) -> tuple[str, int, str, int, int]:
        """(method, env, trajectory, corner, seed): unique within an EvalResults."""
        return (self.method, self.env, self.trajectory, self.corner, self.seed)


def _json_ready(obj, where: str) -> None:
    try:
        json.dumps(obj, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise ValueError(f"EvalResults.{where} must be JSON-serialisable (str keys, numbers, "
                         f"strings, lists, dicts; no NaN): {e}") from None


@dataclass(frozen=True)
class EvalResults:
    """The whole evaluation: flights, method order, configuration, seeds.

    Attributes:
        rows: every flight (FlightRow), unique by (method, env, trajectory, corner, seed).
        methods: method keys in display order (Table I rows); every row's method among them.
        config: the configuration that produced the flights (JSON-serialisable dict).
        seeds: the seeds of the grid; every row's seed among them.
        notes: free text shown in the report.
        labels: display names by method key, overriding DEFAULT_LABELS (e.g. "k" with K = 5).
    """

    rows: tuple[FlightRow, ...]
    methods: tuple[str, ...]
    config: dict[str, Any] = field(default_factory=dict)
    seeds: tuple[int, ...] = ()
    notes: str = ""
    labels: dict[str, str] = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "rows", tuple(self.rows))
        object.__setattr__(self, "methods", tuple(self.methods))
        object.__setattr__(self, "seeds", tuple(self.seeds))
        if not all(isinstance(r, FlightRow) for r in self.rows):
            raise ValueError("EvalResults.rows must be FlightRow objects, got "
                             f"{sorted({type(r).__name__ for r in self.rows})}")
        if not self.methods or not all(isinstance(m, str) and m for m in self.methods):
            raise ValueError(f"EvalResults.methods = {list(self.methods)}; allowed: a non-empty "
                             "list of method keys")
        dup = sorted({m for m in self.methods if self.methods.count(m) > 1})
        if dup:
            raise ValueError(f"EvalResults.methods: duplicate keys {dup}")
        if not all(_is_int(s) for s in self.seeds) or len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"EvalResults.seeds = {list(self.seeds)}; allowed: distinct integers")
        unknown = sorted({r.method for r in self.rows} - set(self.methods))
        if unknown:
            raise ValueError(f"EvalResults.rows use methods {unknown} missing from "
                             f"EvalResults.methods = {list(self.methods)}; add them")
        stray = sorted({r.seed for r in self.rows} - set(self.seeds))
        if stray:
            raise ValueError(f"EvalResults.rows use seeds {stray} missing from "
                             f"EvalResults.seeds = {list(self.seeds)}; add them")
        seen: set = set()
        for r in self.rows:
            if r.key in seen:
                raise ValueError(f"EvalResults.rows: flight (method, env, trajectory, corner, "
                                 f"seed) = {r.key} appears twice")
            seen.add(r.key)
        if not isinstance(self.config, dict):
            raise ValueError(f"EvalResults.config must be a dict, got {type(self.config).__name__}")
        _json_ready(self.config, "config")
        if not isinstance(self.notes, str):
            raise ValueError(f"EvalResults.notes must be a string, got {self.notes!r}")
        if not isinstance(self.labels, dict) or not all(
                isinstance(k, str) and isinstance(v, str) and v for k, v in self.labels.items()):
            raise ValueError(f"EvalResults.labels = {self.labels!r}; allowed: a dict of method "
                             "key -> non-empty display name")

    def label(self, method: str) -> str:
        """Display name of a method key (labels, then DEFAULT_LABELS, then the key itself)."""
        return self.labels.get(method, DEFAULT_LABELS.get(method, method))

    def select(self, *, method=None, env=None, trajectory=None) -> tuple[FlightRow, ...]:
        """The rows matching every given field."""
        return tuple(r for r in self.rows
                     if (method is None or r.method == method) and (env is None or r.env == env)
                     and (trajectory is None or r.trajectory == trajectory))

    def crashed_rows(self) -> tuple[FlightRow, ...]:
        return tuple(r for r in self.rows if r.crashed)

    def as_dict(self) -> dict:
        return {"format": FORMAT, "version": VERSION, "methods": list(self.methods),
                "labels": dict(self.labels), "seeds": list(self.seeds), "notes": self.notes,
                "config": self.config, "rows": [asdict(r) for r in self.rows]}

    def to_json(self) -> str:
        return json.dumps(self.as_dict(), indent=1, allow_nan=False)

    @classmethod
    def from_dict(cls, d: dict) -> EvalResults:
        """Build from `as_dict()` output; checks the format tag, version and every field."""
        if not isinstance(d, dict) or d.get("format") != FORMAT:
            raise ValueError(f"not an evaluation results file: format = "
                             f"{d.get('format') if isinstance(d, dict) else d!r}; expected "
                             f"{FORMAT!r}")
        if d.get("version") != VERSION:
            raise ValueError(f"results version = {d.get('version')!r}; this code reads {VERSION}")
        rows = []
        for i, r in enumerate(d.get("rows", [])):
            try:
                rows.append(FlightRow(**r))
            except TypeError as e:
                raise ValueError(f"results rows[{i}]: {e}; fields: "
                                 f"{list(FlightRow.__dataclass_fields__)}") from None
        return cls(tuple(rows), tuple(d.get("methods", ())), d.get("config", {}),
                   tuple(d.get("seeds", ())), d.get("notes", ""), d.get("labels", {}))

    @classmethod
    def from_json(cls, text: str) -> EvalResults:
        return cls.from_dict(json.loads(text))

    def save(self, path: str | os.PathLike) -> Path:
        """Write as JSON, atomically (temporary file, then rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, self.to_json() + "\n")
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> EvalResults:
        return cls.from_json(Path(path).read_text(encoding="utf-8"))
