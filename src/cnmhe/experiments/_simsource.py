"""The simulator as a source of Algorithm 1 (`cnmhe.contextual.BankSource`).

Training a context flies its five straight training lines per episode with the learning
NeuroMHE; evaluating a model flies it (disturbance-aware, its NeuroMHE feeding the controller) on
every context's training line with `seeds` validation seeds, and V's cell is the mean metric.
Jobs fan out over the executor (`_pipeline.py`). The recogniser's prototypes are fitted on the
own-context validation flights that evaluation flies anyway.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from cnmhe.contextual import ContextSpace, RecognizerRecord
from cnmhe.experiments._contextual import fitted_recognizer
from cnmhe.experiments._pipeline import evaluate_models, train_models
from cnmhe.learning import TrainConfig
from cnmhe.runtime import ExecutorName
from cnmhe.world import CONTEXT_NAMES, context_by_name

V_NOTES = ("straight training line per context, validation seeds, disturbance-aware control fed "
           "by each model")


class SimSource:
    """Models trained and evaluated in the simulator.

    Args:
        contexts: the candidate contexts (default the paper's 13).
        train: the training configuration of every model.
        seeds: validation seeds per cell of V.
        metric: V's metric ("rmse_ape", "max_ape" or "force_rmse"); the others are kept too.
        executor, workers: where the training and evaluation jobs run.
    """

    kind = "sim"

    def __init__(self, contexts: Sequence[str] | None = None, *, train: TrainConfig,
                 seeds: int = 2, metric: str = "rmse_ape", executor: ExecutorName = "local",
                 workers: int = 2):
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        names = [context_by_name(c).name for c in (contexts or CONTEXT_NAMES)]
        self.space = ContextSpace.paper(contexts=[context_by_name(c) for c in names])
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
                     workers=self.workers)

    def evaluate(self, root: Path, contexts: Sequence[str]) -> np.ndarray:
        ev = evaluate_models(root, list(contexts), seeds=len(self.seeds), executor=self.executor,
                             workers=self.workers, contexts=list(self.space.names))
        for i, name in enumerate(contexts):
            self._rows[name] = {k: np.asarray(v[i]) for k, v in ev["arrays"].items()}
        for key in self._flights:
            self._flights[key] += list(ev[key])
        return np.stack([self._rows[c][self.metric] for c in contexts])

    def recognizer(self) -> RecognizerRecord:
        rec = fitted_recognizer(self._flights)
        return RecognizerRecord.of(rec.prototypes, CONTEXT_NAMES)

    def extras(self) -> dict[str, Any]:
        """Every metric's row of V by model: {"metrics": {metric: {context: row}}}."""
        metrics = sorted({k for row in self._rows.values() for k in row})
        return {"metrics": {m: {c: self._rows[c][m].tolist() for c in self._rows}
                            for m in metrics}}
