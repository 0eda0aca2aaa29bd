"""`cnmhe reproduce`: from nothing to the paper's table and figures.

Phases (each resumable: a finished phase's output is reused when its configuration matches):
1. bank: train every context's NeuroMHE (batched, split over parallel jobs), evaluate each model
   on every context (V), fit the recogniser, choose the K = 3 banks (GP, random, k-median);
2. flights: every method x environment x trajectory (hover from four corners) x seed, batched;
3. report: Table I, Figs. 6-7, environments, selection, V, budget, headline percentages, claims.

Quick mode keeps every method and the whole grid but trains shorter (3 episodes of 2 flights
instead of up to 20 of 5), evaluates V on one seed instead of two, and flies 3 seeds instead of
5 (three is the fewest that give an interval).
"""

from __future__ import annotations

import hashlib
import json
import platform
import time
from collections.abc import Callable
from pathlib import Path

import jax
import numpy as np

import cnmhe
from cnmhe.contextual import (
    ContextSpace,
    SelectionConfig,
    build_bank,
    load_bank,
    select_contexts,
    selection_study,
)
from cnmhe.experiments._grid import evaluate, grid_flights
from cnmhe.experiments._resolve import resolve_method
from cnmhe.experiments._simsource import SimSource
from cnmhe.io import atomic_write_text, json_default, write_record
from cnmhe.learning import LossConfig, TrainConfig, read_meta
from cnmhe.report import EvalResults, FlightRow, load_records, write_report
from cnmhe.runtime import ExecutorName
from cnmhe.world import CONTEXT_NAMES, Lab, default_lab, lab_as_toml, lab_from_toml

METHODS = ("base", "one", "k", "full", "random-k", "kmedian-k")
LABELS = {"base": "Base Controller", "one": "OneContext-NeuroMHE",
          "k": "ThreeContext-NeuroMHE", "full": "FullContext-NeuroMHE",
          "random-k": "ThreeContext, random picks (ablation)",
          "kmedian-k": "ThreeContext, k-median picks (ablation)"}


LAB_FILE = "lab.toml"  # the lab a run flew, beside its report


def plan(quick: bool, seeds: int | None, lab: Lab | None = None, **overrides) -> dict:
    """The run's configuration; `overrides` (tests, tiny runs) may set contexts, envs,
    trajectories, episodes, samples, windows, loss, budget, v_seeds, methods. Environments are
    `lab`'s (default the paper's lab: 1, 2, 3)."""
    lab = lab or default_lab()
    o = dict(overrides)
    train = TrainConfig(max_episodes=o.pop("episodes", 3 if quick else 20),
                        min_episodes=1 if quick else 2,
                        samples=o.pop("samples", 2 if quick else 5),
                        loss=LossConfig(kind=o.pop("loss", "closed_loop")),
                        windows=o.pop("windows", None))
    p = {"quick": quick, "budget": 3, "train": train.as_dict(),
         "v_seeds": 1 if quick else 2, "flight_seeds": seeds or (3 if quick else 5),
         "methods": list(METHODS), "envs": [e.index for e in lab.environments],
         "trajectories": ["hover", "square", "figure8"], "contexts": list(CONTEXT_NAMES)}
    unknown = set(o) - set(p)
    if unknown:
        raise ValueError(f"reproduce: unknown settings {sorted(unknown)}; allowed: {sorted(p)}")
    p.update(o)
    for e in p["envs"]:
        lab.environment(e)
    if not 1 <= p["budget"] <= len(p["contexts"]):
        raise ValueError(f"reproduce: budget {p['budget']} must lie in 1..{len(p['contexts'])}")
    return p


def _hash(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True).encode()).hexdigest()[:16]


def check_run_lab(out: Path, lab: Lab) -> None:
    """A run folder holds one lab's bank and flights: refuse another lab's (ValueError)."""
    f = out / LAB_FILE
    if not f.is_file():
        return
    try:
        same = lab_from_toml(f.read_text(encoding="utf-8"), str(f)) == lab
    except ValueError:
        same = False
    if not same:
        raise ValueError(f"{out} holds a run of another lab ({f}); give another --out for lab "
                         f"{lab.name!r} ({lab.source}) or delete {out}")


def reproduce(out: str | Path, *, quick: bool = False, seeds: int | None = None,
              executor: ExecutorName = "local", workers: int = 2,
              say: Callable[[str], None] = print,
              bar: Callable[[str, int, int], None] | None = None, lab: Lab | None = None,
              **overrides) -> dict:
    """Run the whole evaluation into `out` in `lab` (default the paper's lab: it trains on the
    lab's training lines and flies its environments); returns the manifest. OUT/lab.toml
    records the lab; a folder of another lab's run is refused."""
    out = Path(out)
    lab = lab or default_lab()
    p = plan(quick, seeds, lab, **overrides)
    check_run_lab(out, lab)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / LAB_FILE, lab_as_toml(lab))
    timings: dict[str, float] = {}
    t0 = time.perf_counter()
    bank_dir = out / "bank"
    manifest_path = bank_dir / "manifest.json"
    fresh = True
    if manifest_path.exists():
        try:
            m = json.loads(manifest_path.read_text())
            fresh = (m.get("training") != p["train"] or m.get("budget") != p["budget"]
                     or [e["context"] for e in m.get("models", [])] != p["contexts"])
        except json.JSONDecodeError:
            fresh = True
    if fresh:
        say("phase 1/3: training 13 contexts, evaluating V, selecting K = 3")
        source = SimSource(p["contexts"], train=TrainConfig.from_dict(p["train"]),
                           seeds=p["v_seeds"], executor=executor, workers=workers, lab=lab)
        build_bank(source, bank_dir, p["budget"], full=True, command="cnmhe reproduce", say=say)
    else:
        say("phase 1/3: reusing the bank in " + str(bank_dir))
    bank = load_bank(bank_dir)
    timings["bank"] = time.perf_counter() - t0

    t1 = time.perf_counter()
    flights = grid_flights(p["envs"], p["trajectories"], seeds=range(p["flight_seeds"]))
    rows = []
    fdir = out / "flights"
    fdir.mkdir(exist_ok=True)
    # Flights depend on the plan and on the models' weights (not on when they were written).
    weights = [read_meta(f)[0]["weights_sha256"] for f in bank.files]
    key = _hash({"plan": p, "weights": weights})
    methods = p["methods"]
    for mi, name in enumerate(methods):
        cache = fdir / f"{name}.json"
        if cache.exists():
            cached = json.loads(cache.read_text())
            if cached.get("key") == key and "records" not in cached:
                rows += cached["rows"]
                say(f"phase 2/3: reusing {name} flights")
                continue
        say(f"phase 2/3: flying {LABELS[name]} ({len(flights)} flights)")
        method = resolve_method(name, bank=None if name == "base" else bank_dir, lab=lab)
        r, recs = evaluate(method, flights, keep_records=True, lab=lab,
                           progress=(lambda d, n, mi=mi: bar("flights", mi * n + d,
                                                             len(methods) * n))
                           if bar else None)
        for row, rec, f in zip(r, recs, flights, strict=True):
            if f.seed == 0 and f.corner == 0 and f.trajectory in ("square", "figure8"):
                path = fdir / f"{name}_env{f.env}_{f.trajectory}.parquet"
                write_record(rec, path)
                row["record"] = str(path.relative_to(out))
        rows += r
        atomic_write_text(cache, json.dumps({"key": key, "rows": r}, default=json_default))
    timings["flights"] = time.perf_counter() - t1

    t2 = time.perf_counter()
    say("phase 3/3: report")
    results = EvalResults(
        rows=tuple(FlightRow.from_metrics(r, record=r.get("record")) for r in rows),
        methods=tuple(methods), config=p, seeds=tuple(range(p["flight_seeds"])),
        notes=("Simulation, not the paper's hardware. Seeds: training 0-1299, V 5000-6299, "
               "test flights 0..N-1 of the evaluation grid (other scenarios than training)."),
        labels=LABELS)
    recs = load_records(results, out, seed=0)
    space = ContextSpace.paper(contexts=[lab.context_by_name(c) for c in p["contexts"]])
    V = bank.table
    if V is None:  # build_bank(full=True) writes V: a folder without it was not made here
        raise ValueError(f"bank {bank_dir} has no table V; delete it to rebuild the bank")
    study = selection_study(np.asarray(V.values), space, ks=range(1, space.n + 1),
                            n_random=200, seed=0)
    trace = _trace_from_manifest(bank.manifest.selector, space, V, p["budget"])
    manifest = {
        "cnmhe": cnmhe.__version__, "jax": jax.__version__, "python": platform.python_version(),
        "machine": platform.machine(), "plan": p,
        "lab": {"name": lab.name, "source": lab.source, "digest": lab.digest(),
                "file": LAB_FILE},
        "input_hash": _hash({"plan": p, "cnmhe": cnmhe.__version__, "jax": jax.__version__}),
        "weights_hash": key,
        "bank": {"models": bank.contexts,
                 "selection": {k: v.get("names") for k, v in bank.manifest.selection.items()}},
        "timings": {**timings, "report": time.perf_counter() - t2}}
    models = [(c, read_meta(bank_dir / "models" / f"{c}.cnmhe")[0]) for c in bank.contexts]
    write_report(out, results, selection=trace, table=V, study=study, records=recs, lab=lab,
                 manifest=manifest, models=models)
    manifest["timings"]["total"] = time.perf_counter() - t0
    atomic_write_text(out / "manifest.json", json.dumps(manifest, indent=1, default=json_default))
    return manifest


def _trace_from_manifest(selector: dict | None, space, V, budget: int):
    """Re-run the selection on V's rows (deterministic) to get the full trace object, by the
    selector a bank's manifest records (the paper's rule for a manifest that records none)."""
    full = np.asarray(V.values)
    rows = {n: full[i] for i, n in enumerate(V.model_names)}
    config = SelectionConfig.from_manifest(selector)
    return select_contexts(space, budget, lambda i: rows[space.names[i]], config)
