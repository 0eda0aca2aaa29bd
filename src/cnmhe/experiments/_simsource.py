"""The simulator as a source of Algorithm 1 (`cnmhe.contextual.BankSource`).

Training a context flies its five straight training lines per episode with the learning
NeuroMHE (`SimTraining`); evaluating a model flies it (disturbance-aware, its NeuroMHE feeding
the controller) on every context's training line with `seeds` validation seeds, and V's cell is
the mean metric. Both run as jobs: module-level functions (`train_job`, `eval_job`) that the
local process pool and Ray can send to workers, the contexts split over `workers` jobs; every
job carries the lab (a picklable value), so workers fly the same lab as the caller. The
recogniser's prototypes are fitted on the own-context validation flights that evaluation flies
anyway.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from cnmhe.contextual import ContextSpace, RecognizerRecord, SourceKind
from cnmhe.experiments._contextual import evaluate_table, fitted_recognizer
from cnmhe.experiments._simtrain import train_contexts
from cnmhe.learning import TrainConfig, load_net, read_meta, save_trained
from cnmhe.runtime import ExecutorName, run_jobs
from cnmhe.world import CONTEXT_NAMES, Lab, default_lab

V_NOTES = ("training route per context (four headings through the jet, hovers in it), "
           "validation seeds, disturbance-aware control fed by each model")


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


def train_job(contexts: list[str], config: dict, models_dir: str, checkpoint_dir: str,
              lab: Lab | None = None) -> dict:
    """Worker: train `contexts` (batched) in `lab` (default the paper's), write
    models_dir/<context>.cnmhe (and a closed-loop network's fixed-theta start as
    models_dir/fixed/<context>.cnmhe); the curves (JSON)."""
    results = train_contexts(contexts, TrainConfig.from_dict(config),
                             checkpoint_dir=checkpoint_dir, resume=True, lab=lab)
    out = {}
    for name, r in results.items():
        save_trained(Path(models_dir) / f"{name}.cnmhe", r)
        if r.start is not None:  # the fixed theta a closed-loop network started from
            save_trained(Path(models_dir) / "fixed" / f"{name}.cnmhe", r.start)
        out[name] = {"curve": r.curve, "converged": r.converged, "wall_s": r.wall_s}
    return out


def eval_job(model_files: list[str], seeds: int, seed_base: int | None = None,
             contexts: list[str] | None = None, lab: Lab | None = None) -> dict:
    """Worker: rows of V (every metric) of these model files in `lab` (default the paper's)
    and their own-context wind estimates, as JSON types (they travel back from the worker)."""
    nets, names = [], []
    for f in model_files:
        net, meta = load_net(f)
        nets.append(net)
        names.append(meta["context"])
    _, ex = evaluate_table(nets, names, seeds=seeds, seed_base=seed_base, contexts=contexts,
                           lab=lab)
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


@dataclass(frozen=True)
class Evaluation:
    """Models flown on every context: `rows[metric]` (models, contexts) in the models' order,
    and the own-context flights' wind estimates (for the recogniser's prototypes)."""

    rows: dict[str, np.ndarray]
    winds: list[np.ndarray]
    labels: list[int]
    true_winds: list[np.ndarray]


def train_models(root: Path, contexts: list[str], config: dict, *,
                 executor: ExecutorName = "local", workers: int = 2,
                 lab: Lab | None = None) -> None:
    """Make sure root/models holds a valid model of every context; train the missing ones."""
    models = root / "models"
    models.mkdir(parents=True, exist_ok=True)
    missing = [c for c in contexts if not model_is_valid(models / f"{c}.cnmhe", config)]
    if not missing:
        return
    jobs = [{"contexts": part, "config": config, "models_dir": str(models),
             "checkpoint_dir": str(root / "checkpoints" / checkpoint_name(part)), "lab": lab}
            for part in _split(missing, workers)]
    run_jobs(train_job, jobs, executor=executor, max_workers=len(jobs))


def evaluate_models(root: Path, models: list[str], *, seeds: int = 2,
                    executor: ExecutorName = "local", workers: int = 2,
                    seed_base: int | None = None, contexts: list[str] | None = None,
                    lab: Lab | None = None) -> Evaluation:
    """V (every metric) of root/models/<model>.cnmhe on every context, in parallel jobs."""
    files = [str(root / "models" / f"{c}.cnmhe") for c in models]
    jobs = [{"model_files": part, "seeds": seeds, "seed_base": seed_base, "contexts": contexts,
             "lab": lab} for part in _split(files, workers)]
    results = run_jobs(eval_job, jobs, executor=executor, max_workers=len(jobs))
    by_model: dict[str, dict[str, np.ndarray]] = {}
    winds, labels, true_winds = [], [], []
    for r in results:
        for i, name in enumerate(r["names"]):
            by_model[name] = {k: np.asarray(v[i]) for k, v in r["arrays"].items()}
        winds += [np.asarray(w) for w in r["winds"]]
        labels += list(r["labels"])
        true_winds += [np.asarray(w) for w in r["true_winds"]]
    rows = {k: np.stack([by_model[c][k] for c in models]) for k in by_model[models[0]]}
    return Evaluation(rows, winds, labels, true_winds)


class SimSource:
    """Models trained and evaluated in the simulator.

    Args:
        contexts: the candidate contexts (default the paper's 13).
        train: the training configuration of every model.
        seeds: validation seeds per cell of V.
        metric: V's metric ("rmse_ape", "max_ape" or "force_rmse"); the others are kept too.
        executor, workers: where the training and evaluation jobs run.
        lab: the lab whose training lines train and evaluate the models (default the paper's;
            it travels with every job).
    """

    kind: SourceKind = "sim"

    def __init__(self, contexts: Sequence[str] | None = None, *, train: TrainConfig,
                 seeds: int = 2, metric: str = "rmse_ape", executor: ExecutorName = "local",
                 workers: int = 2, lab: Lab | None = None):
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        self.lab = lab or default_lab()
        names = [self.lab.context_by_name(c).name for c in (contexts or CONTEXT_NAMES)]
        self.space = ContextSpace.paper(contexts=[self.lab.context_by_name(c) for c in names])
        self.train_config = train
        self.metric = metric
        self.seeds = tuple(range(seeds))
        self.notes = V_NOTES
        self.executor: ExecutorName = executor
        self.workers = workers
        self._rows: dict[str, dict[str, np.ndarray]] = {}  # context -> metric -> row of V
        self._flights: dict[str, list] = {"winds": [], "labels": [], "true_winds": []}

    @property
    def training(self) -> dict[str, Any]:
        return self.train_config.as_dict()

    def train(self, root: Path, contexts: Sequence[str]) -> None:
        train_models(root, list(contexts), self.training, executor=self.executor,
                     workers=self.workers, lab=self.lab)

    def evaluate(self, root: Path, contexts: Sequence[str]) -> np.ndarray:
        ev = evaluate_models(root, list(contexts), seeds=len(self.seeds), executor=self.executor,
                             workers=self.workers, contexts=list(self.space.names),
                             lab=self.lab)
        for i, name in enumerate(contexts):
            self._rows[name] = {k: v[i] for k, v in ev.rows.items()}
        self._flights["winds"] += ev.winds
        self._flights["labels"] += ev.labels
        self._flights["true_winds"] += ev.true_winds
        return np.stack([self._rows[c][self.metric] for c in contexts])

    def recognizer(self) -> RecognizerRecord:
        rec = fitted_recognizer(self._flights, self.lab)
        return RecognizerRecord.of(rec.prototypes, CONTEXT_NAMES)

    def extras(self) -> dict[str, Any]:
        """Every metric's row of V by model: {"metrics": {metric: {context: row}}}."""
        metrics = sorted({k for row in self._rows.values() for k in row})
        return {"metrics": {m: {c: self._rows[c][m].tolist() for c in self._rows}
                            for m in metrics}}
