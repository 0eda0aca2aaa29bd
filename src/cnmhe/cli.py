"""The `cnmhe` command: fly, list contexts and environments (and, as they land, train, select,
table, reproduce and replay)."""

from __future__ import annotations

import time
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Contextual NeuroMHE: wind estimation and control for quadrotors.")
console = Console()


def _fail(msg: str) -> None:
    console.print(f"[bold red]error:[/] {msg}")
    raise typer.Exit(2)


@app.command()
def contexts():
    """List the 13 training contexts of the paper."""
    from cnmhe.world import CONTEXTS

    t = Table(title="training contexts (straight line along +x through one fan's jet)")
    for col in ("index", "name", "direction", "level", "speed at the line [m/s]"):
        t.add_column(col)
    for c in CONTEXTS:
        t.add_row(str(c.index), c.name, c.direction, c.level, f"{c.speed:.2f}")
    console.print(t)


@app.command()
def envs():
    """List the three test environments and their quadrant contexts."""
    from cnmhe.world import CONTEXTS, ENVIRONMENTS

    t = Table(title="test environments (1.5 m x 1.5 m x 1 m)")
    for col in ("env", "fans", "quadrants (x-,y-) (x+,y-) (x+,y+) (x-,y+)"):
        t.add_column(col)
    for e in ENVIRONMENTS:
        quads = ", ".join(CONTEXTS[i].name for i in e.quadrant_contexts)
        t.add_row(str(e.index), e.fans_description, quads)
    console.print(t)


@app.command()
def fly(
    env: int = typer.Option(3, "--env", help="test environment: 1, 2 or 3"),
    trajectory: str = typer.Option("figure8", help="hover, square, figure8 or line"),
    method: str = typer.Option("base", help="base, mhe, neuromhe, one, k, full, random-k, "
                                            "kmedian-k"),
    context: str = typer.Option(None, help="fly in one training context's wind instead of the "
                                           "environment's fans (see `cnmhe contexts`)"),
    corner: int = typer.Option(0, help="hover start corner 0..3"),
    seed: int = typer.Option(0, help="random seed (sensor noise, turbulence, packet loss)"),
    model: Path = typer.Option(None, help="trained model file (mhe, neuromhe)"),
    bank: Path = typer.Option(None, help="model bank folder (one, k, full, random-k, kmedian-k)"),
    vehicle: str = typer.Option("crazyflie21", help="vehicle parameter set"),
    layout: str = typer.Option("x", help="rotor layout: x (Crazyflie) or plus (the paper's "
                                         "printed allocation matrix)"),
    loss: float = typer.Option(0.0, help="radio packet-loss probability per 50 Hz packet"),
    latency: float = typer.Option(0.02, help="radio latency each way, s"),
    out: Path = typer.Option(None, help="output folder (default runs/fly-...)"),
):
    """Fly one simulated flight and write metrics.json, flight.parquet and pictures."""
    from cnmhe.experiments import check_method
    from cnmhe.trajectories import TRAJECTORIES
    from cnmhe.world import context_by_name, environment

    try:
        environment(env)
        if trajectory not in TRAJECTORIES:
            raise ValueError(f"unknown trajectory {trajectory!r}; allowed: "
                             f"{', '.join(TRAJECTORIES)}")
        check_method(method)
        if context is not None:
            context_by_name(context)
        if seed < 0:
            raise ValueError(f"--seed must be >= 0, got {seed}")
    except ValueError as exc:
        _fail(str(exc))

    from cnmhe.experiments._fly import fly as fly_one
    from cnmhe.experiments._fly import write_flight
    from cnmhe.experiments._resolve import resolve_method
    from cnmhe.sim import environment_scenario, training_scenario

    try:
        from cnmhe.world import environment as _env

        m = resolve_method(method, model=model, bank=bank, env=_env(env))
        from cnmhe.dynamics import vehicle as get_vehicle
        from cnmhe.experiments._fly import loop_config

        params = get_vehicle(vehicle, layout)
        cfg = loop_config(m, params=params, loss_prob=loss, uplink_latency_s=latency,
                          downlink_latency_s=latency)
        if trajectory == "line":
            sc = training_scenario(context or "no_wind", params=params)
        else:
            sc = environment_scenario(env, trajectory, corner=corner, context=context,
                                      params=params)
    except ValueError as exc:
        _fail(str(exc))
    out = out or Path("runs") / f"fly-env{env}-{trajectory}-{method}-s{seed}"
    t0 = time.perf_counter()
    with _progress() as bar:
        task = bar.add_task(f"{trajectory} in env {env} ({method}; the first chunk compiles)",
                            total=int(sc.ref_p.shape[0]))
        result = fly_one(m, sc, seed, cfg=cfg,
                         progress=lambda done, total: bar.update(task, completed=done))
    wall = time.perf_counter() - t0
    meta = {"env": env, "trajectory": trajectory, "method": method, "context": context,
            "seed": seed, "corner": corner, "vehicle": vehicle, "layout": layout,
            "loss_prob": loss, "latency_s": latency, "wall_s": round(wall, 3)}
    title = f"env {env}, {trajectory}, {method}" + (f", {context}" if context else "")
    field = sc.field
    fans = [(field.fans.position_w[i], field.fans.direction_w[i]) for i in range(field.n_fans)
            if float(field.fans.outlet_speed[i]) > 0]
    metrics = write_flight(result, out, meta, fans=fans,
                           bounds=(sc.bounds_lo, sc.bounds_hi), title=title)
    _print_metrics(metrics, out)


@app.command()
def evaluate(
    method: str = typer.Option("base", help="method to evaluate"),
    seeds: int = typer.Option(5, help="seeds per cell (hover: per corner)"),
    envs: str = typer.Option("1,2,3", help="comma-separated environments"),
    model: Path = typer.Option(None, help="trained model file (mhe, neuromhe)"),
    bank: Path = typer.Option(None, help="model bank folder"),
    out: Path = typer.Option(Path("runs/evaluate"), help="output folder"),
):
    """Fly a method over environments x {hover (4 corners), square, figure-8} x seeds and write
    rows.json and table.md (RMSE APE and max APE, mean and 95 % interval over seeds)."""
    import json

    from cnmhe.experiments._grid import evaluate as run_grid
    from cnmhe.experiments._grid import format_table, grid_flights, summarize
    from cnmhe.experiments._resolve import resolve_method
    from cnmhe.world import environment

    try:
        env_list = [int(x) for x in envs.split(",") if x.strip()]
        for e in env_list:
            environment(e)
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")
        m = resolve_method(method, model=model, bank=bank)
    except ValueError as exc:
        _fail(str(exc))
    flights = grid_flights(env_list, seeds=range(seeds))
    with _progress() as bar:
        task = bar.add_task(f"{method}: {len(flights)} flights", total=len(flights))
        rows, _ = run_grid(m, flights, progress=lambda d, n: bar.update(task, completed=d))
    out.mkdir(parents=True, exist_ok=True)
    tables = "\n\n".join([
        format_table(summarize(rows, "rmse_ape"), f"RMSE APE [m], {method}, {seeds} seeds"),
        format_table(summarize(rows, "max_ape"), f"max APE [m], {method}, {seeds} seeds")])
    (out / "rows.json").write_text(json.dumps(rows, indent=1))
    (out / "table.md").write_text(tables + "\n")
    console.print(tables)
    console.print(f"wrote {out}/rows.json and table.md")


@app.command()
def replay(
    logs: list[Path] = typer.Argument(None, help="flight logs in the schema (.parquet, or .csv "
                                                 "with its .meta.json sidecar)"),
    model: Path = typer.Option(None, help="trained model file: replay its NeuroMHE too"),
    bank: Path = typer.Option(None, help="model bank folder (not available yet)"),
    example: bool = typer.Option(False, "--example", help="replay the example logs shipped "
                                                          "with the package"),
    out: Path = typer.Option(Path("runs/replay"), help="output folder"),
):
    """Run the disturbance estimators causally on flight logs (the disturbance EKF and the
    hand-tuned fixed-weight MHE, plus --model's NeuroMHE) and write per-log estimates
    (Parquet), summary.json / summary.md (force RMSE per flight and context) and plots."""
    import warnings

    from cnmhe.experiments._replay_logs import read_logs, replay_logs
    from cnmhe.experiments._replay_models import (
        baseline_estimators,
        common_vehicle,
        example_log_paths,
        model_estimator,
    )
    from cnmhe.io import LogValidationError

    paths = list(logs or [])
    if example:
        paths += example_log_paths()
    try:
        if not paths:
            raise ValueError("give one or more LOG files, or --example")
        if model is not None and bank is not None:
            raise ValueError("give --model or --bank, not both")
        if bank is not None:
            raise ValueError("--bank is not available yet in this build; use --model FILE")
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            flight_logs = read_logs(paths)
        vehicle = common_vehicle(flight_logs)
        ests = baseline_estimators(vehicle)
        if model is not None:
            name, est = model_estimator(model, vehicle)
            ests[name] = est
    except LogValidationError as exc:
        _fail(str(exc))
    except (ValueError, FileNotFoundError) as exc:
        _fail(str(exc))
    for w in caught:
        console.print(f"[yellow]warning:[/] {w.message}")
    t0 = time.perf_counter()
    with console.status(f"replaying {len(paths)} log(s) through {', '.join(ests)} "
                        "(the first run compiles)"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the replay's warnings are in the result, printed below
        result = replay_logs(paths, ests, out, logs=flight_logs)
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
        cells = [("-" if s["mean"] is None else
                  f"{1e3 * s['mean']:.2f} [{1e3 * s['lo']:.2f}, {1e3 * s['hi']:.2f}]")
                 for s in (stats[n] for n in result.estimators)]
        t.add_row(label, str(stats[result.estimators[0]]["n"]), *cells)
    console.print(t)
    for f in result.flights:
        for w in f["warnings"]:
            console.print(f"[yellow]{f['name']}:[/] {w}")
    console.print(f"wrote {out}/summary.json, summary.md, rmse.png and {len(result.flights)} "
                  "estimate file(s)")


def _train_config(loss: str, episodes: int, samples: int, net: str):
    from cnmhe.learning._losses import LossConfig
    from cnmhe.learning._train import TrainConfig

    return TrainConfig(max_episodes=episodes, samples=samples, net=net,
                       loss=LossConfig(kind=loss))


@app.command()
def train(
    context: str = typer.Option(..., help="context to train on (see `cnmhe contexts`); 'all' "
                                          "trains every context at once"),
    out: Path = typer.Option(Path("runs/bank"), help="bank folder: models go to OUT/models"),
    resume: bool = typer.Option(False, help="continue from OUT/checkpoints"),
    loss: str = typer.Option("supervised", help="paper (Eq. 8 vs reference), blend (0.6 ref + "
                                                "0.4 measurement) or supervised (true force)"),
    episodes: int = typer.Option(20, help="most episodes (each = the context's 5 flights)"),
    samples: int = typer.Option(5, help="training flights per episode"),
    net: str = typer.Option("weightnet", help="weightnet (NeuroMHE) or fixed (one theta)"),
):
    """Train a NeuroMHE model (Algorithm 1's inner loop) and write OUT/models/<context>.cnmhe
    with its training curve (OUT/models/<context>.curve.png)."""
    from cnmhe.learning._train import save_trained, train_contexts
    from cnmhe.world import CONTEXT_NAMES, context_by_name

    try:
        names = list(CONTEXT_NAMES) if context == "all" else [context_by_name(context).name]
        cfg = _train_config(loss, episodes, samples, net)
    except ValueError as exc:
        _fail(str(exc))
    total = cfg.max_episodes * cfg.samples
    with _progress() as bar:
        task = bar.add_task(f"training {', '.join(names)} (first flight compiles)", total=total)
        results = train_contexts(names, cfg, checkpoint_dir=out / "checkpoints" / context,
                                 resume=resume,
                                 progress=lambda m, d, n: bar.update(task, completed=d,
                                                                     description=m))
    from cnmhe.report._training import plot_training_curve

    for name, r in results.items():
        path = save_trained(out / "models" / f"{name}.cnmhe", r)
        plot_training_curve(r.curve, out / "models" / f"{name}.curve.png", title=name)
        last = r.curve[-1]["mean_loss"]
        console.print(f"{name}: {len(r.curve)} episodes, final mean loss {last:.4g}, "
                      f"{'converged' if r.converged else 'episode cap reached'}; wrote {path}")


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
    alpha: str = typer.Option("paper", help="gap slope: paper (1e-3) or fitted"),
):
    """Contextual NeuroMHE (Algorithm 1): GP-select K contexts, train each, fill V; write the
    bank (models, V.json/csv/png, manifest.json with the selection trace)."""
    from cnmhe.contextual import SelectionConfig
    from cnmhe.experiments import EXECUTORS
    from cnmhe.experiments._bankbuild import build_bank

    try:
        if executor not in EXECUTORS:
            raise ValueError(f"--executor {executor!r}; allowed: {', '.join(EXECUTORS)}")
        cfg = _train_config(loss, episodes, samples, "weightnet")
        sel = SelectionConfig(beta=beta, alpha_mode=alpha)
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
    except ValueError as exc:
        _fail(str(exc))
    import sys

    try:
        with console.status("building the bank ...") as status:
            res = build_bank(out, budget, cfg.as_dict(), full=full, seeds=seeds,
                             executor=executor, workers=workers, selection=sel,
                             command=" ".join(["cnmhe", *sys.argv[1:]]),
                             progress=lambda m: status.update(m))
    except ValueError as exc:
        _fail(str(exc))
    console.print(f"GP picks (K={budget}): {res['selection']['gp']['names'][:budget]}")
    _print_table(res["table"])
    console.print(f"wrote {out}/manifest.json, V.json, V.csv, V.png and models/")


def _print_table(V) -> None:
    import numpy as np

    from cnmhe.report import short_name
    from cnmhe.world import CONTEXTS

    t = Table(title=f"V: {V.metric} (rows: models by training context; lower is better)")
    t.add_column("model")
    for c in V.context_names:
        t.add_column(short_name(CONTEXTS[[x.name for x in CONTEXTS].index(c)]), justify="right")
    vals = np.asarray(V.values)
    best = np.nanargmin(vals, axis=0)
    for i, m in enumerate(V.model_names):
        cells = [(f"[bold]{v:.4f}[/]" if best[j] == i else f"{v:.4f}")
                 for j, v in enumerate(vals[i])]
        t.add_row(m, *cells)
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


@app.command()
def reproduce(
    quick: bool = typer.Option(False, help="shorter training and fewer seeds (same methods, "
                                           "same grid)"),
    out: Path = typer.Option(Path("runs/reproduce"), help="output folder"),
    executor: str = typer.Option("local", help="serial, local (processes) or ray"),
    workers: int = typer.Option(2, help="parallel jobs"),
    seeds: int = typer.Option(None, help="flight seeds per cell (default 5, quick 2)"),
):
    """The paper's evaluation in simulation: train, select K = 3, fly every method x
    environment x trajectory x seed, write report.md / report.html with Table I and figures."""
    from cnmhe.experiments import EXECUTORS
    from cnmhe.experiments._reproduce import reproduce as run

    if executor not in EXECUTORS:
        _fail(f"--executor {executor!r}; allowed: {', '.join(EXECUTORS)}")
    if seeds is not None and seeds < 2:
        _fail(f"--seeds must be >= 2 (an interval needs two), got {seeds}")
    t0 = time.perf_counter()
    with _progress() as bar:
        task = bar.add_task("reproduce", total=None)

        def say(msg):
            bar.update(task, description=msg)
            console.log(msg)

        def flights(desc, done, total):
            bar.update(task, completed=done, total=total)

        try:
            run(out, quick=quick, seeds=seeds, executor=executor, workers=workers, say=say,
                bar=flights)
        except ValueError as exc:
            _fail(str(exc))
    console.print(f"done in {time.perf_counter() - t0:.0f} s: report at {out}/report.md and "
                  f"{out}/report.html")


@app.command()
def recognition(
    bank: Path = typer.Argument(..., help="bank folder (with V and the fitted recogniser)"),
    out: Path = typer.Option(Path("runs/recognition"), help="output folder"),
    seeds: int = typer.Option(2, help="held-out flights per context"),
):
    """Confusion matrix of the online recogniser on held-out training flights of every context
    (in-jet frames): OUT/recognition.json and OUT/recognition.png."""
    import numpy as np

    from cnmhe.experiments._recognition import recognition_study

    out.mkdir(parents=True, exist_ok=True)
    try:
        with console.status("flying held-out flights of every context ..."):
            res = recognition_study(bank, out, seeds=seeds)
    except ValueError as exc:
        _fail(str(exc))
    C = np.asarray(res["confusion"])
    per = np.diag(C) / np.maximum(C.sum(1), 1)
    for name, acc in zip(res["labels"], per, strict=True):
        console.print(f"{name:22s} {100 * acc:5.1f} % recognised")
    console.print(f"overall {100 * res['accuracy']:.1f} %; wrote {out}/recognition.json, .png")


def _progress():
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), TimeRemainingColumn(), console=console)


def _print_metrics(metrics: dict, out: Path) -> None:
    if metrics["crashed"]:
        console.print(f"[bold red]CRASHED[/] at t = {metrics['crash_time_s']:.2f} s")
    else:
        line = (f"RMSE APE {metrics['rmse_ape']:.4f} m, max APE {metrics['max_ape']:.4f} m, "
                f"{metrics['duration_s']:.1f} s flown")
        if metrics.get("force_rmse") is not None:
            line += f", force RMSE {1e3 * metrics['force_rmse']:.2f} mN"
        console.print(line)
    console.print(f"wrote {out}/metrics.json, flight.parquet, path3d.png, ape.png")


def main():  # pragma: no cover
    app()


if __name__ == "__main__":  # pragma: no cover
    app()

__all__ = ["app"]
