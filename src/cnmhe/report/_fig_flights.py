"""Fig. 7: APE over time of every method on one scenario, and the 3D figure-8 paths, drawn by
_flight_plots.py from one seed's FlightRecords; plus reading those records back from Parquet."""

from __future__ import annotations

import os
from collections import namedtuple
from collections.abc import Mapping
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq

from cnmhe.report._figures import write_atomically
from cnmhe.report._flight_plots import plot_ape_over_time, plot_path_3d
from cnmhe.report._results import EvalResults
from cnmhe.report._table1 import ENV_WORDS, TRAJ_WORDS
from cnmhe.world import CONTEXTS, ENVIRONMENTS

_AXES = {("x", "y", "z"), ("w", "x", "y", "z")}


def read_record(path: str | os.PathLike):
    """A FlightRecord written as Parquet (one row per 50 Hz frame, columns like p_w_x, q_wb_w)
    read back as a named tuple of read-only NumPy arrays: (T,) or (T, 3) / (T, 4) fields."""
    table = pq.read_table(path)
    fields: dict[str, np.ndarray] = {}  # in column order: a vector where its first axis was
    grouped: dict[str, dict[str, np.ndarray]] = {}
    for name in table.column_names:
        base, _, ax = name.rpartition("_")
        if base and ax in ("w", "x", "y", "z"):
            if base not in grouped:
                fields[base] = np.empty(0)  # a placeholder that keeps the column order
            grouped.setdefault(base, {})[ax] = table.column(name).to_numpy()
        else:
            fields[name] = table.column(name).to_numpy()
    for base, cols in grouped.items():
        axes = tuple(a for a in ("w", "x", "y", "z") if a in cols)
        if axes in _AXES:
            fields[base] = np.stack([cols[a] for a in axes], axis=-1)
        else:  # not a vector after all (plain names that happen to end in _x etc.)
            del fields[base]
            fields.update({f"{base}_{a}": cols[a] for a in axes})
    for a in fields.values():
        a.setflags(write=False)
    return namedtuple("StoredRecord", list(fields), rename=True)(*fields.values())


def load_records(results: EvalResults, root: str | os.PathLike, seed: int | None = None,
                 trajectories=("square", "figure8")) -> dict[tuple[int, str], dict]:
    """Records of one seed for Fig. 7: {(env, trajectory): {method: record}}.

    Args:
        results: the evaluation; rows without a `record` path are skipped.
        root: the folder the record paths are relative to (the results file's folder).
        seed: which seed (default: the first of results.seeds with any record).
        trajectories: which trajectories to load (hover: corner 0).
    """
    with_records = [r for r in results.rows if r.record and r.trajectory in trajectories
                    and r.corner == 0]
    if seed is None:
        seeds = [s for s in results.seeds if any(r.seed == s for r in with_records)]
        if not seeds:
            return {}
        seed = seeds[0]
    out: dict[tuple[int, str], dict] = {}
    for r in sorted(with_records, key=lambda r: (r.env, r.trajectory,
                                                 results.methods.index(r.method))):
        if r.seed == seed and r.record:  # (every row here has a record)
            out.setdefault((r.env, r.trajectory), {})[r.method] = read_record(
                Path(root) / r.record)
    return out


def ape_figure_name(env: int, trajectory: str) -> str:
    return f"ape_over_time_env{env}_{trajectory}.png"


def path3d_figure_name(env: int) -> str:
    return f"figure8_3d_env{env}.png"


def plot_flight_figures(records: Mapping[tuple[int, str], Mapping[str, object]],
                        out_dir: str | os.PathLike, labels: Mapping[str, str] | None = None,
                        environments=None, contexts=None) -> list[Path]:
    """Write ape_over_time_env<e>_<trajectory>.png for every scenario in `records` and
    figure8_3d_env<e>.png for every figure-8 one (paths against the reference, with the fans).

    Args:
        records: {(env, trajectory): {method key: FlightRecord of one flight}}.
        out_dir: folder to write into.
        labels: method key -> legend name (default: the keys).
        environments, contexts: default cnmhe.world.ENVIRONMENTS and CONTEXTS.
    Returns:
        the paths written, in the order of `records`.
    """
    envs = {e.index: e for e in (ENVIRONMENTS if environments is None else environments)}
    contexts = CONTEXTS if contexts is None else contexts
    labels = dict(labels or {})
    out_dir = Path(out_dir)
    written = []
    for (env, traj), by_method in records.items():
        if not by_method:
            continue
        named = {labels.get(m, m): rec for m, rec in by_method.items()}
        title = f"Environment {ENV_WORDS.get(env, env)}, {TRAJ_WORDS.get(traj, traj)}"
        written.append(write_atomically(
            out_dir / ape_figure_name(env, traj),
            lambda p, named=named, title=title: plot_ape_over_time(named, contexts, p, title)))
        if traj == "figure8":
            e = envs.get(env)
            bounds = (e.bounds_lo, e.bounds_hi) if e is not None else None
            fans = (list(zip(np.asarray(e.field.fans.position_w),
                             np.asarray(e.field.fans.direction_w), strict=True))
                    if e is not None else None)
            written.append(write_atomically(
                out_dir / path3d_figure_name(env),
                lambda p, named=named, bounds=bounds, fans=fans, title=title: plot_path_3d(
                    named, p, bounds=bounds, fans=fans, title=f"{title}: 3D path")))
    return written
