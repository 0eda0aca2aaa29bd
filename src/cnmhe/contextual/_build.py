"""Algorithm 1 once, for every world: a bank built from a `BankSource`.

A source is whatever can train a context's model and evaluate a model on every context: the
simulator (`cnmhe.experiments.SimSource`), a folder of flight logs (`cnmhe.logs.LogSource`), and
later a real vehicle. `build_bank` does the rest the same way for all of them:
- sequential (the paper's Algorithm 1): the selector picks a context, the source trains it and
  returns its row of V, K times (`select_contexts`);
- full: the source trains and evaluates every context; the GP, random and k-median banks are then
  chosen from the full table (the same picks as the sequential run, since training a context
  does not depend on when it is trained).
Then the recogniser's prototypes come from the source, and the bank folder is written: models/,
V.json / V.csv / V.png and a typed manifest (`BankManifest`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from cnmhe.contextual._bank import BankManifest, RecognizerRecord, SourceKind, write_manifest
from cnmhe.contextual._baselines import kmedian_greedy, random_order
from cnmhe.contextual._selection import SelectionConfig, SelectionTrace, select_contexts
from cnmhe.contextual._space import ContextSpace
from cnmhe.contextual._table import PerformanceTable, plot_table

Rule = Literal["gp", "random", "kmedian"]
RULES: tuple[str, ...] = ("gp", "random", "kmedian")


class BankSource(Protocol):
    """A world that trains and evaluates models for Algorithm 1.

    Attributes:
        kind: recorded in the manifest ("sim", "logs").
        space: the candidate contexts (their names are the model names).
        metric: the name of V's metric (e.g. "rmse_ape", "force_rmse_n").
        seeds: the evaluation seeds behind each cell of V (empty for logs).
        notes: one line on how V was measured.
        training: the training configuration, as recorded in the manifest.
    """

    @property
    def kind(self) -> SourceKind: ...
    space: ContextSpace
    metric: str
    seeds: tuple[int, ...]
    notes: str

    @property
    def training(self) -> dict[str, Any]: ...

    def train(self, root: Path, contexts: Sequence[str]) -> None:
        """Make sure root/models/<context>.cnmhe holds a valid model of each context."""
        ...

    def evaluate(self, root: Path, contexts: Sequence[str]) -> np.ndarray:
        """(len(contexts), space.n) the rows of V of these contexts' models, in space order."""
        ...

    def recognizer(self) -> RecognizerRecord:
        """The recogniser's wind prototypes (after `evaluate` has run where it needs data)."""
        ...

    def extras(self) -> dict[str, Any]:
        """Manifest keys only this source writes (JSON values)."""
        ...


@dataclass(frozen=True)
class BankResult:
    """What `build_bank` wrote: the folder, the models in selection order, V, the sequential
    trace (None for a full bank) and the manifest."""

    root: Path
    models: tuple[str, ...]
    table: PerformanceTable
    trace: SelectionTrace | None
    manifest: BankManifest

    def picks(self, budget: int | None = None) -> list[str]:
        return self.manifest.picks("gp", budget)


def trace_record(trace: SelectionTrace, space: ContextSpace) -> dict[str, Any]:
    """A selection trace as the manifest records it (JSON types; NaN, e.g. the acquisition at
    the first pick and at trained contexts, becomes null)."""
    record: dict[str, Any] = {"order": [int(i) for i in trace.order],
                              "names": [space.names[i] for i in trace.order]}
    for key in ("acquisition", "mu", "sigma"):
        values = np.asarray(getattr(trace, key), float)
        record[key] = [[None if not np.isfinite(v) else float(v) for v in row] for row in values]
    return record


def choose_contexts(rule: str, V: PerformanceTable, budget: int, *, space: ContextSpace,
                    seed: int = 0, config: SelectionConfig | None = None
                    ) -> tuple[list[int], SelectionTrace | None]:
    """K context indices from a full table V by "gp" (Algorithm 1 on V's rows), "random" or
    "kmedian" (V's rows in space order)."""
    if rule == "gp":
        full = np.asarray(V.values)
        trace = select_contexts(space, budget, lambda i: full[i], config or SelectionConfig())
        return list(trace.order), trace
    if rule == "random":
        return [int(i) for i in random_order(space.n, seed)[:budget]], None
    if rule == "kmedian":
        return [int(i) for i in kmedian_greedy(np.asarray(space.embedding), budget)], None
    raise ValueError(f"unknown selection rule {rule!r}; allowed: {', '.join(RULES)}")


def build_bank(source: BankSource, root: str | Path, budget: int, *,
               selection: SelectionConfig | None = None, full: bool = False,
               random_seed: int = 0, command: str = "",
               say: Callable[[str], None] | None = None) -> BankResult:
    """Algorithm 1 with `source`; write the bank into `root` (see the module docstring).

    Args:
        source: the world that trains and evaluates models.
        root: the bank folder (models go to root/models).
        budget: K, 1 <= K <= the number of contexts.
        selection: the selector (default the paper's rule, SelectionConfig()).
        full: train every context and choose the K-context banks from the full table.
        random_seed: seed of the random bank (full only).
        command: the command line, recorded in V and the manifest.
        say: called with a line of progress before each long step.
    """
    root = Path(root)
    space = source.space
    names = list(space.names)
    selection = selection or SelectionConfig()
    say = say or (lambda msg: None)
    if not 1 <= budget <= space.n:
        raise ValueError(f"--budget {budget} must lie in 1..{space.n} (the number of contexts: "
                         f"{', '.join(names)})")
    records: dict[str, dict[str, Any]] = {}
    trace = None
    if full:
        say(f"training {len(names)} contexts")
        source.train(root, names)
        say("evaluating every model on every context (V)")
        V = _performance_table(source, names, source.evaluate(root, names), command)
        _, gp_trace = choose_contexts("gp", V, budget, space=space, config=selection)
        assert gp_trace is not None
        records["gp"] = trace_record(gp_trace, space)
        for rule in ("random", "kmedian"):
            order, _ = choose_contexts(rule, V, budget, space=space, seed=random_seed)
            records[rule] = {"order": order, "names": [names[i] for i in order]}
        models = names
    else:
        trained: list[str] = []

        def train_and_evaluate(i: int) -> np.ndarray:
            say(f"step {len(trained) + 1}/{budget}: training {names[i]}")
            source.train(root, [names[i]])
            trained.append(names[i])
            return source.evaluate(root, [names[i]])[0]

        trace = select_contexts(space, budget, train_and_evaluate, selection)
        records["gp"] = trace_record(trace, space)
        models = list(trace.names)
        V = _performance_table(source, models, trace.rows, command)
    manifest = BankManifest(
        source=source.kind, models=tuple(models), space_contexts=tuple(names),
        budget=int(budget), full=bool(full), recognizer=source.recognizer(),
        selection=records, selector=selection.as_dict(), training=source.training,
        command=command, extras=source.extras())
    write_manifest(root, manifest, table=V)
    plot_table(V, root / "V.png")
    return BankResult(root, tuple(models), V, trace, manifest)


def _performance_table(source: BankSource, models: list[str], rows, command: str
                       ) -> PerformanceTable:
    return PerformanceTable(np.asarray(rows, float), tuple(models), tuple(source.space.names),
                            metric=source.metric, seeds=tuple(source.seeds), command=command,
                            notes=source.notes)
