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
from dataclasses import dataclass
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from cnmhe.contextual import (
    BankEstimator,
    BankResult,
    ContextSpace,
    PerformanceTable,
    RecognizerConfig,
    RecognizerRecord,
    SelectionConfig,
    SelectionTrace,
    SourceKind,
    build_bank,
    drag_coefficient,
    fit_prototypes,
    load_bank,
    wind_from_force,
)
from cnmhe.dynamics import VEHICLES
from cnmhe.io import atomic_write_text
from cnmhe.learning import TrainConfig, TrainResult, load_net, save_trained
from cnmhe.logs._estimators import baseline_estimators, model_estimator, replay_config
from cnmhe.logs._logset import LogSet, log_context_space, rmse_by_context
from cnmhe.logs._replay import ESTIMATOR_RATE_HZ
from cnmhe.logs._start import tuned_start
from cnmhe.logs._train import (
    DEFAULT_LOG_BATCH,
    log_train_config,
    train_from_logs,
    training_flights,
)
from cnmhe.report import plot_training_curve

Progress = Callable[[str, int, int], None]


def _train(ls: LogSet, context: str, cfg: TrainConfig, progress: Progress | None,
           init: str | Path | None = None, batch: int | None = DEFAULT_LOG_BATCH) -> TrainResult:
    idx = ls.train[context]
    flights = training_flights([ls.preps[i] for i in idx], [ls.names[i] for i in idx])
    return train_from_logs(flights, context, cfg, vehicle=ls.vehicle, progress=progress,
                           init=init, batch=batch)


def _save_model(root: Path, context: str, result: TrainResult, ls: LogSet) -> Path:
    result.meta["training"]["split"] = ls.split_dict()[context]
    path = save_trained(root / "models" / f"{context}.cnmhe", result)
    plot_training_curve(result.curve, root / "models" / f"{context}.curve.png", title=context)
    return path


def train_on_logs(ls: LogSet, context: str, out: str | Path, cfg: TrainConfig, *,
                  progress: Progress | None = None, init: str | Path | None = None,
                  batch: int | None = DEFAULT_LOG_BATCH) -> dict:
    """Train `context`'s model from its logs; write OUT/models/<context>.cnmhe, its curve and
    OUT/models/<context>.logs.json (force RMSE per context on the validation logs: the
    disturbance EKF, the hand-tuned MHE and the trained NeuroMHE). `init`: a fixed model file
    (`cnmhe tune`) to start at instead of the hand-tuned theta; `batch`: logs flown side by
    side (default None: all; 1: one after another; `train_from_logs`)."""
    if context not in ls.contexts:
        raise ValueError(f"--context {context!r}: no log has this label; the logs hold "
                         f"{ls.contexts}")
    cfg = log_train_config(cfg)
    out = Path(out)
    if init is not None:  # refused before any training: the file, its kind, its vehicle
        tuned_start(init, ls.vehicle, cfg.horizon, 1.0 / ESTIMATOR_RATE_HZ)
    result = _train(ls, context, cfg, progress, init, batch)
    path = _save_model(out, context, result, ls)
    name, trained = model_estimator(path, ls.vehicle)
    ests = {**baseline_estimators(ls.vehicle), name: trained}
    rows, per_log = {}, {}
    for n, est in ests.items():
        rows[n], per_log[n] = rmse_by_context(ls, est)
    summary = {"context": context, "model": str(path), "converged": result.converged,
               "episodes": len(result.curve), "wall_s": result.wall_s,
               "start": result.meta["training"].get("start"),
               "contexts": ls.contexts, "split": ls.split_dict(),
               "force_rmse_by_context": {n: _listed(r) for n, r in rows.items()},
               "force_rmse_by_log": per_log, "estimators": list(ests)}
    atomic_write_text(out / "models" / f"{context}.logs.json", json.dumps(summary, indent=1))
    return summary


def _listed(row) -> list:
    return [None if not np.isfinite(v) else float(v) for v in np.asarray(row, float)]


def fit_drag(ls: LogSet) -> np.ndarray:
    """(3,) c, N/(m/s), in F = -c (v - wind) fitted on the training logs: per axis, the slope
    of the reference force against the velocity within each flight (both taken about the
    flight's mean, which absorbs its mean wind), pooled over flights; NaN on an axis where the
    velocity hardly varies or the slope is not a drag (c <= 0)."""
    num, den = np.zeros(3), np.zeros(3)
    for i in (i for c in ls.contexts for i in ls.train[c]):
        p = ls.preps[i]
        F, v = np.asarray(p.info.F_true_w), np.asarray(p.meas.v_w)
        ok = np.asarray(p.meas.valid) & np.all(np.isfinite(F), -1) & np.all(np.isfinite(v), -1)
        if ok.sum() < 10:
            continue
        dF, dv = F[ok] - F[ok].mean(0), v[ok] - v[ok].mean(0)
        num += -np.sum(dF * dv, 0)
        den += np.sum(dv * dv, 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        c = num / den
    return np.where((den > 1e-6) & (c > 0), c, np.nan)


def recogniser_drag(ls: LogSet) -> tuple[np.ndarray, str]:
    """(c (3,), source) of the recogniser: the vehicle's (`drag_coefficient`) when the logs
    name a parameter set or give `rotor_drag` ("vehicle"), else fitted on the training logs
    (`fit_drag`, "fitted"; an axis the fit cannot tell keeps the generic vehicle's guess,
    "fitted (x, y; z from the vehicle)")."""
    meta = ls.preps[0].log.meta
    own = drag_coefficient(ls.vehicle)
    if meta.vehicle in VEHICLES or meta.rotor_drag is not None:
        return own, "vehicle"
    fit = fit_drag(ls)
    good = np.isfinite(fit)
    if not good.any():
        return own, "vehicle (the fit on the training logs failed)"
    source = "fitted" if good.all() else (
        f"fitted ({', '.join('xyz'[j] for j in range(3) if good[j])}; "
        f"{', '.join('xyz'[j] for j in range(3) if not good[j])} from the vehicle)")
    return np.where(good, fit, own), source


def log_prototypes(ls: LogSet, c: np.ndarray | None = None) -> np.ndarray:
    """(n_contexts, 3) the recogniser's wind prototypes from the training logs: the mean of
    v + F_ref / c over frames where that wind is at least half its peak (the calm ends of a
    flight left out), c the drag coefficient (default `recogniser_drag(ls)`)."""
    c = recogniser_drag(ls)[0] if c is None else np.asarray(c, float)
    winds, labels = [], []
    for j, ctx in enumerate(ls.contexts):
        for i in ls.train[ctx]:
            prep = ls.preps[i]
            w = np.array(wind_from_force(c, np.asarray(prep.meas.v_w),
                                           np.asarray(prep.info.F_true_w)))
            w[~np.asarray(prep.meas.valid)] = np.nan
            winds.append(w)
            labels.append(j)
    proxy = [np.where(np.isfinite(w), w, 0.0) for w in winds]
    return fit_prototypes(winds, labels, len(ls.contexts), true_wind=proxy)


class LogSource:
    """A folder of flight logs as a source of Algorithm 1 (`cnmhe.contextual.BankSource`).

    Training a context fits its model on that context's training logs (the force loss against
    the logs' reference force); evaluating a model replays it on every context's validation logs,
    and V's cell is the mean force RMSE (N). The recogniser's prototypes come from the training
    logs (`log_prototypes`), with the vehicle's drag coefficient or one fitted on the training
  logs (`recogniser_drag`; the manifest's recognizer.drag_source says which).
    """

    kind: SourceKind = "logs"
    metric = "force_rmse_n"
    seeds = ()
    notes = "force RMSE on the validation logs (replay)"

    def __init__(self, ls: LogSet, cfg: TrainConfig, *, progress: Progress | None = None,
                 say: Callable[[str], None] | None = None):
        self.logset = ls
        self.cfg = log_train_config(cfg)
        self.space = log_context_space(ls)
        self.progress = progress
        self.say = say or (lambda m: None)
        self.baselines = {n: rmse_by_context(ls, e)[0]
                          for n, e in baseline_estimators(ls.vehicle).items()}
        blind = [c for c, v in zip(self.space.names, self.baselines["mhe"], strict=True)
                 if not np.isfinite(v)]
        if blind:
            raise ValueError(f"contexts {blind}: no validation log has a reference force, so V "
                             "cannot be evaluated there. Fix: add F_res_x..F_res_z or "
                             "acc_x..acc_z to their logs, or leave them out with --contexts")

    @property
    def training(self) -> dict:
        return self.cfg.as_dict()

    def train(self, root: Path, contexts) -> None:
        for ctx in contexts:
            self.say(f"training {ctx} from {len(self.logset.train[ctx])} log(s)")
            result = _train(self.logset, ctx, self.cfg, self.progress)
            _save_model(root, ctx, result, self.logset)

    def evaluate(self, root: Path, contexts) -> np.ndarray:
        return np.stack([rmse_by_context(self.logset, model_estimator(
            root / "models" / f"{c}.cnmhe", self.logset.vehicle)[1])[0] for c in contexts])

    def recognizer(self) -> RecognizerRecord:
        c, source = recogniser_drag(self.logset)
        return RecognizerRecord.of(log_prototypes(self.logset, c), self.space.names, c, source)

    def extras(self) -> dict:
        return {"baselines": {n: _listed(r) for n, r in self.baselines.items()},
                "split": self.logset.split_dict()}


@dataclass(frozen=True)
class LogBankResult:
    """`select_from_logs`'s result: the bank, and the baselines' rows of V beside it."""

    bank: BankResult
    baselines: dict[str, np.ndarray]
    space: ContextSpace
    split: dict

    @property
    def picks(self) -> list[str]:
        return list(self.bank.models)

    @property
    def table(self) -> PerformanceTable:
        return self.bank.table

    @property
    def trace(self) -> SelectionTrace:
        assert self.bank.trace is not None  # a sequential bank always has one
        return self.bank.trace


def select_from_logs(ls: LogSet, budget: int, out: str | Path, cfg: TrainConfig, *,
                     selection: SelectionConfig | None = None, command: str = "",
                     progress: Progress | None = None,
                     say: Callable[[str], None] | None = None) -> LogBankResult:
    """Algorithm 1 on logs (`build_bank` with a `LogSource`): pick `budget` contexts by the
    selector, train each from its logs, fill its row of V by replay; write the bank into `out`.
    """
    n = log_context_space(ls).n
    if not 1 <= budget <= n:  # before the source replays every validation log
        raise ValueError(f"--budget {budget} must lie in 1..{n} (the contexts in the logs: "
                         f"{ls.contexts})")
    source = LogSource(ls, cfg, progress=progress, say=say)
    bank = build_bank(source, out, budget, selection=selection, command=command)
    return LogBankResult(bank, source.baselines, source.space, ls.split_dict())


def bank_estimator_from_folder(root: str | Path, vehicle, *, budget: int | None = None,
                               recognise_from: str = "window", exact: bool = False):
    """(name, BankEstimator) of a bank folder for replay: the GP picks (the first `budget`, or
    the manifest's budget), each context's model = the pick with the lowest V on it, the context
    recognised online from the manifest's prototypes, reading `recognise_from`'s force (see
    `cnmhe.contextual.RecognizerConfig`); the MHE in the setting of `replay_config(exact)`.

    One rule for banks of every source: the recogniser knows the contexts its prototypes name
    (a log bank: the logs' labels; a simulator bank: the 13 training contexts); a context that V
    has no column for is served by the pick best on average. The recogniser starts in the
    calmest context, the likeliest at take-off.
    """
    root = Path(root)
    b = load_bank(root)
    if b.table is None:
        raise ValueError(f"bank {root} has no performance table V; rebuild it with `cnmhe select`")
    m = b.manifest
    sel = m.picks("gp", budget) if "gp" in m.selection else list(b.table.model_names)
    picks = [p for p in sel if p in b.contexts]
    if not picks:
        raise ValueError(f"bank {root}: none of the selected contexts {sel} has a model file")
    V = np.asarray(b.table.values)
    rows = [list(b.table.model_names).index(p) for p in picks]
    best_in_v = np.argmin(np.where(np.isfinite(V[rows]), V[rows], np.inf), axis=0)
    fallback = int(np.argmin(np.nanmean(V[rows], axis=1)))
    if m.recognizer is None:
        raise ValueError(f"bank {root}: the manifest has no recogniser prototypes; rebuild it "
                         "with `cnmhe select`")
    names = list(m.recognizer.contexts)
    columns = list(b.table.context_names)
    best = np.array([best_in_v[columns.index(c)] if c in columns else fallback for c in names])
    drag = (drag_coefficient(vehicle) if m.recognizer.drag is None
            else np.asarray(m.recognizer.drag))
    protos = m.recognizer.array
    calm = int(np.argmin(np.linalg.norm(protos, axis=1)))
    rec = RecognizerConfig(jnp.asarray(protos), jnp.asarray(drag), initial=calm)
    nets = [load_net(b.model_file(p))[0] for p in picks]
    est = BankEstimator.from_nets(nets, best, rec, mode="recognise",
                                  cfg=replay_config(exact, vehicle=vehicle),
                                  context_names=names, recognise_from=recognise_from)
    return f"bank-K{len(picks)}", est
