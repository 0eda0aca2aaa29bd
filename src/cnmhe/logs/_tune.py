"""`cnmhe tune --logs DIR`: one fixed theta (no network) fitted to the training logs.

The fit minimises the log loss, the force estimate d_f against the logs' reference force (the
pooled squared error over every training sample after the warm-up, which is the force loss of
`_train.py` summed over the logs), over the noise figures the hand-tuned theta is built from
(`default_theta`): the force random-walk density and prior, the velocity noise and the
forgetting factors. It is a coordinate search in log space (each figure x 1/16 .. x 16 in factors
of 2, three sweeps at most), every candidate one batched replay of the training logs with the
same compiled scan (theta is data), so it takes seconds to a minute instead of the network's
minutes. Validation logs are never used for the fit: they only score the result.

The result is a model file of kind "fixed" (`learning.ConstantNet`), so `cnmhe replay --model`
runs it as it runs a NeuroMHE, with the SHA-256 of the logs it was fitted on (in-sample flags).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.estimation import FixedWeightMHE, WeightMap, default_theta
from cnmhe.learning import ConstantNet, LossConfig, TrainConfig, build_net, model_meta, save_model
from cnmhe.logs._estimators import replay_config
from cnmhe.logs._logset import LogSet
from cnmhe.logs._replay import ESTIMATOR_RATE_HZ, replay_batch
from cnmhe.logs._replay_logs import pooled, squared_errors
from cnmhe.logs._train import log_digest

# The figures the search moves, with default_theta's reference values.
TUNED = {"rw_force": 0.02, "prior_force": 0.01, "sigma_v": 0.05, "gamma": 0.9}
FACTORS = (1 / 16, 1 / 8, 0.25, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0)
GAMMAS = (0.5, 0.7, 0.8, 0.9, 0.95, 1.0)


def theta_of(figures: dict, dt: float = 1.0 / ESTIMATOR_RATE_HZ) -> np.ndarray:
    """default_theta of the searched figures (reference-vehicle units; the MHE scales them)."""
    return default_theta(dt, sigma_v=figures["sigma_v"], rw_force=figures["rw_force"],
                         prior_force=figures["prior_force"], gamma_r=figures["gamma"],
                         gamma_q=figures["gamma"])


def fit_theta(ls: LogSet, contexts: Sequence[str] | None = None, *, warmup_s: float = 2.0,
              sweeps: int = 3, factors: Sequence[float] = FACTORS,
              gammas: Sequence[float] = GAMMAS,
              progress: Callable[[str], None] | None = None) -> dict:
    """Fit one theta on the training logs of `contexts` (default: every context), trying each
    figure times `factors` (the forgetting factor at `gammas`) for up to `sweeps` sweeps.

    Returns {"theta" (25,), "figures", "loss_n" (pooled RMSE, N, on the training logs), "start"
    (the hand-tuned theta's), "evaluations", "wall_s", "contexts", "vehicle" (mass, inertia:
    a start of `cnmhe train --init` must be of the same vehicle), "logs" (names and SHA-256)}.
    """
    contexts = list(contexts or ls.contexts)
    idx = [i for c in contexts for i in ls.train[c]]
    if not idx:
        raise ValueError(f"no training logs for {contexts}")
    preps = [ls.preps[i] for i in idx]
    items = [(p.meas, p.info) for p in preps]
    est0 = FixedWeightMHE(replay_config(vehicle=ls.vehicle))
    t0 = time.perf_counter()

    def loss(fig: dict) -> float:
        est = FixedWeightMHE(est0.cfg, jnp.asarray(theta_of(fig)))
        out = replay_batch(est, items)
        errs = [squared_errors(F, np.asarray(p.info.F_true_w), np.asarray(p.meas.valid),
                               np.asarray(p.info.t), warmup_s)
                for (F, _, _), p in zip(out, preps, strict=True)]
        r = pooled(errs)["rmse"]
        return np.inf if r is None else r

    best = dict(TUNED)
    best_loss = start = loss(best)
    n_eval = 1
    for sweep in range(sweeps):
        moved = False
        for key in TUNED:
            values = gammas if key == "gamma" else [TUNED[key] * f for f in factors]
            for v in values:
                if np.isclose(v, best[key]):
                    continue
                cand = {**best, key: v}
                n_eval += 1
                val = loss(cand)
                if val < best_loss * (1 - 1e-6):
                    best, best_loss, moved = cand, val, True
            if progress:
                progress(f"sweep {sweep + 1}: {key} = {best[key]:.4g}, pooled RMSE "
                         f"{best_loss:.4g} N")
        if not moved:
            break
    return {"theta": theta_of(best), "figures": best, "loss_n": float(best_loss),
            "start": float(start), "evaluations": n_eval, "wall_s": time.perf_counter() - t0,
            "contexts": contexts,
            "vehicle": {"mass": float(ls.vehicle.mass),
                        "inertia": np.asarray(ls.vehicle.inertia, float).tolist()},
            "logs": [{"name": ls.names[i], "frames": len(ls.preps[i]),
                      "sha256": log_digest(ls.preps[i])} for i in idx]}


def save_tuned(path: str | Path, fit: dict, horizon: int = 10) -> Path:
    """Write the fitted theta as a model file of kind "fixed" (replayable with --model)."""
    wm = WeightMap(horizon=horizon)
    dt = 1.0 / ESTIMATOR_RATE_HZ
    skeleton = build_net("fixed", jax.random.key(0), wm, dt)
    if not isinstance(skeleton, ConstantNet):
        raise TypeError(f"build_net('fixed') gave a {type(skeleton).__name__}")
    z = np.asarray(wm.raw(fit["theta"])) / np.asarray(skeleton.scale)
    net = ConstantNet(jnp.asarray(z), skeleton.scale)
    cfg = TrainConfig(net="fixed", horizon=horizon, max_episodes=1, loss=LossConfig(kind="force"))
    mhe = replay_config(exact=True)
    extra = {"vehicle": fit["vehicle"]} if "vehicle" in fit else {}
    meta = model_meta(cfg, mhe, "tuned", [], True, fit["wall_s"], {
        "context_index": -1, **extra,
        "training": {"source": "logs", "method": "coordinate search (cnmhe tune)",
                     "loss": "force", "figures": fit["figures"], "loss_n": fit["loss_n"],
                     "start_loss_n": fit["start"], "contexts": fit["contexts"],
                     "logs": fit["logs"]}})
    return save_model(path, net, meta)


def pooled_by_context(ls: LogSet, estimator, indices: Sequence[int] | None = None,
                      warmup_s: float = 2.0) -> dict[str, float | None]:
    """Replay `estimator` over logs (default: every validation log) and pool the force error
    per context after the warm-up: {context: RMSE (N) or None, "all": over every log}."""
    indices = ls.validation_indices() if indices is None else list(indices)
    out = replay_batch(estimator, [(ls.preps[i].meas, ls.preps[i].info) for i in indices])
    errs = {}
    for i, (F, _, _) in zip(indices, out, strict=True):
        p = ls.preps[i]
        errs[i] = squared_errors(F, np.asarray(p.info.F_true_w), np.asarray(p.meas.valid),
                                 np.asarray(p.info.t), warmup_s)
    row = {c: pooled([errs[i] for i in indices if ls.label(i) == c])["rmse"]
           for c in ls.contexts}
    row["all"] = pooled(list(errs.values()))["rmse"]
    return row
