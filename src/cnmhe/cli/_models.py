"""Training and selection commands (simulator and logs): train, select, table."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from cnmhe.cli._app import _fail, _progress, app, console, err_console
from cnmhe.cli._logs import log_limits, max_log_mb_option, max_log_rows_option
from cnmhe.cli._outdir import check_output_folder
from cnmhe.cli._outdir import claim as _claim


def _train_config(loss: str, episodes: int, samples: int, net: str, lr: float = 1e-4):
    """The TrainConfig of the CLI's options; a bad value is named by its option."""
    from cnmhe.learning._losses import LossConfig
    from cnmhe.learning._train import TrainConfig

    for flag, value in (("--episodes", episodes), ("--samples", samples)):
        if value < 1:
            raise ValueError(f"{flag} must be >= 1, got {value}")
    if not lr > 0:
        raise ValueError(f"--lr must be > 0, got {lr}")
    if net not in ("weightnet", "fixed"):
        raise ValueError(f"--net {net!r}; allowed: weightnet, fixed")
    return TrainConfig(max_episodes=episodes, samples=samples, net=net, lr=lr,
                       loss=LossConfig(kind=loss))


@app.command()
def train(
    context: str = typer.Option(..., help="context to train on (see `cnmhe contexts`); 'all' "
                                          "trains every context at once"),
    out: Path = typer.Option(Path("runs/bank"), help="bank folder: models go to OUT/models"),
    resume: bool = typer.Option(False, help="continue from OUT/checkpoints"),
    loss: str = typer.Option("supervised", help="paper (Eq. 8 vs reference), blend (0.6 ref + "
                                                "0.4 measurement), supervised (true force and "
                                                "torque) or force (force only; always with "
                                                "--logs)"),
    episodes: int = typer.Option(20, help="most episodes (each = the context's 5 flights, or "
                                          "with --logs one pass over its training logs)"),
    samples: int = typer.Option(5, help="training flights per episode"),
    net: str = typer.Option("weightnet", help="weightnet (NeuroMHE) or fixed (one theta)"),
    logs: Path = typer.Option(None, help="train from the flight logs in this folder (the logs "
                                         "labelled --context) instead of the simulator"),
    holdout: int = typer.Option(1, help="with --logs: logs per context kept for validation"),
    lr: float = typer.Option(1e-4, help="Adam learning rate (paper 1e-4)"),
    max_log_rows: int = max_log_rows_option(),
    max_log_mb: float = max_log_mb_option(),
):
    """Train a NeuroMHE model (Algorithm 1's inner loop) and write OUT/models/<context>.cnmhe
    with its training curve (OUT/models/<context>.curve.png); with --logs, from flight logs
    (force loss against the logs' reference force) plus OUT/models/<context>.logs.json."""
    from cnmhe.learning._train import save_trained, train_contexts
    from cnmhe.world import CONTEXT_NAMES, context_by_name

    try:
        check_output_folder(out, "update")
    except ValueError as exc:
        _fail(str(exc))
    if logs is not None:
        from cnmhe.cli._logs import train_from_log_folder

        with _claim(out, "update"):
            train_from_log_folder(logs, context, out, episodes=episodes, net=net, lr=lr,
                                  holdout=holdout, loss=loss,
                                  config=log_limits(max_log_rows, max_log_mb))
        return
    try:
        names = list(CONTEXT_NAMES) if context == "all" else [context_by_name(context).name]
        cfg = _train_config(loss, episodes, samples, net, lr)
    except ValueError as exc:
        _fail(str(exc))
    total = cfg.max_episodes * cfg.samples
    with _claim(out, "update"), _progress() as bar:
        task = bar.add_task(f"training {', '.join(names)} (first flight compiles)", total=total)
        try:
            results = train_contexts(names, cfg, checkpoint_dir=out / "checkpoints" / context,
                                     resume=resume,
                                     progress=lambda m, d, n: bar.update(task, completed=d,
                                                                         description=m))
        except ValueError as exc:  # a checkpoint that does not fit (--resume)
            _fail(str(exc))
        from cnmhe.report._training import plot_training_curve

        for name, r in results.items():
            path = save_trained(out / "models" / f"{name}.cnmhe", r)
            plot_training_curve(r.curve, out / "models" / f"{name}.curve.png", title=name)
            last = r.curve[-1]["mean_loss"]
            console.print(f"{name}: {len(r.curve)} episodes, final mean loss {last:.4g}, "
                          f"{'converged' if r.converged else 'episode cap reached'}; wrote "
                          f"{path}")


def _selection_config(selector: str | None, alpha: str | None, beta: float):
    """The SelectionConfig of `select`'s --selector (and its older --alpha spelling); a bad
    value fails with exit code 2 and a message on stderr."""
    from cnmhe.contextual import ALPHA_MODES, DEFAULT_SELECTOR, SELECTORS, SelectionConfig

    if alpha is not None and alpha not in ALPHA_MODES:
        _fail(f"--alpha {alpha!r}: allowed {', '.join(ALPHA_MODES)}; or use --selector "
              f"{'|'.join(SELECTORS)}")
    if selector is not None and alpha is not None and selector != alpha:
        _fail(f"--alpha {alpha} contradicts --selector {selector}: --alpha is the older "
              "spelling of --selector paper|fitted, give only one")
    name = selector or alpha or DEFAULT_SELECTOR
    if name not in SELECTORS:
        _fail(f"--selector {name!r}: allowed {', '.join(SELECTORS)} (default "
              f"{DEFAULT_SELECTOR})")
    try:
        return SelectionConfig.from_selector(name, beta=beta)
    except ValueError as exc:
        _fail(f"--beta {beta!r}: {exc}")


@app.command()
def select(
    budget: int = typer.Option(3, help="K, the number of contexts to train"),
    out: Path = typer.Option(Path("runs/bank"), help="bank folder"),
    executor: str = typer.Option("local", help="serial, local (processes) or ray"),
    workers: int = typer.Option(2, help="parallel jobs"),
    full: bool = typer.Option(False, help="train every context (for OneContext and "
                                          "FullContext) and choose K from the full table"),
    seeds: int = typer.Option(2, help="validation seeds per cell of V"),
    loss: str = typer.Option("supervised", help="training loss (see `cnmhe train`)"),
    episodes: int = typer.Option(20, help="most training episodes per context"),
    samples: int = typer.Option(5, help="training flights per episode"),
    beta: float = typer.Option(1.0, help="exploration weight of Eq. 7 (paper 1.0)"),
    selector: str = typer.Option(None, help="paper (Eq. 7, alpha 1e-3), fitted (Eq. 7, alpha "
                                            "fitted to the rows of V; the default) or transfer "
                                            "(a model of all of V, expected coverage gain)"),
    alpha: str = typer.Option(None, help="older spelling of --selector paper|fitted"),
    logs: Path = typer.Option(None, help="select over the contexts of the flight logs in this "
                                         "folder (V by replay) instead of the simulator"),
    holdout: int = typer.Option(1, help="with --logs: logs per context kept for validation"),
    contexts: str = typer.Option(None, help="comma-separated contexts to select over (default "
                                            "the 13, or with --logs every label in the logs)"),
    max_log_rows: int = max_log_rows_option(),
    max_log_mb: float = max_log_mb_option(),
):
    """Contextual NeuroMHE (Algorithm 1): GP-select K contexts, train each, fill V; write the
    bank (models, V.json/csv/png, manifest.json with the selection trace). With --logs the
    contexts are the logs' labels, models are trained on each context's training logs and V is
    the force RMSE on every context's validation logs."""
    from cnmhe.experiments._bankbuild import build_bank
    from cnmhe.runtime import EXECUTORS
    from cnmhe.world import CONTEXT_NAMES, context_by_name

    sel = _selection_config(selector, alpha, beta)
    try:
        check_output_folder(out, "update")
    except ValueError as exc:
        _fail(str(exc))
    if logs is not None:
        from cnmhe.cli._logs import select_from_log_folder

        with _claim(out, "update"):
            select_from_log_folder(logs, budget, out, episodes=episodes, holdout=holdout,
                                   selection=sel, loss=loss, contexts=contexts,
                                   config=log_limits(max_log_rows, max_log_mb))
        return
    try:
        if executor not in EXECUTORS:
            raise ValueError(f"--executor {executor!r}; allowed: {', '.join(EXECUTORS)}")
        names = (list(CONTEXT_NAMES) if contexts is None else
                 [context_by_name(c.strip()).name for c in contexts.split(",") if c.strip()])
        if not 1 <= budget <= len(names):
            raise ValueError(f"--budget {budget} must lie in 1..{len(names)} (the number of "
                             "contexts)")
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")
        cfg = _train_config(loss, episodes, samples, "weightnet")
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
    except ValueError as exc:
        _fail(str(exc))
    import sys

    try:
        with _claim(out, "update"), \
                err_console.status("building the bank ...") as status:
            res = build_bank(out, budget, cfg.as_dict(), full=full, seeds=seeds,
                             executor=executor, workers=workers, selection=sel,
                             command=" ".join(["cnmhe", *sys.argv[1:]]),
                             progress=lambda m: status.update(m), contexts=names)
    except ValueError as exc:
        _fail(str(exc))
    console.print(f"picks ({sel.selector}, K={budget}): "
                  f"{res['selection']['gp']['names'][:budget]}")
    _print_table(res["table"])
    console.print(f"wrote {out}/manifest.json, V.json, V.csv, V.png and models/")


def _print_table(V, extra: dict | None = None) -> None:
    """V with one row per context and one column per model (the best in bold), plus `extra`
    columns (name -> per-context values, e.g. the hand-tuned MHE); force metrics in mN."""
    import numpy as np

    scale, unit = ((1e3, "mN") if V.metric.startswith("force") else
                   (1e3, "mm") if "ape" in V.metric else (1.0, V.metric))
    vals = scale * np.asarray(V.values)
    best = np.nanargmin(vals, axis=0)
    from cnmhe.report import short_name
    from cnmhe.world import CONTEXTS

    sim = {c.name: short_name(c) for c in CONTEXTS}
    wide = len(V.model_names) > 4  # short simulator names keep a wide table on screen
    t = Table(title=f"V \\[{unit}]: columns are models by training context, lower is better")
    t.add_column("context", no_wrap=not wide)
    for m in V.model_names:
        t.add_column(sim.get(m, m) if wide else m, justify="right")
    for name in extra or {}:
        t.add_column(name, justify="right", style="dim")
    for j, c in enumerate(V.context_names):
        cells = [(f"[bold]{v:.3g}[/]" if best[j] == i else f"{v:.3g}")
                 for i, v in enumerate(vals[:, j])]
        cells += [f"{scale * float(col[j]):.3g}" for col in (extra or {}).values()]
        t.add_row(sim.get(c, c) if wide else c, *cells)
    console.print(t)


@app.command()
def table(bank: Path = typer.Argument(..., help="bank folder")):
    """Print the performance table V of a bank and draw it (BANK/V.png)."""
    from cnmhe.contextual import plot_table
    from cnmhe.contextual._bank import load_bank

    try:
        b = load_bank(bank)
    except ValueError as exc:
        _fail(str(exc))
    if b.table is None:
        _fail(f"bank {bank} has no table V")
    _print_table(b.table)
    plot_table(b.table, bank / "V.png")
    console.print(f"best on average (OneContext): {b.table.best_on_average()}; drew {bank}/V.png")
