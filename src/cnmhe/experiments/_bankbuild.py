"""Build a model bank: Algorithm 1 (GP selection with budget K, training each picked context and
filling its row of V), or every context at once (FullContext, and K-context banks chosen from
the full table: the same picks as the sequential algorithm, since training a context does not
depend on when it is trained)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from cnmhe.contextual import ContextSpace, PerformanceTable, SelectionConfig, select_contexts
from cnmhe.contextual._bank import write_manifest
from cnmhe.experiments._contextual import choose_contexts, fitted_recognizer
from cnmhe.experiments._pipeline import evaluate_models, train_models
from cnmhe.world import CONTEXT_NAMES


def _table(arrays: dict, names: list[str], metric: str, seeds: int, command: str, contexts):
    return PerformanceTable(np.asarray(arrays[metric]), tuple(names), tuple(contexts),
                            metric=metric, seeds=tuple(range(seeds)), command=command,
                            notes="straight training line per context, validation seeds, "
                                  "disturbance-aware control fed by each model")


def _trace_dict(trace, space) -> dict:
    if trace is None:
        return {}
    d = {"order": [int(i) for i in trace.order], "names": [space.names[i] for i in trace.order]}
    for key in ("acquisition", "mu", "sigma"):
        val = getattr(trace, key, None)
        if val is not None:
            d[key] = np.asarray(val, float).tolist()
    return d


def build_bank(root: str | Path, budget: int, train_config: dict, *, full: bool = False,
               seeds: int = 2, metric: str = "rmse_ape", executor: str = "local",
               workers: int = 2, selection: SelectionConfig | None = None, random_seed: int = 0,
               command: str = "", progress: Callable[[str], None] | None = None,
               contexts: list[str] | None = None) -> dict:
    """Train, evaluate and select; write the bank folder; return a summary dict.

    Args:
        root: bank folder. budget: K. train_config: TrainConfig as a dict (as_dict()).
        full: train every context (needed by FullContext and OneContext) and choose the GP,
            random and k-median banks from the full table; otherwise run Algorithm 1 and
            train only the K picked contexts.
        seeds: validation seeds per cell of V. metric: V's metric.
        contexts: the context space (default the paper's 13).
    """
    from cnmhe.world import context_by_name

    root = Path(root)
    contexts = list(contexts or CONTEXT_NAMES)
    space = ContextSpace.paper(contexts=[context_by_name(c) for c in contexts])
    selection = selection or SelectionConfig()  # the paper's rule unless `cnmhe select` says
    say = progress or (lambda msg: None)
    if not 1 <= budget <= space.n:
        raise ValueError(f"--budget {budget} must lie in 1..{space.n} (the number of contexts)")
    sel = {}
    if full:
        names = list(contexts)
        say(f"training {len(names)} contexts")
        train_models(root, names, train_config, executor=executor, workers=workers)
        say("evaluating every model on every context (V)")
        ev = evaluate_models(root, names, seeds=seeds, executor=executor, workers=workers,
                             contexts=contexts)
        V = _table(ev["arrays"], names, metric, seeds, command, contexts)
        picks_gp, trace = choose_contexts("gp", V, budget, space=space, config=selection)
        sel["gp"] = _trace_dict(trace, space)
        for how in ("random", "kmedian"):
            order, _ = choose_contexts(how, V, budget, space=space, seed=random_seed)
            sel[how] = {"order": [int(i) for i in order], "names": [space.names[i] for i in order]}
        order = names
    else:
        rows, evs = {}, []

        def train_and_evaluate(i: int) -> np.ndarray:
            name = space.names[i]
            say(f"step {len(rows) + 1}/{budget}: training {name}")
            train_models(root, [name], train_config, executor=executor, workers=1)
            ev = evaluate_models(root, [name], seeds=seeds, executor=executor, workers=1,
                                 contexts=contexts)
            evs.append(ev)
            rows[name] = {k: v[0] for k, v in ev["arrays"].items()}
            return rows[name][metric]

        trace = select_contexts(space, budget, train_and_evaluate, selection)
        order = [space.names[i] for i in trace.order]
        sel["gp"] = _trace_dict(trace, space)
        arrays = {k: np.stack([rows[n][k] for n in order]) for k in rows[order[0]]}
        V = _table(arrays, order, metric, seeds, command, contexts)
        ev = {"arrays": arrays, "winds": sum((e["winds"] for e in evs), []),
              "labels": sum((e["labels"] for e in evs), []),
              "true_winds": sum((e["true_winds"] for e in evs), [])}
    rec = fitted_recognizer(ev)
    other = {k: np.asarray(v).tolist() for k, v in ev["arrays"].items()}
    write_manifest(root, order, table=V, selection=sel, selector=selection.as_dict(),
                   budget=int(budget), full=bool(full),
                   recognizer={"prototypes": np.asarray(rec.prototypes).tolist()},
                   training=train_config, metrics=other, command=command)
    from cnmhe.contextual import plot_table

    plot_table(V, root / "V.png")
    return {"root": str(root), "models": order, "selection": sel, "table": V}
