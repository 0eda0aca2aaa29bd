"""Training and selection commands (simulator and logs): train, select, table."""

from __future__ import annotations

import sys
from pathlib import Path

import typer

from cnmhe.cli._app import _fail, _progress, app, console, err_console
from cnmhe.cli._logs import (
    log_limits,
    max_log_mb_option,
    max_log_rows_option,
    select_from_log_folder,
    train_from_log_folder,
)
from cnmhe.cli._options import (
    AlphaMode,
    Executor,
    Features,
    Loss,
    Net,
    Selector,
    Start,
    lab_option,
    read_lab,
)
from cnmhe.cli._outdir import check_output_folder
from cnmhe.cli._outdir import claim as _claim
from cnmhe.cli._tables import print_table
from cnmhe.contextual import (
    DEFAULT_SELECTOR,
    SelectionConfig,
    build_bank,
    load_bank,
    plot_table,
)
from cnmhe.experiments import SimSource, format_diagnostics, train_contexts, training_summary
from cnmhe.learning import LossConfig, TrainConfig, save_trained
from cnmhe.logs import check_init_file
from cnmhe.report import plot_training_curve
from cnmhe.world import CONTEXT_NAMES

_DEFAULT = TrainConfig()  # the CLI's defaults are the configuration's


def _train_config(loss: Loss | None, episodes: int, samples: int, net: Net,
                  lr: float | None = None, features: Features = Features.heading_free,
                  start: Start = Start.fixed, windows: int | None = None) -> TrainConfig:
    """The TrainConfig of the CLI's options; a bad value is named by its option."""
    for flag, value in (("--episodes", episodes), ("--samples", samples)):
        if value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
    if lr is not None and not lr > 0:
        raise ValueError(f"--lr must be > 0, got {lr}")
    if windows is not None and windows < 1:
        raise ValueError(f"--windows must be >= 1, got {windows}")
    kind = (loss or Loss.closed_loop).value
    return TrainConfig(max_episodes=episodes, samples=samples, net=net.value, lr=lr,
                       loss=LossConfig(kind=kind), features=features.value, start=start.value,
                       windows=windows)


_LOSS_HELP = ("closed_loop (the default: the tracking error of re-flown 2 s windows of the "
              "closed loop, exact gradient), paper (Eq. 8 vs reference), blend (0.6 ref + 0.4 "
              "measurement), supervised (true force and torque) or force (force only); with "
              "--logs the force loss is the default and closed_loop is refused")


@app.command("train")
def train_command(
    context: str = typer.Option(..., help="context to train on (see `cnmhe contexts`); 'all' "
                                          "trains every context at once"),
    out: Path = typer.Option(Path("runs/bank"), help="bank folder: models go to OUT/models"),
    resume: bool = typer.Option(False, help="continue from OUT/checkpoints"),
    loss: Loss = typer.Option(None, help=_LOSS_HELP, show_default=False),
    episodes: int = typer.Option(_DEFAULT.max_episodes, help="most episodes (each = the "
                                                             "context's flights, or with --logs "
                                                             "one pass over its training logs)"),
    samples: int = typer.Option(_DEFAULT.samples, help="training flights per episode"),
    net: Net = typer.Option(_DEFAULT.net, help="weightnet (NeuroMHE) or fixed (one theta)"),
    logs: Path = typer.Option(None, help="train from the flight logs in this folder (the logs "
                                         "labelled --context) instead of the simulator"),
    holdout: int = typer.Option(1, help="with --logs: logs per context kept for validation"),
    init: Path = typer.Option(None, "--init", help="with --logs: start at the theta of this "
                                                   "fixed model file (`cnmhe tune --logs` "
                                                   "writes OUT/models/tuned.cnmhe) instead of "
                                                   "the hand-tuned one", show_default=False),
    log_batch: int | None = typer.Option(None, "--log-batch", help="with --logs: training logs "
                                                           "flown side by side, staggered, one "
                                                           "Adam step per packet on their mean "
                                                           "gradient (default: all of the "
                                                           "context's; 1: one log after "
                                                           "another)", show_default=False),
    lr: float = typer.Option(None, help="Adam learning rate (default: the paper's 1e-4 for the "
                                        "window losses and logs; 0.05 for a fixed theta and "
                                        "0.01 for a network with the closed-loop loss)",
                             show_default=False),
    features: Features | None = typer.Option(None, help="a weightnet's inputs: heading_free "
                                             "(speeds, |omega|, force estimate, innovation; "
                                             "the default) or paper (measured v_w, omega_b; "
                                             "the default with --logs)", show_default=False),
    start: Start = typer.Option(Start.fixed, help="closed loop: a weightnet starts at a fixed "
                                                   "theta trained first (fixed) or at the "
                                                   "hand-tuned one (hand)"),
    windows: int = typer.Option(None, help="closed loop: train on the first N 2 s windows of "
                                           "each route only (a quick trial; default the whole "
                                           "route)", show_default=False),
    max_log_rows: int = max_log_rows_option(),
    max_log_mb: float = max_log_mb_option(),
    lab: Path = lab_option(),
):
    """Train a NeuroMHE model (Algorithm 1's inner loop) and write OUT/models/<context>.cnmhe
    with its training curve (OUT/models/<context>.curve.png); with --logs, from flight logs
    (force loss against the logs' reference force) plus OUT/models/<context>.logs.json."""
    try:
        check_output_folder(out, "update")
        if init is not None and logs is None:
            raise ValueError(f"--init {init}: a start from a tuned theta is for training from "
                             "logs; give --logs DIR too (the simulator's closed-loop training "
                             "starts at a fixed theta of its own: --start fixed)")
        if init is not None:
            check_init_file(init)
        if logs is not None and resume:
            raise ValueError("--resume: training from logs keeps no checkpoints, each run "
                             "starts afresh (about 2 minutes for 18 logs of 60 s); leave out "
                             "--resume")
        if logs is not None and lab is not None:
            raise ValueError(f"--lab {lab}: a lab is the simulator's world; training from "
                             "logs learns from the logged flights; leave out --lab")
        if logs is not None and windows is not None:
            raise ValueError(f"--windows {windows}: the 2 s windows are the closed loop's; "
                             "training from logs flies whole logs; leave out --windows")
        if log_batch is not None and log_batch < 1:
            raise ValueError(f"--log-batch {log_batch}: give a number of logs >= 1 (1: one "
                             "log after another)")
    except ValueError as exc:
        _fail(str(exc))
    if logs is not None:
        with _claim(out, "update"):
            train_from_log_folder(logs, context, out, episodes=episodes, net=net.value, lr=lr,
                                  holdout=holdout, loss=None if loss is None else loss.value,
                                  config=log_limits(max_log_rows, max_log_mb), init=init,
                                  batch=log_batch,
                                  features=None if features is None else features.value)
        return
    try:
        lab_ = read_lab(lab)
        names = list(CONTEXT_NAMES) if context == "all" else [lab_.context_by_name(context).name]
        cfg = _train_config(loss, episodes, samples, net, lr,
                            features or Features.heading_free, start, windows)
    except ValueError as exc:
        _fail(str(exc))
    total = cfg.max_episodes * cfg.samples
    if cfg.loss.closed_loop and cfg.net == "weightnet" and cfg.start == "fixed":
        total *= 2  # the fixed theta first, then the network
    with _claim(out, "update"), _progress() as bar:
        task = bar.add_task(f"training {', '.join(names)} (first flight compiles)", total=total)
        try:
            results = train_contexts(names, cfg, checkpoint_dir=out / "checkpoints" / context,
                                     resume=resume, lab=lab_,
                                     progress=lambda m, d, n: bar.update(task, completed=d,
                                                                         description=m))
        except ValueError as exc:  # a checkpoint that does not fit (--resume)
            _fail(str(exc))
        for name, r in results.items():
            path = save_trained(out / "models" / f"{name}.cnmhe", r)
            if r.start is not None:
                fixed = save_trained(out / "models" / "fixed" / f"{name}.cnmhe", r.start)
                console.print(f"{name} fixed theta (the network's start): "
                              f"{training_summary(r.start)}; wrote {fixed}")
            plot_training_curve(r.curve, out / "models" / f"{name}.curve.png", title=name)
            console.print(f"{name}: {training_summary(r)}; wrote {path}")
            if "diagnostics" in r.meta:
                console.print(f"  {format_diagnostics(r.meta['diagnostics'])}")


def _selection_config(selector: Selector | None, alpha: AlphaMode | None,
                      beta: float) -> SelectionConfig:
    """The SelectionConfig of `select`'s --selector (and its older --alpha spelling); a bad
    value fails with exit code 2 and a message on stderr."""
    if selector is not None and alpha is not None and selector.value != alpha.value:
        _fail(f"--alpha {alpha.value} contradicts --selector {selector.value}: --alpha is the "
              "older spelling of --selector paper|fitted, give only one")
    name = (selector or alpha or Selector(DEFAULT_SELECTOR)).value
    try:
        return SelectionConfig.from_selector(name, beta=beta)
    except ValueError as exc:
        _fail(f"--beta {beta!r}: {exc}")


@app.command("select")
def select_command(
    budget: int = typer.Option(3, help="K, the number of contexts to train"),
    out: Path = typer.Option(Path("runs/bank"), help="bank folder"),
    executor: Executor = typer.Option(Executor.local, help="serial, local (processes) or ray"),
    workers: int = typer.Option(2, help="parallel jobs"),
    full: bool = typer.Option(False, help="train every context (for OneContext and "
                                          "FullContext) and choose K from the full table"),
    seeds: int = typer.Option(2, help="validation seeds per cell of V"),
    loss: Loss = typer.Option(None, help="training loss (see `cnmhe train`; default "
                                         "closed_loop, with --logs force)", show_default=False),
    episodes: int = typer.Option(_DEFAULT.max_episodes, help="most training episodes per "
                                                             "context"),
    samples: int = typer.Option(_DEFAULT.samples, help="training flights per episode"),
    windows: int = typer.Option(None, help="closed loop: train on the first N 2 s windows of "
                                           "each route (a trial; default the whole route)",
                                show_default=False),
    beta: float = typer.Option(1.0, help="exploration weight of Eq. 7 (paper 1.0)"),
    selector: Selector = typer.Option(None, help="paper (Eq. 7, alpha 1e-3), fitted (Eq. 7, "
                                                 "alpha fitted to the rows of V; the default) or "
                                                 "transfer (a model of all of V, expected "
                                                 "coverage gain)", show_default=False),
    alpha: AlphaMode = typer.Option(None, help="older spelling of --selector paper|fitted"),
    logs: Path = typer.Option(None, help="select over the contexts of the flight logs in this "
                                         "folder (V by replay) instead of the simulator"),
    holdout: int = typer.Option(1, help="with --logs: logs per context kept for validation"),
    contexts: str = typer.Option(None, help="comma-separated contexts to select over (default "
                                            "the 13, or with --logs every label in the logs)"),
    max_log_rows: int = max_log_rows_option(),
    max_log_mb: float = max_log_mb_option(),
    lab: Path = lab_option(),
):
    """Contextual NeuroMHE (Algorithm 1): GP-select K contexts, train each, fill V; write the
    bank (models, V.json/csv/png, manifest.json with the selection trace). With --logs the
    contexts are the logs' labels, models are trained on each context's training logs and V is
    the force RMSE on every context's validation logs."""
    sel = _selection_config(selector, alpha, beta)
    try:
        check_output_folder(out, "update")
    except ValueError as exc:
        _fail(str(exc))
    if logs is not None:
        with _claim(out, "update"):
            select_from_log_folder(logs, budget, out, episodes=episodes, holdout=holdout,
                                   selection=sel, loss=None if loss is None else loss.value,
                                   contexts=contexts,
                                   config=log_limits(max_log_rows, max_log_mb))
        return
    try:
        lab_ = read_lab(lab)
        names = (list(CONTEXT_NAMES) if contexts is None else
                 [lab_.context_by_name(c.strip()).name for c in contexts.split(",")
                  if c.strip()])
        if not 1 <= budget <= len(names):
            raise ValueError(f"--budget {budget} must lie in 1..{len(names)} (the number of "
                             "contexts)")
        cfg = _train_config(loss, episodes, samples, Net.weightnet, windows=windows)
        source = SimSource(names, train=cfg, seeds=seeds, executor=executor.value,
                           workers=workers, lab=lab_)
    except ValueError as exc:
        _fail(str(exc))
    try:
        with _claim(out, "update"), \
                err_console.status("building the bank ...") as status:
            res = build_bank(source, out, budget, selection=sel, full=full,
                             command=" ".join(["cnmhe", *sys.argv[1:]]),
                             say=lambda m: status.update(m))
    except ValueError as exc:
        _fail(str(exc))
    console.print(f"picks ({sel.selector}, K={budget}): {res.picks(budget)}")
    print_table(res.table)
    console.print(f"wrote {out}/manifest.json, V.json, V.csv, V.png and models/")


@app.command("table")
def table_command(bank: Path = typer.Argument(..., help="bank folder")):
    """Print the performance table V of a bank and draw it (BANK/V.png)."""
    try:
        b = load_bank(bank)
    except ValueError as exc:
        _fail(str(exc))
    if b.table is None:
        _fail(f"bank {bank} has no table V")
    print_table(b.table)
    plot_table(b.table, bank / "V.png")
    console.print(f"best on average (OneContext): {b.table.best_on_average()}; drew {bank}/V.png")
