"""`cnmhe train --logs` and `cnmhe select --logs`: models and model banks from flight logs.

- `train_on_logs`: one context's model from its training logs (`_logtrain.py`), then replayed on
  every context's validation logs beside the hand-tuned MHE and the disturbance EKF;
- `select_from_logs`: Algorithm 1 over the contexts the logs hold. Each pick trains a model on
  that context's training logs; its row of V is its mean force RMSE on every context's
  validation logs (by replay). The bank folder is the same as a simulator-built one (models/,
  V.json / V.csv / V.png, manifest.json) plus the recogniser's prototypes over the logs'
  contexts, so `cnmhe replay --bank` (and any other user of a bank) can run it.

Nothing is tuned on validation logs: they only fill V and the summaries.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cnmhe.contextual import PerformanceTable, SelectionConfig, plot_table, select_contexts
from cnmhe.contextual._bank import write_manifest
from cnmhe.contextual._recognizer import drag_coefficient, fit_prototypes
from cnmhe.io import atomic_write_text
from cnmhe.learning._train import TrainConfig, TrainResult, save_trained
from cnmhe.logs._estimators import baseline_estimators, model_estimator, replay_config
from cnmhe.logs._logset import LogSet, log_context_space, rmse_by_context
from cnmhe.logs._train import log_train_config, train_from_logs, training_flights

Progress = Callable[[str, int, int], None]


def _train(ls: LogSet, context: str, cfg: TrainConfig, progress: Progress | None
           ) -> TrainResult:
    idx = ls.train[context]
    flights = training_flights([ls.preps[i] for i in idx], [ls.names[i] for i in idx])
    return train_from_logs(flights, context, cfg, vehicle=ls.vehicle, progress=progress)


def _save(root: Path, context: str, result: TrainResult, ls: LogSet) -> Path:
    from cnmhe.report._training import plot_training_curve

    result.meta["training"]["split"] = ls.split_dict()[context]
    path = save_trained(root / "models" / f"{context}.cnmhe", result)
    plot_training_curve(result.curve, root / "models" / f"{context}.curve.png", title=context)
    return path


def train_on_logs(ls: LogSet, context: str, out: str | Path, cfg: TrainConfig, *,
                  progress: Progress | None = None) -> dict:
    """Train `context`'s model from its logs; write OUT/models/<context>.cnmhe, its curve and
    OUT/models/<context>.logs.json (force RMSE per context on the validation logs: the
    disturbance EKF, the hand-tuned MHE and the trained NeuroMHE)."""
    if context not in ls.contexts:
        raise ValueError(f"--context {context!r}: no log has this label; the logs hold "
                         f"{ls.contexts}")
    cfg = log_train_config(cfg)
    out = Path(out)
    result = _train(ls, context, cfg, progress)
    path = _save(out, context, result, ls)
    name, trained = model_estimator(path, ls.vehicle)
    ests = {**baseline_estimators(ls.vehicle), name: trained}
    rows, per_log = {}, {}
    for n, est in ests.items():
        rows[n], per_log[n] = rmse_by_context(ls, est)
    summary = {"context": context, "model": str(path), "converged": result.converged,
               "episodes": len(result.curve), "wall_s": result.wall_s,
               "contexts": ls.contexts, "split": ls.split_dict(),
               "force_rmse_by_context": {n: _listed(r) for n, r in rows.items()},
               "force_rmse_by_log": per_log, "estimators": list(ests)}
    atomic_write_text(out / "models" / f"{context}.logs.json", json.dumps(summary, indent=1))
    return summary


def _listed(row) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(row, float)]


def log_prototypes(ls: LogSet) -> np.ndarray:
    """(n_contexts, 3) the recogniser's wind prototypes from the training logs: the mean of
    v + F_ref / c over frames where that wind is at least half its peak (the calm ends of a
    flight left out), c the vehicle's drag coefficient."""
    c = drag_coefficient(ls.vehicle)
    winds, labels = [], []
    for j, ctx in enumerate(ls.contexts):
        for i in ls.train[ctx]:
            prep = ls.preps[i]
            w = np.asarray(prep.meas.v_w) + np.asarray(prep.info.F_true_w) / c
            w[~np.asarray(prep.meas.valid)] = np.nan
            winds.append(w)
            labels.append(j)
    proxy = [np.where(np.isfinite(w), w, 0.0) for w in winds]
    return fit_prototypes(winds, labels, len(ls.contexts), true_wind=proxy)


def select_from_logs(ls: LogSet, budget: int, out: str | Path, cfg: TrainConfig, *,
                     selection: SelectionConfig | None = None, command: str = "",
                     progress: Progress | None = None,
                     say: Callable[[str], None] | None = None) -> dict:
    """Algorithm 1 on logs: pick `budget` contexts by the GP acquisition, train each from its
    logs, fill its row of V by replay; write the bank into `out`. Returns a summary dict
    (picks, V, the hand-tuned MHE's row, the split)."""
    cfg = log_train_config(cfg)
    space = log_context_space(ls)
    if not 1 <= budget <= space.n:
        raise ValueError(f"--budget {budget} must lie in 1..{space.n} (the contexts in the logs: "
                         f"{ls.contexts})")
    out = Path(out)
    say = say or (lambda m: None)
    baseline = {n: rmse_by_context(ls, e)[0] for n, e in baseline_estimators(ls.vehicle).items()}
    blind = [c for c, v in zip(space.names, baseline["mhe"], strict=True) if not np.isfinite(v)]
    if blind:
        raise ValueError(f"contexts {blind}: no validation log has a reference force, so V "
                         "cannot be evaluated there. Fix: add F_res_x..F_res_z or acc_x..acc_z "
                         "to their logs, or leave them out with --contexts")

    def train_and_evaluate(i: int) -> np.ndarray:
        ctx = space.names[i]
        say(f"training {ctx} from {len(ls.train[ctx])} log(s)")
        path = _save(out, ctx, _train(ls, ctx, cfg, progress), ls)
        return rmse_by_context(ls, model_estimator(path, ls.vehicle)[1])[0]

    selection = selection or SelectionConfig()  # the paper's rule unless `cnmhe select` says
    trace = select_contexts(space, budget, train_and_evaluate, selection)
    order = list(trace.names)
    V = PerformanceTable(trace.rows, order, space.names, metric="force_rmse_n", seeds=(),
                         command=command, notes="force RMSE on the validation logs (replay)")
    protos = log_prototypes(ls)
    sel = {"gp": {"order": [int(i) for i in trace.order], "names": order,
                  "acquisition": np.nan_to_num(trace.acquisition, nan=-1.0).tolist()}}
    write_manifest(out, order, table=V, selection=sel, selector=selection.as_dict(),
                   budget=int(budget), full=False,
                   source="logs", space_contexts=list(space.names),
                   recognizer={"prototypes": protos.tolist(), "contexts": list(space.names),
                               "drag": drag_coefficient(ls.vehicle).tolist()},
                   baselines={n: _listed(r) for n, r in baseline.items()},
                   split=ls.split_dict(), training=cfg.as_dict(), command=command)
    plot_table(V, out / "V.png")
    return {"root": str(out), "picks": order, "table": V, "baselines": baseline,
            "space": space, "split": ls.split_dict(), "trace": trace}


def bank_estimator_from_folder(root: str | Path, vehicle, *, budget: int | None = None,
                               recognise_from: str = "window", exact: bool = False):
    """(name, BankEstimator) of a bank folder for replay: the GP picks (the first `budget`, or
    the manifest's budget), each context's model = the pick with the lowest V on it, the context
    recognised online from the manifest's prototypes, reading `recognise_from`'s force (see
    `cnmhe.contextual._recognizer`); the MHE in the setting of `replay_config(exact)`.

    Works for banks built from logs (contexts = the logs' labels) and from the simulator
    (contexts = the 13 training contexts; prototypes indexed by them).
    """
    import jax.numpy as jnp

    from cnmhe.contextual._bank import load_bank
    from cnmhe.contextual._recognizer import RecognizerConfig
    from cnmhe.contextual._switching import BankEstimator
    from cnmhe.learning import load_net

    root = Path(root)
    b = load_bank(root)
    if b.table is None:
        raise ValueError(f"bank {root} has no performance table V; rebuild it with `cnmhe select`")
    sel = b.manifest.get("selection", {}).get("gp", {}).get("names") or list(b.table.model_names)
    k = int(budget or b.manifest.get("budget") or len(sel))
    picks = [p for p in sel[:k] if p in b.contexts]
    if not picks:
        raise ValueError(f"bank {root}: none of the selected contexts {sel[:k]} has a model file")
    V = np.asarray(b.table.values)
    rows = [list(b.table.model_names).index(p) for p in picks]
    best_in_v = np.argmin(np.where(np.isfinite(V[rows]), V[rows], np.inf), axis=0)
    rec_m = b.manifest.get("recognizer", {})
    if b.manifest.get("source") == "logs":
        contexts = list(rec_m.get("contexts", b.table.context_names))
        names = contexts
        best = np.array([best_in_v[list(b.table.context_names).index(c)] for c in contexts])
        drag = jnp.asarray(rec_m.get("drag", drag_coefficient(vehicle)))
        protos = np.asarray(rec_m["prototypes"], float)
        # At take-off the calmest context is the likeliest: start the recogniser there.
        calm = int(np.argmin(np.linalg.norm(protos, axis=1)))
        rec = RecognizerConfig(jnp.asarray(protos), drag, initial=calm)
    else:
        from cnmhe.world import CONTEXTS, context_by_name

        names = [c.name for c in CONTEXTS]
        rec = RecognizerConfig.nominal(CONTEXTS, vehicle)
        if rec_m.get("prototypes") is not None:
            rec = RecognizerConfig(jnp.asarray(rec_m["prototypes"]), rec.drag)
        fallback = int(np.argmin(np.nanmean(V[rows], axis=1)))
        best = np.full(len(CONTEXTS), fallback)
        for j, c in enumerate(b.table.context_names):
            best[context_by_name(c).index] = best_in_v[j]
    nets = [load_net(b.model_file(p))[0] for p in picks]
    est = BankEstimator.from_nets(nets, best, rec, mode="recognise",
                                  cfg=replay_config(exact, vehicle=vehicle),
                                  context_names=names, recognise_from=recognise_from)
    return f"bank-K{len(picks)}", est
