"""Bank building on one machine or a cluster: train the models of some contexts (split into
parallel jobs), evaluate them on every context (the table V), fit the recogniser, and choose
K-context banks (GP, random, k-median). Jobs are module-level functions, so the local process
pool and Ray can run them."""

from __future__ import annotations

import hashlib
import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from cnmhe.learning._artifact import read_meta
from cnmhe.runtime._executor import run_jobs
from cnmhe.world import CONTEXT_NAMES


def _split(items: list, parts: int) -> list[list]:
    parts = max(1, min(parts, len(items)))
    return [items[i::parts] for i in range(parts)]


def checkpoint_name(contexts: list[str]) -> str:
    """The checkpoint folder of a training job, named by the contexts it trains (not by the
    job's index), so that a later job for other contexts never finds this one's checkpoint."""
    names = sorted(contexts)
    if len(names) == 1:
        return names[0]
    digest = hashlib.sha1("+".join(names).encode()).hexdigest()[:10]
    return f"{len(names)}ctx-{digest}"


def train_job(contexts: list[str], config: dict, models_dir: str, checkpoint_dir: str) -> dict:
    """Train `contexts` (batched) and write models_dir/<context>.cnmhe; returns the curves."""
    from cnmhe.experiments._simtrain import train_contexts
    from cnmhe.learning import LossConfig, TrainConfig, save_trained

    cfg = dict(config)
    cfg["loss"] = LossConfig(**cfg["loss"])
    results = train_contexts(contexts, TrainConfig(**cfg), checkpoint_dir=checkpoint_dir,
                             resume=True)
    out = {}
    for name, r in results.items():
        save_trained(Path(models_dir) / f"{name}.cnmhe", r)
        out[name] = {"curve": r.curve, "converged": r.converged, "wall_s": r.wall_s}
    return out


def eval_job(model_files: list[str], seeds: int, seed_base: int | None = None,
             contexts: list[str] | None = None) -> dict:
    """Rows of V (all metrics) for these model files, and own-context wind estimates."""
    from cnmhe.experiments._contextual import evaluate_table
    from cnmhe.learning import load_net

    nets, names = [], []
    for f in model_files:
        net, meta = load_net(f)
        nets.append(net)
        names.append(meta["context"])
    _, ex = evaluate_table(nets, names, seeds=seeds, seed_base=seed_base, contexts=contexts)
    return {"names": names, "arrays": {k: v.tolist() for k, v in ex["arrays"].items()},
            "winds": [w.tolist() for w in ex["winds"]], "labels": ex["labels"],
            "true_winds": [w.tolist() for w in ex["true_winds"]]}


def model_is_valid(path: Path, config: dict) -> bool:
    """A model file that loads, passes its checks and was trained with this configuration."""
    if not path.is_file():
        return False
    try:
        meta, _ = read_meta(path)
    except ValueError:
        return False
    return json.loads(json.dumps(meta["training"]["config"])) == json.loads(json.dumps(config))


def train_models(root: Path, contexts: list[str], config: dict, *, executor: str = "local",
                 workers: int = 2, progress: Callable | None = None) -> dict:
    """Make sure root/models holds a valid model of every context; train the missing ones."""
    models = root / "models"
    models.mkdir(parents=True, exist_ok=True)
    missing = [c for c in contexts if not model_is_valid(models / f"{c}.cnmhe", config)]
    if not missing:
        return {}
    jobs = [{"contexts": part, "config": config, "models_dir": str(models),
             "checkpoint_dir": str(root / "checkpoints" / checkpoint_name(part))}
            for part in _split(missing, workers)]
    results = run_jobs(train_job, jobs, executor=executor, max_workers=len(jobs),
                       progress=progress)
    merged = {}
    for r in results:
        merged.update(r)
    return merged


def evaluate_models(root: Path, models: list[str], *, seeds: int = 2, executor: str = "local",
                    workers: int = 2, seed_base: int | None = None,
                    progress: Callable | None = None, contexts: list[str] | None = None) -> dict:
    """V (every metric) of root/models/<model>.cnmhe on every context, in parallel jobs."""
    files = [str(root / "models" / f"{c}.cnmhe") for c in models]
    jobs = [{"model_files": part, "seeds": seeds, "seed_base": seed_base, "contexts": contexts}
            for part in _split(files, workers)]
    results = run_jobs(eval_job, jobs, executor=executor, max_workers=len(jobs),
                       progress=progress)
    rows = {}
    extras = {"winds": [], "labels": [], "true_winds": []}
    for r in results:
        for i, name in enumerate(r["names"]):
            rows[name] = {k: np.asarray(v[i]) for k, v in r["arrays"].items()}
        for k in extras:
            extras[k] += [np.asarray(x) for x in r[k]] if k != "labels" else r[k]
    arrays = {k: np.stack([rows[c][k] for c in models]) for k in rows[models[0]]}
    return {"arrays": arrays, **extras}


__all__ = ["CONTEXT_NAMES", "evaluate_models", "train_models"]
