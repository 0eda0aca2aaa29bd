"""Flight-log commands: replay, and the --logs branches of train and select."""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import replace
from pathlib import Path

import typer
from rich.table import Table

from cnmhe._intervals import format_mean_interval
from cnmhe.cli._app import _fail, _progress, _warn, app, console, err_console
from cnmhe.cli._options import RecogniseFrom
from cnmhe.cli._outdir import check_output_folder
from cnmhe.cli._outdir import claim as _claim
from cnmhe.cli._tables import print_table
from cnmhe.contextual import load_bank
from cnmhe.io import LogValidationError, ValidationConfig
from cnmhe.learning import LossConfig, LossKind, TrainConfig
from cnmhe.logs import (
    bank_estimator_from_folder,
    baseline_estimators,
    check_log_folder,
    common_vehicle,
    default_log_config,
    example_log_paths,
    load_log_set,
    log_train_config,
    model_estimator,
    read_logs,
    replay_logs,
    select_from_logs,
    train_on_logs,
    training_digests,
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


@app.command("replay")
def replay_command(
    logs: list[Path] = typer.Argument(None, help="flight logs in the schema (.parquet, or .csv "
                                                 "with its .meta.json sidecar)"),
    model: Path = typer.Option(None, help="trained model file: replay its NeuroMHE too"),
    bank: Path = typer.Option(None, help="model bank folder (`cnmhe select`, from logs or the "
                                         "simulator): replay the contextual bank too"),
    recognise_from: RecogniseFrom = typer.Option(
        RecogniseFrom.window, help="with --bank: the force the recogniser reads: window (the "
                                   "MHE window's model residual) or estimate (the bank's own)"),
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
    """Run the disturbance estimators causally on flight logs (the disturbance EKF and the
    hand-tuned fixed-weight MHE, plus --model's NeuroMHE and --bank's contextual NeuroMHE,
    which recognises the context online and switches models) and write per-log estimates
    (Parquet), summary.json / summary.md (force RMSE per flight and context) and plots."""
    paths = list(logs or [])
    if example:
        paths += example_log_paths()
    try:
        if not paths:
            raise ValueError("give one or more LOG files, or --example")
        check_output_folder(out, "replace", force=force)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            limits = log_limits(max_log_rows, max_log_mb)
            with _progress() as bar:
                flight_logs = read_logs(paths, limits, _reading(bar))
        vehicle = common_vehicle(flight_logs)
        ests = baseline_estimators(vehicle, exact=exact)
        seen: dict[str, set] = {}
        if model is not None:
            name, est = model_estimator(model, vehicle, exact=exact)
            ests[name], seen[name] = est, training_digests(model)
        if bank is not None:
            name, est = bank_estimator_from_folder(bank, vehicle, exact=exact,
                                                   recognise_from=recognise_from.value)
            ests[name], seen[name] = est, training_digests(*load_bank(bank).files)
    except LogValidationError as exc:
        _fail(str(exc))
    except (ValueError, FileNotFoundError) as exc:
        _fail(str(exc))
    for w in caught:
        _warn(str(w.message))
    t0 = time.perf_counter()
    with err_console.status(f"replaying {len(paths)} log(s) through {', '.join(ests)} "
                        "(the first run compiles)"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the replay's warnings are in the result, printed below
        with _claim(out, "replace", force) as dest:
            result = replay_logs(paths, ests, dest, logs=flight_logs, trained_on=seen)
    wall = time.perf_counter() - t0
    t = Table(title=f"force RMSE against the log's reference \\[mN], per flight "
                    f"({wall:.1f} s)")
    for col in ("flight", "context", "reference"):
        t.add_column(col, overflow="fold")
    for n in result.estimators:
        t.add_column(n, justify="right")
    for f in result.flights:
        t.add_row(f["name"], f["context"], f["force_source"],
                  *("-" if f["rmse"][n] is None else f"{1e3 * f['rmse'][n]:.2f}"
                    for n in result.estimators))
    console.print(t)
    t = Table(title="force RMSE \\[mN] per context: mean \\[95 % interval] over flights")
    t.add_column("context", overflow="fold")
    t.add_column("flights", justify="right")
    for n in result.estimators:
        t.add_column(n, justify="right")
    for label, stats in [*result.contexts.items(), ("all flights", result.overall)]:
        nan = lambda x: float("nan") if x is None else x
        cells = [("-" if s["mean"] is None else
                  format_mean_interval(s["mean"], nan(s["lo"]), nan(s["hi"]), s["n"], 2, 1e3))
                 for s in (stats[n] for n in result.estimators)]
        t.add_row(label, str(stats[result.estimators[0]]["n"]), *cells)
    console.print(t)
    for f in result.flights:
        for w in f["warnings"]:
            err_console.print(f"[yellow]{f['name']}:[/] {w}")
        if f["trained_on_by"]:
            err_console.print(f"[yellow]{f['name']}:[/] {', '.join(f['trained_on_by'])} was "
                              "trained on this log: its RMSE here is in-sample")
    console.print(f"wrote {out}/summary.json, summary.md, rmse.png and {len(result.flights)} "
                  "estimate file(s)")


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
    for w in caught:
        _warn(str(w.message))
    for c in ls.shared:
        err_console.print(f"[yellow]note:[/] context {c!r} has too few logs to hold one out: "
                          "its logs serve for training and validation")
    return ls


def _log_config(episodes: int, net: str, lr: float, loss: LossKind) -> TrainConfig:

    try:
        cfg = default_log_config(episodes, net, lr)
        return log_train_config(replace(cfg, loss=LossConfig(kind=loss)))
    except ValueError as exc:
        _fail(str(exc))


def _mN(v) -> str:
    return "-" if v is None else f"{1e3 * v:.2f}"


def train_from_log_folder(folder: Path, context: str, out: Path, *, episodes: int, net: str,
                          lr: float, holdout: int, loss: LossKind, config=None) -> None:
    """`cnmhe train --logs DIR --context NAME` (`config`: validation settings and limits)."""
    ls = _load_set(folder, holdout, config=config)
    cfg = _log_config(episodes, net, lr, loss)
    if context not in ls.contexts:
        _fail(f"--context {context!r}: no log in {folder} has this label; the logs hold "
              f"{ls.contexts}")
    n_train = len(ls.train[context])
    t0 = time.perf_counter()
    with _progress() as bar:
        task = bar.add_task(f"training {context} on {n_train} log(s) (the first compiles)",
                            total=cfg.max_episodes * n_train)
        res = train_on_logs(ls, context, out, cfg,
                            progress=lambda m, d, n: bar.update(task, completed=d,
                                                                description=m))
    t = Table(title=f"force RMSE on the validation logs \\[mN] ({time.perf_counter() - t0:.0f} s)")
    t.add_column("estimator", no_wrap=True)
    for c in ls.contexts:
        t.add_column(c + (" *" if c == context else ""), justify="right", overflow="fold")
    for name, row in res["force_rmse_by_context"].items():
        t.add_row(name, *(_mN(v) for v in row))
    console.print(t)
    console.print(f"{context}: {res['episodes']} episodes, "
                  f"{'converged' if res['converged'] else 'episode cap reached'}; wrote "
                  f"{res['model']} and {out}/models/{context}.logs.json (* = trained context)")


def select_from_log_folder(folder: Path, budget: int, out: Path, *, episodes: int,
                           holdout: int, selection, loss: LossKind, contexts: str | None,
                           config=None) -> None:
    """`cnmhe select --logs DIR --budget K` (`config`: validation settings and limits)."""
    ls = _load_set(folder, holdout, contexts, config)
    cfg = _log_config(episodes, "weightnet", TrainConfig().lr, loss)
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
