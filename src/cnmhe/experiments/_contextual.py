"""The contextual pipeline: evaluate trained models on every context (the table V), fit the
recogniser, choose K contexts (GP, random, k-median), and build the deployed estimators of the
paper's methods (OneContext, K-Context, FullContext)."""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import numpy as np

from cnmhe.contextual import (
    BankEstimator,
    PerformanceTable,
    RecognizerConfig,
    fit_prototypes,
    wind_estimate,
)
from cnmhe.dynamics import crazyflie21
from cnmhe.experiments._labloop import lab_loop
from cnmhe.experiments._methods import Method
from cnmhe.experiments._metrics import flight_metrics
from cnmhe.experiments._seeds import VAL_SEED_BASE, flight_seed, val_seed
from cnmhe.sim import (
    ROUTE_FRAMES,
    route_scenario,
    sim_keys,
    simulate,
    stack_estimators,
    stack_scenarios,
)
from cnmhe.world import CONTEXT_NAMES, Lab, context_by_name, default_lab

METRICS = ("rmse_ape", "max_ape", "force_rmse")


def single_estimator(net, rec: RecognizerConfig | None = None, lab: Lab | None = None
                     ) -> BankEstimator:
    """One model for every context; `rec` default the nominal recogniser of `lab` (default
    the paper's lab)."""
    rec = rec or _rec_cfg(lab)
    return BankEstimator.from_nets([net], np.zeros(len(CONTEXT_NAMES), np.int32), rec,
                                   mode="single")


def evaluate_table(nets: list, model_names: list[str], *, contexts=None, seeds: int = 2,
                   metric: str = "rmse_ape", batch_models: int = 13, seed_base: int | None = None,
                   progress: Callable[[int, int], None] | None = None,
                   lab: Lab | None = None) -> tuple[PerformanceTable | None, dict]:
    """V: every model flown (disturbance-aware, its NeuroMHE feeding the controller) on every
    context's training route of `lab` (default the paper's lab), `seeds` validation seeds
    each; the cell is the mean metric.

    Returns:
        (table, extras): extras has per-flight wind estimates for fitting the recogniser and
        "tables": metric -> PerformanceTable for rmse_ape, max_ape and force_rmse. The table
        is None when a model is not named after a context (baselines: extras["arrays"] only).
        `seed_base` replaces the validation seeds (e.g. EVAL_SEED_BASE for held-out tests).
    """
    lab = lab or default_lab()
    contexts = list(contexts or CONTEXT_NAMES)
    ctxs = [lab.context_by_name(c) for c in contexts]
    loop = lab_loop(lab, disturbance_aware=True)
    # V's flights are the training route's (four headings through the jet, a hover in it),
    # the flights the models learned on, with the validation seeds.
    base_sc = {c.name: route_scenario(c.name, n_frames=ROUTE_FRAMES, lab=lab) for c in ctxs}
    rec_cfg = _rec_cfg(lab)
    V = np.full((len(nets), len(ctxs)), np.nan)
    winds, labels, true_winds = [], [], []
    # Models of one architecture share a compiled batch; other architectures get their own.
    groups: dict = {}
    for i, n in enumerate(nets):
        groups.setdefault(jax.tree.structure(n), []).append(i)
    per_batch = batch_models * len(ctxs) * seeds
    batches = []
    for members in groups.values():
        jobs = [(i, j, s) for i in members for j in range(len(ctxs)) for s in range(seeds)]
        batches += [(jobs[a:a + per_batch], len(jobs)) for a in range(0, len(jobs), per_batch)]
    total = sum(len(b) for b, _ in batches)
    done = 0
    vals: dict = {}
    for part, n_group in batches:
        pad = per_batch - len(part) if n_group > per_batch else 0
        full = part + part[:1] * pad
        est = stack_estimators([single_estimator(nets[i], rec_cfg) for i, _, _ in full])
        sc = stack_scenarios([base_sc[ctxs[j].name] for _, j, _ in full])
        seed_of = ((lambda c, k: flight_seed(seed_base, c, k)) if seed_base is not None
                   else val_seed)
        keys = sim_keys([seed_of(ctxs[j].index, s) for _, j, s in full])
        rec = simulate(loop, est, sc, keys, batched=True, per_flight_estimator=True,
                       chunk_frames=300)
        for b, (i, j, _s) in enumerate(part):
            r = type(rec)(*(x[b] for x in rec))
            m = flight_metrics(r, has_estimate=True)
            for key in METRICS:
                value = m[key] if m[key] is not None else np.inf  # crashed: worst
                vals.setdefault((key, i, j), []).append(value)
            if model_names[i] == ctxs[j].name:  # own context: data for the recogniser
                winds.append(np.asarray(wind_estimate(rec_cfg, r.v_w, r.F_est_w)))
                labels.append(ctxs[j].index)
                true_winds.append(np.asarray(r.wind_w))
        done += len(part)
        if progress is not None:
            progress(done, total)
    tables, arrays = {}, {}
    context_set = set(CONTEXT_NAMES)
    for key in METRICS:
        V = np.full((len(nets), len(ctxs)), np.nan)
        for i in range(len(nets)):
            for j in range(len(ctxs)):
                V[i, j] = float(np.mean(vals[(key, i, j)]))
        arrays[key] = V
        if not set(model_names) <= context_set:
            continue  # baselines (untrained, hand-tuned) have no context: arrays only
        tables[key] = PerformanceTable(
            V, tuple(model_names), tuple(contexts), metric=key,
            seeds=tuple(range(seeds)), command="evaluate_table",
            notes=f"training route per context, seeds {seed_base or VAL_SEED_BASE} + 100 c + k "
                  "(k < seeds), disturbance-aware control fed by each model's NeuroMHE")
    return tables.get(metric), {"winds": winds, "labels": labels, "true_winds": true_winds,
                                "tables": tables, "arrays": arrays}


def _rec_cfg(lab: Lab | None = None) -> RecognizerConfig:
    """The nominal recogniser: prototypes from `lab`'s contexts (default the paper's lab)."""
    return RecognizerConfig.nominal((lab or default_lab()).contexts, crazyflie21())


def fitted_recognizer(extras: dict, lab: Lab | None = None) -> RecognizerConfig:
    """Prototypes fitted on the own-context validation flights (`lab`'s nominal ones where
    none)."""
    nominal = _rec_cfg(lab)
    protos = fit_prototypes(extras["winds"], extras["labels"], len(CONTEXT_NAMES),
                            true_wind=extras["true_winds"],
                            fallback=np.asarray(nominal.prototypes))
    return eqx.tree_at(lambda r: r.prototypes, nominal, jax.numpy.asarray(protos))


def bank_method(name: str, nets_by_context: dict, V: PerformanceTable, picks: list[str], *,
                mode: str, rec: RecognizerConfig, env=None) -> Method:
    """A Method flying a bank of the picked contexts' models.

    best_model[c] = the picked model with the lowest V on context c (the paper's Weight Usage);
    in oracle mode with every context trained, that is the model of c itself.
    """
    rows = [list(V.model_names).index(p) for p in picks]
    sub = np.asarray(V.values)[rows]
    best = np.argmin(np.where(np.isfinite(sub), sub, np.inf), axis=0)
    if mode == "oracle" and set(picks) == set(V.context_names):
        best = np.array([picks.index(c) for c in V.context_names])
    if mode == "single":
        best = np.zeros_like(best)
    # Stack every model the bank has (in V's order) whatever the picks, so that all bank
    # methods share one compiled loop; best_model only points at the picked ones.
    names = list(V.model_names)
    best = np.array([names.index(picks[b]) for b in best], np.int32)
    # Recogniser and oracle name contexts by their global index: spread V's columns over all
    # contexts; a context V does not cover gets the picked model that is best on average.
    fallback = names.index(picks[int(np.argmin(np.nanmean(sub, axis=1)))])
    best13 = np.full(len(CONTEXT_NAMES), fallback, np.int32)
    for j, c in enumerate(V.context_names):
        best13[context_by_name(c).index] = best[j]
    best = best13
    kw = {}
    if env is not None:
        kw = {"quadrants": env.quadrant_contexts, "bounds": (env.bounds_lo, env.bounds_hi)}
    est = BankEstimator.from_nets([nets_by_context[n] for n in names], best, rec, mode=mode,
                                  **kw)
    return Method(name, est, disturbance_aware=True, has_estimate=True)
