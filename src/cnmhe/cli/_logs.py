"""Flight-log commands: replay, and the --logs branches of train and select."""

from __future__ import annotations

import json
import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import typer
from rich import box
from rich.table import Table

from cnmhe.cli._app import _fail, _progress, _warn, app, console, err_console
from cnmhe.cli._options import RecogniseFrom
from cnmhe.cli._outdir import check_output_folder
from cnmhe.cli._outdir import claim as _claim
from cnmhe.cli._tables import print_table
from cnmhe.contextual import load_bank
from cnmhe.io import LogValidationError, ValidationConfig, atomic_write_text
from cnmhe.learning import LossConfig, LossKind, TrainConfig
from cnmhe.logs import (
    DEFAULT_LOG_BATCH,
    ESTIMATOR_RATE_HZ,
    bank_estimator_from_folder,
    baseline_estimators,
    check_log_folder,
    choose_cutoff,
    common_vehicle,
    default_log_config,
    example_log_paths,
    fit_theta,
    force_unit,
    load_log_set,
    log_train_config,
    model_estimator,
    pooled_by_context,
    prepare_log,
    read_logs,
    reference_estimators,
    replay_logs,
    save_tuned,
    select_from_logs,
    train_on_logs,
    training_digests,
    tuned_start,
)


def max_log_rows_option():
    return typer.Option(None, "--max-log-rows", help="refuse a log with more rows than this, "
                                                     "before reading it (default 1000000)")


def max_log_mb_option():
    return typer.Option(None, "--max-log-mb", help="refuse a log file larger than this many MB, "
                                                   "before reading it (default 512)")


def log_limits(max_log_rows: int | None, max_log_mb: float | None):
    """The validation settings of --max-log-rows / --max-log-mb (None: the defaults)."""
    if max_log_rows is not None and max_log_rows < 1:
        _fail(f"--max-log-rows {max_log_rows}: give a positive number of rows")
    if max_log_mb is not None and not max_log_mb > 0:
        _fail(f"--max-log-mb {max_log_mb}: give a positive size in MB")
    given = {"max_rows": max_log_rows, "max_mb": max_log_mb}
    return ValidationConfig(**{k: v for k, v in given.items() if v is not None})


def _reading(bar):
    """A read_logs progress callback that drives a rich progress bar (rows of each file)."""
    task = bar.add_task("reading logs", total=None)
    return lambda m, d, n: bar.update(task, description=m, completed=d, total=n)


def print_warnings_once(flights: list[dict]) -> None:
    """Each distinct replay warning once, with the number of logs it concerns."""
    counts: dict[str, list[str]] = {}
    for f in flights:
        for w in f["warnings"]:
            counts.setdefault(w, []).append(f["name"])
    for w, names in counts.items():
        which = names[0] if len(names) == 1 else f"{len(names)} of {len(flights)} logs"
        _warn(f"{which}: {w}")


def _short(name: str, width: int = 18) -> str:
    return name if len(name) <= width else name[:width - 1] + "~"


def print_replay_tables(result) -> None:
    """The per-flight and the pooled per-context force RMSE, sized for a 100-column terminal
    (names shortened with '~', full names in summary.md)."""
    scale, unit = force_unit([f["rmse"][n] for f in result.flights for n in result.estimators])
    fmt = lambda v: "-" if v is None else f"{scale * v:.3g}"
    t = Table(title=f"force RMSE per flight (whole flight) \\[{unit}]; * in-sample",
              box=box.SIMPLE_HEAD, pad_edge=False)
    t.add_column("flight", no_wrap=True)
    t.add_column("context", no_wrap=True)
    for n in result.estimators:
        t.add_column(n, justify="right", max_width=9, overflow="fold")
    for f in result.flights:
        seen = set(f["trained_on_by"])
        t.add_row(_short(f["name"], 22), _short(f["context"]),
                  *(fmt(f["rmse"][n]) + ("*" if n in seen else "") for n in result.estimators))
    console.print(t)
    t = Table(title=f"force RMSE \\[{unit}] pooled over the samples after "
                    f"{result.warmup_s:g} s, per context; * in-sample",
              box=box.SIMPLE_HEAD, pad_edge=False)
    t.add_column("context", no_wrap=True)
    t.add_column("n", justify="right")
    for n in result.estimators:
        t.add_column(n, justify="right", max_width=9, overflow="fold")
    for label in [*result.contexts, "all"]:
        row = result.pooled[label]
        inside = set(result.in_sample.get(label, ())) if label != "all" else set()
        t.add_row(_short(label), str(row[result.estimators[0]]["n_flights"]),
                  *(fmt(row[n]["rmse"]) + ("*" if n in inside else "")
                    for n in result.estimators))
    console.print(t)


@app.command("replay")
def replay_command(
    logs: list[Path] = typer.Argument(None, help="flight logs in the schema (.parquet, or .csv "
                                                 "with its .meta.json sidecar)"),
    model: list[Path] = typer.Option(None, help="trained model file (`cnmhe train`, `cnmhe "
                                                "tune`): replay it too; repeat for several"),
    bank: Path = typer.Option(None, help="model bank folder (`cnmhe select`, from logs or the "
                                         "simulator): replay the contextual bank too"),
    recognise_from: RecogniseFrom = typer.Option(
        RecogniseFrom.window, help="with --bank: the force the recogniser reads: window (the "
                                   "MHE window's model residual) or estimate (the bank's own)"),
    lowpass: list[float] = typer.Option([2.0], help="cutoff (Hz) of a low-pass observer of the "
                                                    "velocity-derived residual force; repeat "
                                                    "for several"),
    lowpass_from: Path = typer.Option(None, help="a folder of training logs: choose the "
                                                 "low-pass cutoff on them instead of --lowpass"),
    warmup: float = typer.Option(2.0, help="s after each flight's first packet left out of the "
                                           "pooled RMSE"),
    exact: bool = typer.Option(False, help="run the MHEs in the training setting (3 Gauss-Newton "
                                           "iterations, tol 1e-9) instead of the faster "
                                           "deployed one (2, 1e-6; the same force)"),
    example: bool = typer.Option(False, "--example", help="replay the example logs shipped "
                                                          "with the package"),
    out: Path = typer.Option(Path("runs/replay"), help="output folder"),
    force: bool = typer.Option(False, "--force", help="replace OUT if it already holds a run's "
                                                      "files"),
    max_log_rows: int = max_log_rows_option(),
    max_log_mb: float = max_log_mb_option(),
):
    """Run the disturbance estimators causally on flight logs (zero force, low-pass observers,
    the disturbance EKF and the hand-tuned fixed-weight MHE, plus --model's NeuroMHE or fitted
    theta and --bank's contextual NeuroMHE, which recognises the context online and switches
    models) and write per-log estimates (Parquet), summary.json / summary.md (force RMSE per
    flight, and pooled after a warm-up per context) and plots."""
    paths = list(logs or [])
    if example:
        paths += example_log_paths()
    try:
        if not paths:
            raise ValueError("give one or more LOG files, or --example")
        if not warmup >= 0:
            raise ValueError(f"--warmup {warmup}: give a non-negative number of seconds")
        check_output_folder(out, "replace", force=force)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            limits = log_limits(max_log_rows, max_log_mb)
            with _progress() as bar:
                flight_logs = read_logs(paths, limits, _reading(bar))
        vehicle = common_vehicle(flight_logs)
        cutoffs = list(lowpass or [])
        if any(not fc > 0 for fc in cutoffs):
            raise ValueError(f"--lowpass {cutoffs}: every cutoff must be a positive number of Hz")
        if lowpass_from is not None:
            train_logs = read_logs(check_log_folder(lowpass_from), limits)
            best, _ = choose_cutoff([prepare_log(g) for g in train_logs], vehicle,
                                    warmup_s=warmup)
            cutoffs = [best]
            err_console.print(f"low-pass cutoff {best:g} Hz, chosen on {len(train_logs)} "
                              f"log(s) in {lowpass_from}")
        ests = {**reference_estimators(vehicle, cutoffs),
                **baseline_estimators(vehicle, exact=exact)}
        seen: dict[str, set] = {}
        for m in model or []:
            name, est = model_estimator(m, vehicle, exact=exact)
            base, k = name, 2
            while name in ests:  # two files of one kind and context: keep both, numbered
                name, k = f"{base}-{k}", k + 1
            ests[name], seen[name] = est, training_digests(m)
        if bank is not None:
            name, est = bank_estimator_from_folder(bank, vehicle, exact=exact,
                                                   recognise_from=recognise_from.value)
            ests[name], seen[name] = est, training_digests(*load_bank(bank).files)
    except LogValidationError as exc:
        _fail(str(exc))
    except (ValueError, FileNotFoundError) as exc:
        _fail(str(exc))
    for w in _distinct(str(w.message) for w in caught):
        _warn(w)
    t0 = time.perf_counter()
    with err_console.status(f"replaying {len(paths)} log(s) through {', '.join(ests)} "
                        "(the first run compiles)"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the replay's warnings are in the result, printed below
        with _claim(out, "replace", force) as dest:
            result = replay_logs(paths, ests, dest, logs=flight_logs, trained_on=seen,
                                 warmup_s=warmup)
    print_replay_tables(result)
    print_warnings_once(result.flights)
    console.print(f"replayed in {time.perf_counter() - t0:.1f} s; wrote {out}/summary.json, "
                  f"summary.md, rmse.png and {len(result.flights)} estimate file(s)")


def _distinct(messages) -> list[str]:
    """Messages in order, each once, with "(N times)" where it came more than once."""
    counts: dict[str, int] = {}
    for m in messages:
        counts[m] = counts.get(m, 0) + 1
    return [m if n == 1 else f"{m} ({n} times)" for m, n in counts.items()]


def _load_set(folder: Path, holdout: int, contexts: str | None = None, config=None):

    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            keep = None if contexts is None else [c.strip() for c in contexts.split(",")
                                                  if c.strip()]
            paths = check_log_folder(folder)
            with _progress() as bar:
                ls = load_log_set(paths, holdout, config, contexts=keep, progress=_reading(bar))
    except (LogValidationError, ValueError) as exc:
        _fail(str(exc))
    for w in _distinct(str(w.message) for w in caught):
        _warn(w)
    for c in ls.shared:
        err_console.print(f"[yellow]note:[/] context {c!r} has too few logs to hold one out: "
                          "its logs serve for training and validation")
    return ls


def _log_config(episodes: int, net: str, lr: float | None, loss: LossKind | None,
                features: str | None = None) -> TrainConfig:
    """The TrainConfig of `train --logs` / `select --logs`; `features` None: the logs' default
    (the paper's inputs; heading_free was not better on 20 held-out logs, docs/flight_logs.md)."""
    loss = loss or "force"  # the logs' default: they cannot close a loop
    lr = 1e-4 if lr is None else lr

    try:
        cfg = default_log_config(episodes, net, lr)
        if features is not None:
            cfg = replace(cfg, features=features)
        return log_train_config(replace(cfg, loss=LossConfig(kind=loss)))
    except ValueError as exc:
        _fail(str(exc))


def _mN(v) -> str:
    return "-" if v is None else f"{1e3 * v:.2f}"


def train_from_log_folder(folder: Path, context: str, out: Path, *, episodes: int, net: str,
                          lr: float | None, holdout: int, loss: LossKind | None,
                          config=None, init: Path | None = None,
                          batch: int | None = DEFAULT_LOG_BATCH,
                          features: str | None = None) -> None:
    """`cnmhe train --logs DIR --context NAME [--init TUNED]` (`config`: validation settings
    and limits; `init`: a fixed model file to start at, checked against the logs' vehicle)."""
    ls = _load_set(folder, holdout, config=config)
    cfg = _log_config(episodes, net, lr, loss, features)
    if context not in ls.contexts:
        _fail(f"--context {context!r}: no log in {folder} has this label; the logs hold "
              f"{ls.contexts}")
    if init is not None:
        try:
            tuned_start(init, ls.vehicle, cfg.horizon, 1.0 / ESTIMATOR_RATE_HZ)
        except ValueError as exc:
            _fail(str(exc))
    n_train = len(ls.train[context])
    side = n_train if batch is None else min(batch, n_train)
    batch = side
    samples = -(-n_train // side)  # batches per episode
    t0 = time.perf_counter()
    with _progress() as bar:
        how = "" if side == 1 else f", {side} side by side"
        task = bar.add_task(f"training {context} on {n_train} log(s){how} (the first "
                            "compiles)", total=cfg.max_episodes * samples)
        res = train_on_logs(ls, context, out, cfg, init=init, batch=batch,
                            progress=lambda m, d, n: bar.update(task, completed=d,
                                                                description=m))
    t = Table(title=f"force RMSE on the validation logs \\[mN] ({time.perf_counter() - t0:.0f} s)")
    t.add_column("estimator", no_wrap=True)
    for c in ls.contexts:
        t.add_column(c + (" *" if c == context else ""), justify="right", overflow="fold")
    for name, row in res["force_rmse_by_context"].items():
        t.add_row(name, *(_mN(v) for v in row))
    console.print(t)
    start = res.get("start") or {}
    if start.get("kind") == "fixed":
        console.print(f"started at the tuned theta of {start['model']}")
    console.print(f"{context}: {res['episodes']} episodes, "
                  f"{'converged' if res['converged'] else 'episode cap reached'}; wrote "
                  f"{res['model']} and {out}/models/{context}.logs.json (* = trained context)")


def select_from_log_folder(folder: Path, budget: int, out: Path, *, episodes: int,
                           holdout: int, selection, loss: LossKind | None,
                           contexts: str | None,
                           config=None) -> None:
    """`cnmhe select --logs DIR --budget K` (`config`: validation settings and limits)."""
    ls = _load_set(folder, holdout, contexts, config)
    cfg = _log_config(episodes, "weightnet", None, loss)
    t0 = time.perf_counter()
    with _progress() as bar:
        task = bar.add_task("selecting", total=None)
        try:
            res = select_from_logs(ls, budget, out, cfg, selection=selection,
                                   command=" ".join(["cnmhe", *sys.argv[1:]]),
                                   progress=lambda m, d, n: bar.update(task, description=m),
                                   say=lambda m: bar.console.log(m))
        except ValueError as exc:
            _fail(str(exc))
    console.print(f"picks (selector {res.trace.config.selector}, K={budget}) over "
                  f"{len(ls.contexts)} contexts: {res.picks} "
                  f"({time.perf_counter() - t0:.0f} s)")
    print_table(res.table, {f"{n} (baseline)": r for n, r in res.baselines.items()})
    console.print(f"wrote {out}/manifest.json, V.json, V.csv, V.png and models/")


@app.command("tune")
def tune_command(
    logs: Path = typer.Option(..., "--logs", help="folder of flight logs in the schema"),
    contexts: str = typer.Option(None, help="comma-separated labels to fit on (default all)"),
    holdout: int = typer.Option(1, help="logs per context kept for validation (never fitted)"),
    warmup: float = typer.Option(2.0, help="s after each flight's start left out of the loss "
                                           "and the pooled RMSE"),
    sweeps: int = typer.Option(3, help="most sweeps of the coordinate search (it stops at the "
                                       "first sweep that moves no figure)"),
    out: Path = typer.Option(Path("runs/tune"), help="output folder"),
    max_log_rows: int = max_log_rows_option(),
    max_log_mb: float = max_log_mb_option(),
):
    """Fit one fixed theta (no network) to the training logs with the log loss (force against
    the logs' reference force), in seconds: a strong baseline and a network's starting point.
    Writes OUT/models/tuned.cnmhe (replay it with --model) and OUT/tuned.json; prints the
    pooled force RMSE on the validation logs beside zero, the low-pass observer (cutoff chosen
    on the training logs), the EKF and the hand-tuned MHE."""
    if not warmup >= 0:
        _fail(f"--warmup {warmup}: give a non-negative number of seconds")
    if sweeps < 1:
        _fail(f"--sweeps {sweeps}: give at least one sweep")
    ls = _load_set(logs, holdout, contexts, log_limits(max_log_rows, max_log_mb))
    train_idx = [i for c in ls.contexts for i in ls.train[c]]
    t0 = time.perf_counter()
    with err_console.status("fitting theta on the training logs (the first replay compiles)"):
        fit = fit_theta(ls, warmup_s=warmup, sweeps=sweeps,
                        progress=lambda m: err_console.log(m))
        cutoff, _ = choose_cutoff([ls.preps[i] for i in train_idx], ls.vehicle,
                                  warmup_s=warmup)
    path = save_tuned(out / "models" / "tuned.cnmhe", fit)
    _, tuned = model_estimator(path, ls.vehicle)
    ests = {**reference_estimators(ls.vehicle, [cutoff]), **baseline_estimators(ls.vehicle),
            "tuned": tuned}
    rows = {n: pooled_by_context(ls, e, warmup_s=warmup) for n, e in ests.items()}
    scale, unit = force_unit([v for r in rows.values() for v in r.values()])
    t = Table(title=f"pooled force RMSE on the validation logs \\[{unit}] after {warmup:g} s "
                    f"({time.perf_counter() - t0:.0f} s)", box=box.SIMPLE_HEAD, pad_edge=False)
    t.add_column("context", no_wrap=True)
    for n in ests:
        t.add_column(n, justify="right", max_width=9, overflow="fold")
    for c in [*ls.contexts, "all"]:
        shared = " (shared)" if c in ls.shared else ""
        cells = [rows[n][c] for n in ests]
        t.add_row(_short(c + shared, 22), *("-" if v is None else f"{scale * v:.3g}"
                                            for v in cells))
    console.print(t)
    summary = {"model": str(path), "figures": fit["figures"], "train_loss_n": fit["loss_n"],
               "hand_tuned_train_loss_n": fit["start"], "evaluations": fit["evaluations"],
               "fit_wall_s": fit["wall_s"], "lowpass_cutoff_hz": cutoff, "warmup_s": warmup,
               "split": ls.split_dict(), "pooled_force_rmse_n": rows}
    atomic_write_text(out / "tuned.json", json.dumps(summary, indent=1) + "\n")
    console.print(f"fitted {fit['figures']} in {fit['wall_s']:.0f} s ({fit['evaluations']} "
                  f"replays); wrote {path} and {out}/tuned.json")
