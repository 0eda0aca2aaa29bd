"""A folder of flight logs as a training and selection data set: logs grouped by their context
label, a train / validation split per context, and the context space the labels span.

Split: within each context the logs are sorted by file name; the last `holdout` of them are
validation logs, the rest training logs. A context with `holdout` logs or fewer has no log to
spare: its logs serve both (recorded as `shared`, and said in every summary).

Context coordinates (for the GP): every log's numeric `context_value` where all logs carry one
(all logs of a label must agree); otherwise, if every label names a simulator context (`cnmhe
contexts`), that context's wind (the paper's space); otherwise a ValueError that names the
labels without values and the fix.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cnmhe.contextual import ContextSpace
from cnmhe.dynamics import VehicleParams
from cnmhe.logs._estimators import common_vehicle
from cnmhe.logs._replay import PreparedLog, prepare_log, replay_batch
from cnmhe.logs._replay_logs import _unique_names, force_rmse, read_logs
from cnmhe.world import CONTEXT_NAMES, context_by_name

_LABEL = re.compile(r"^[A-Za-z0-9_\-.]+$")


@dataclass
class LogSet:
    """Logs of one vehicle grouped by context.

    Attributes:
        paths, names: per log, its file and a unique short name.
        preps: per log, the packets at the estimator rate (`prepare_log`).
        contexts: the context labels present, sorted.
        train, validation: label -> log indices.
        shared: labels whose logs serve for both training and validation.
        vehicle: the logs' common vehicle.
    """

    paths: list[Path]
    names: list[str]
    preps: list[PreparedLog]
    contexts: list[str]
    train: dict[str, list[int]]
    validation: dict[str, list[int]]
    shared: list[str]
    vehicle: VehicleParams

    def label(self, i: int) -> str:
        return self.preps[i].log.meta.context

    def validation_indices(self) -> list[int]:
        return [i for c in self.contexts for i in self.validation[c]]

    def split_dict(self) -> dict:
        """The split in words, for manifests and summaries."""
        return {c: {"train": [self.names[i] for i in self.train[c]],
                    "validation": [self.names[i] for i in self.validation[c]],
                    "shared": c in self.shared} for c in self.contexts}


def load_log_set(paths: Sequence[str | Path], holdout: int = 1, config=None,
                 contexts: Sequence[str] | None = None, progress=None) -> LogSet:
    """Read, validate and split logs (every problem of every log in one LogValidationError).

    `contexts` keeps only the logs with these labels (default: every log); a label that no log
    carries is a ValueError. `config` holds the validation thresholds and size limits,
    `progress` is passed to `read_logs`.
    """
    if isinstance(holdout, bool) or not isinstance(holdout, int) or holdout < 0:
        raise ValueError(f"--holdout {holdout!r}: give the number of logs per context kept for "
                         "validation, an integer >= 0")
    paths = [Path(p) for p in paths]
    logs = read_logs(paths, config, progress)
    if contexts is not None:
        present = sorted({log.meta.context for log in logs})
        absent = [c for c in contexts if c not in present]
        if absent or not contexts:
            raise ValueError(f"--contexts {list(contexts)}: {absent or 'none given'}; the logs "
                             f"hold {present}")
        keep = [i for i, log in enumerate(logs) if log.meta.context in set(contexts)]
        paths, logs = [paths[i] for i in keep], [logs[i] for i in keep]
    vehicle = common_vehicle(logs)
    names = _unique_names(paths)
    bad = sorted({log.meta.context for log in logs if not _LABEL.match(log.meta.context or "")})
    if bad:
        raise ValueError(f"context labels {bad} cannot name a model file; use letters, digits, "
                         "'_', '-' and '.' in the logs' metadata field 'context'")
    preps = [prepare_log(log) for log in logs]
    contexts = sorted({log.meta.context for log in logs})
    train, validation, shared = {}, {}, []
    for c in contexts:
        idx = sorted((i for i, log in enumerate(logs) if log.meta.context == c),
                     key=lambda i: paths[i].name)
        if holdout == 0 or len(idx) <= holdout:  # no log to spare: use them for both
            train[c] = validation[c] = idx
            shared.append(c)
        else:
            train[c], validation[c] = idx[:-holdout], idx[-holdout:]
    return LogSet(paths, names, preps, contexts, train, validation, shared, vehicle)


def log_context_space(ls: LogSet) -> ContextSpace:
    """The GP's context space over the labels of `ls` (see the module docstring)."""
    values: dict[str, tuple] = {}
    missing = []
    for i, prep in enumerate(ls.preps):
        c, v = prep.log.meta.context, tuple(prep.log.meta.context_value)
        if not v:
            missing.append(c)
            continue
        if c in values and not np.allclose(values[c], v, rtol=1e-9, atol=1e-12):
            raise ValueError(f"logs of context {c!r} disagree on context_value: {values[c]} vs "
                             f"{v} ({ls.names[i]}); one label must mean one context")
        values.setdefault(c, v)
    if len(ls.contexts) < 2:
        raise ValueError(f"the logs hold a single context {ls.contexts}; selection needs "
                         "flights of at least two contexts")
    if not missing:
        dims = {len(v) for v in values.values()}
        if len(dims) != 1:
            raise ValueError(f"context_value has different lengths across contexts "
                             f"({ {c: len(v) for c, v in values.items()} }); give every log the "
                             "same number of values")
        d = dims.pop()
        feats = [values[c] for c in ls.contexts]
        return ContextSpace.from_features(ls.contexts, feats, [f"value_{j}" for j in range(d)],
                                          description="context_value of the logs")
    unknown = sorted({c for c in missing if c not in CONTEXT_NAMES})
    if unknown:
        raise ValueError(f"contexts {unknown} have no context_value and are not simulator "
                         "contexts; add a numeric context_value (for example the wind speed in "
                         "m/s) to the metadata of their logs, or leave them out with --contexts")
    space = ContextSpace.paper(contexts=[context_by_name(c) for c in ls.contexts])
    if space.names != tuple(ls.contexts):  # rows of V are in ls.contexts' order
        raise RuntimeError(f"context space order {space.names} differs from {ls.contexts}")
    return space


def rmse_by_context(ls: LogSet, estimator, indices: Sequence[int] | None = None,
                    batch_size: int = 32) -> tuple[np.ndarray, dict[str, float | None]]:
    """Replay `estimator` over logs (default: every validation log) and average the force RMSE.

    Returns:
        ((n_contexts,) mean RMSE per context of `ls.contexts` (NaN where no log has a reference
        force), {log name: RMSE or None}).
    """
    indices = ls.validation_indices() if indices is None else list(indices)
    items = [(ls.preps[i].meas, ls.preps[i].info) for i in indices]
    out = replay_batch(estimator, items, batch_size=batch_size)
    per_log = {}
    for i, res in zip(indices, out, strict=True):
        prep = ls.preps[i]
        per_log[ls.names[i]] = force_rmse(res[0], np.asarray(prep.info.F_true_w),
                                          np.asarray(prep.meas.valid))
    row = np.full(len(ls.contexts), np.nan)
    for j, c in enumerate(ls.contexts):
        vals = [per_log[ls.names[i]] for i in indices if ls.label(i) == c
                and per_log[ls.names[i]] is not None]
        if vals:
            row[j] = float(np.mean(vals))
    return row, per_log
