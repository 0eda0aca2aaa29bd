"""Simulator commands: contexts, envs, fly, evaluate, reproduce and recognition."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import typer
from rich.table import Table

from cnmhe.cli._app import _fail, _progress, _warn, app, console, err_console
from cnmhe.cli._options import (
    Executor,
    Layout,
    MethodChoice,
    PrecisionChoice,
    TrajectoryChoice,
    Vehicle,
    lab_option,
    precision_option,
    read_lab,
)
from cnmhe.cli._outdir import check_output_folder
from cnmhe.cli._outdir import claim as _claim
from cnmhe.contextual import load_bank
from cnmhe.dynamics import vehicle as get_vehicle
from cnmhe.experiments import (
    evaluate_grid,
    fly_one,
    format_table,
    grid_flights,
    loop_config,
    plan_reproduction,
    recognition_study,
    reproduce_run,
    resolve_method,
    summarize,
    write_flight,
)
from cnmhe.io import atomic_write_text
from cnmhe.sim import environment_scenario, training_scenario
from cnmhe.world import write_lab

FORCE = typer.Option(False, "--force", help="replace OUT if it already holds a run's files")


LAB = lab_option()
PRECISION = precision_option()


@app.command("contexts")
def contexts_command(lab: Path = LAB):
    """List the 13 training contexts (of the paper's lab, or of --lab FILE)."""
    try:
        lab_ = read_lab(lab)
    except ValueError as exc:
        _fail(str(exc))
    t = Table(title=f"training contexts of lab {lab_.name!r} (straight line through one fan's "
                    "jet)")
    for col in ("index", "name", "direction", "level", "speed at the line [m/s]"):
        t.add_column(col)
    for c in lab_.contexts:
        t.add_row(str(c.index), c.name, c.direction, c.level, f"{c.speed:.2f}")
    console.print(t)


@app.command("envs")
def envs_command(
    lab: Path = LAB,
    write_lab_to: Path = typer.Option(None, "--write-lab", help="write the lab (the paper's, "
                                                                 "or --lab's) to this TOML "
                                                                 "file to start your own"),
    force: bool = typer.Option(False, "--force", help="replace the --write-lab file if it "
                                                      "exists"),
):
    """List the test environments and their quadrant contexts (of the paper's lab, or of
    --lab FILE); with --write-lab FILE, write the lab as a TOML file instead."""
    try:
        lab_ = read_lab(lab)
        if write_lab_to is not None:
            if write_lab_to.exists() and not force:
                raise ValueError(f"--write-lab {write_lab_to} exists; pass --force to replace "
                                 "it or give another file")
            if not write_lab_to.parent.is_dir():
                raise ValueError(f"--write-lab {write_lab_to}: folder {write_lab_to.parent} "
                                 "does not exist; create it first")
    except ValueError as exc:
        _fail(str(exc))
    if write_lab_to is not None:
        write_lab(lab_, write_lab_to)
        console.print(f"wrote lab {lab_.name!r} to {write_lab_to} (edit it, then pass "
                      f"--lab {write_lab_to})")
        return
    t = Table(title=f"test environments of lab {lab_.name!r}")
    for col in ("env", "space lo..hi [m]", "fans",
                "quadrants (x-,y-) (x+,y-) (x+,y+) (x-,y+)"):
        t.add_column(col)
    for e in lab_.environments:
        quads = ", ".join(lab_.contexts[i].name for i in e.quadrant_contexts)
        space = f"{list(e.bounds_lo)}..{list(e.bounds_hi)}"
        t.add_row(str(e.index), space, e.description, quads)
    console.print(t)


@app.command("fly")
def fly_command(
    env: int = typer.Option(3, "--env", help="test environment: 1, 2 or 3"),
    trajectory: TrajectoryChoice = typer.Option(TrajectoryChoice.figure8, help="reference path"),
    method: MethodChoice = typer.Option(MethodChoice.base, help="base (EKF + Lee), mhe, "
                                                                "neuromhe (--model), or a bank's "
                                                                "one, k, full, random-k, "
                                                                "kmedian-k (--bank)"),
    context: str = typer.Option(None, help="fly in one training context's wind instead of the "
                                           "environment's fans (see `cnmhe contexts`)"),
    corner: int = typer.Option(0, help="hover start corner 0..3"),
    seed: int = typer.Option(0, help="random seed (sensor noise, turbulence, packet loss)"),
    model: Path = typer.Option(None, help="trained model file (mhe, neuromhe)"),
    bank: Path = typer.Option(None, help="model bank folder (one, k, full, random-k, kmedian-k)"),
    vehicle: Vehicle = typer.Option(Vehicle.crazyflie21, help="vehicle parameter set"),
    layout: Layout = typer.Option(Layout.x, help="rotor layout: x (Crazyflie) or plus (the "
                                                 "paper's printed allocation matrix)"),
    packet_loss: float = typer.Option(None, "--packet-loss", help="radio packet-loss "
                                                                  "probability per 50 Hz packet "
                                                                  "(default: the lab's)"),
    latency: float = typer.Option(0.02, help="radio latency each way, s (whole 20 ms frames, "
                                             "at most 1.28 s; beyond 0.1 s the flight is "
                                             "flagged)"),
    out: Path = typer.Option(None, help="output folder (default runs/fly-...)"),
    precision: PrecisionChoice = PRECISION,
    lab: Path = LAB,
    force: bool = FORCE,
):
    """Fly one simulated flight and write metrics.json, flight.parquet and pictures."""
    traj, name = trajectory.value, method.value
    try:
        lab_ = read_lab(lab)
        env_ = lab_.environment(env)
        if context is not None:
            lab_.context_by_name(context)
        if seed < 0:
            raise ValueError(f"--seed must be >= 0, got {seed}")
        if packet_loss is None:
            packet_loss = lab_.sensing.link_loss
        if not 0.0 <= packet_loss < 1.0:
            raise ValueError(f"--packet-loss {packet_loss}: a probability lies in [0, 1)")
        if not latency >= 0.0:
            raise ValueError(f"--latency {latency}: give a latency >= 0 s")
        out = out or Path("runs") / f"fly-env{env}-{traj}-{name}-s{seed}"
        check_output_folder(out, "replace", force=force)
        m = resolve_method(name, model=model, bank=bank, env=env_, lab=lab_)
        params = get_vehicle(vehicle.value, layout.value)
        cfg = loop_config(m, lab_, params=params, loss_prob=packet_loss,
                          uplink_latency_s=latency, downlink_latency_s=latency,
                          precision=precision.value)
        if traj == "line":
            sc = training_scenario(context or "no_wind", params=params, lab=lab_)
        else:
            sc = environment_scenario(env, traj, corner=corner, context=context, params=params,
                                      lab=lab_)
    except ValueError as exc:
        _fail(str(exc))
    t0 = time.perf_counter()
    with _claim(out, "replace", force) as dest:
        with _progress() as bar:
            task = bar.add_task(f"{traj} in env {env} ({name}; the first chunk compiles)",
                                total=int(sc.ref_p.shape[0]))
            result = fly_one(m, sc, seed, cfg=cfg,
                             progress=lambda done, total: bar.update(task, completed=done))
        wall = time.perf_counter() - t0
        meta = {"env": env, "trajectory": traj, "method": name, "context": context,
                "seed": seed, "corner": corner, "vehicle": vehicle.value, "layout": layout.value,
                "loss_prob": packet_loss, "latency_s": latency, "lab": lab_.name,
                "precision": precision.value,
                "lab_source": lab_.source, "wall_s": round(wall, 3)}
        title = f"env {env}, {traj}, {name}" + (f", {context}" if context else "")
        field = sc.field
        fans = [(field.fans.position_w[i], field.fans.direction_w[i])
                for i in range(field.n_fans) if float(field.fans.outlet_speed[i]) > 0]
        metrics = write_flight(result, dest, meta, fans=fans,
                               bounds=(sc.bounds_lo, sc.bounds_hi), title=title, lab=lab_)
    _print_metrics(metrics, out)


@app.command("evaluate")
def evaluate_command(
    method: MethodChoice = typer.Option(MethodChoice.base, help="method to evaluate"),
    seeds: int = typer.Option(5, help="seeds per cell (hover: per corner)"),
    envs: str = typer.Option("1,2,3", help="comma-separated environments"),
    model: Path = typer.Option(None, help="trained model file (mhe, neuromhe)"),
    bank: Path = typer.Option(None, help="model bank folder"),
    out: Path = typer.Option(Path("runs/evaluate"), help="output folder"),
    precision: PrecisionChoice = PRECISION,
    lab: Path = LAB,
    force: bool = FORCE,
):
    """Fly a method over environments x {hover (4 corners), square, figure-8} x seeds and write
    rows.json and table.md (RMSE APE and max APE, mean and 95 % interval over seeds)."""
    try:
        lab_ = read_lab(lab)
        env_list = [int(x) for x in envs.split(",") if x.strip()]
        for e in env_list:
            lab_.environment(e)
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")
        m = resolve_method(method.value, model=model, bank=bank, lab=lab_)
        check_output_folder(out, "replace", force=force)
    except ValueError as exc:
        _fail(str(exc))
    flights = grid_flights(env_list, seeds=range(seeds))
    with _claim(out, "replace", force) as dest:
        with _progress() as bar:
            task = bar.add_task(f"{m.name}: {len(flights)} flights", total=len(flights))
            cfg = loop_config(m, lab_, precision=precision.value)
            rows, _ = evaluate_grid(m, flights, lab=lab_, cfg=cfg,
                                    progress=lambda d, n: bar.update(task, completed=d))
        tables = "\n\n".join([
            format_table(summarize(rows, "rmse_ape"), f"RMSE APE [m], {m.name}, {seeds} seeds"),
            format_table(summarize(rows, "max_ape"), f"max APE [m], {m.name}, {seeds} seeds")])

        atomic_write_text(dest / "rows.json", json.dumps(rows, indent=1))
        atomic_write_text(dest / "table.md", tables + "\n")
    console.print(tables)
    console.print(f"wrote {out}/rows.json and table.md")


@app.command("reproduce")
def reproduce_command(
    quick: bool = typer.Option(False, help="shorter training and fewer seeds (same methods, "
                                           "same grid)"),
    out: Path = typer.Option(Path("runs/reproduce"), help="output folder"),
    executor: Executor = typer.Option(Executor.local, help="serial, local (processes) or ray"),
    workers: int = typer.Option(2, help="parallel jobs"),
    seeds: int = typer.Option(None, help="flight seeds per cell (default 5, quick 3)"),
    contexts: str = typer.Option(None, help="comma-separated training contexts (default the "
                                            "13; fewer for a small trial run)"),
    envs: str = typer.Option(None, help="comma-separated test environments (default 1,2,3)"),
    trajectories: str = typer.Option(None, help="comma-separated test paths (default hover, "
                                                "square, figure8)"),
    episodes: int = typer.Option(None, help="most training episodes (default 20, quick 3)"),
    samples: int = typer.Option(None, help="training flights per episode (default 5, quick 2)"),
    windows: int = typer.Option(None, help="closed-loop training on the first N 2 s windows "
                                           "of each route only (a trial run; default the whole "
                                           "route)"),
    budget: int = typer.Option(3, help="K of the contextual bank (the paper's 3)"),
    lab: Path = LAB,
):
    """The paper's evaluation in simulation: train, select K = 3, fly every method x
    environment x trajectory x seed, write report.md / report.html with Table I and figures.
    A run into an existing OUT reuses what matches (the bank when its settings do)."""
    overrides: dict = {"budget": budget}
    try:
        lab_ = read_lab(lab)
        if seeds is not None and seeds < 2:
            raise ValueError(f"--seeds must be >= 2 (3 or more give intervals), got {seeds}")
        if contexts is not None:
            overrides["contexts"] = [lab_.context_by_name(c.strip()).name
                                     for c in contexts.split(",") if c.strip()]
        if envs is not None:
            overrides["envs"] = [lab_.environment(int(e)).index
                                 for e in envs.split(",") if e.strip()]
        if trajectories is not None:
            overrides["trajectories"] = [t.strip() for t in trajectories.split(",") if t.strip()]
            bad = [t for t in overrides["trajectories"] if t not in ("hover", "square", "figure8")]
            if bad:
                raise ValueError(f"--trajectories {bad[0]!r}; allowed: hover, square, figure8")
        for flag, value in (("episodes", episodes), ("samples", samples),
                            ("windows", windows)):
            if value is not None:
                if value < 1:
                    raise ValueError(f"--{flag} must be >= 1, got {value}")
                overrides[flag] = value
        plan_reproduction(quick, seeds, lab=lab_, **overrides)
        check_output_folder(out, "update")
    except ValueError as exc:
        _fail(str(exc).replace("reproduce: budget", "--budget"))
    t0 = time.perf_counter()
    with _claim(out, "update"), _progress() as bar:
        task = bar.add_task("reproduce", total=None)

        def say(msg):
            bar.update(task, description=msg)
            bar.console.log(msg)

        def flights(desc, done, total):
            bar.update(task, completed=done, total=total)

        try:
            reproduce_run(out, quick=quick, seeds=seeds, executor=executor.value,
                          workers=workers, say=say, bar=flights, lab=lab_, **overrides)
        except ValueError as exc:
            _fail(str(exc))
    console.print(f"done in {time.perf_counter() - t0:.0f} s: report at {out}/report.md and "
                  f"{out}/report.html")


@app.command("recognition")
def recognition_command(
    bank: Path = typer.Argument(..., help="bank folder (with V and the fitted recogniser)"),
    out: Path = typer.Option(Path("runs/recognition"), help="output folder"),
    seeds: int = typer.Option(2, help="held-out flights per context"),
    lab: Path = LAB,
    force: bool = FORCE,
):
    """Confusion matrix of the online recogniser on held-out training flights of every context
    (in-jet frames): OUT/recognition.json and OUT/recognition.png."""
    try:
        lab_ = read_lab(lab)
        if seeds < 1:
            raise ValueError(f"--seeds must be >= 1, got {seeds}")

        load_bank(bank)
        check_output_folder(out, "replace", force=force)
    except ValueError as exc:
        _fail(str(exc))
    with _claim(out, "replace", force) as dest:
        try:
            with err_console.status("flying held-out flights of every context ..."):
                res = recognition_study(bank, dest, seeds=seeds, lab=lab_)
        except ValueError as exc:
            _fail(str(exc))
    C = np.asarray(res["confusion"])
    per = np.diag(C) / np.maximum(C.sum(1), 1)
    for name, acc in zip(res["labels"], per, strict=True):
        console.print(f"{name:22s} {100 * acc:5.1f} % recognised")
    console.print(f"overall {100 * res['accuracy']:.1f} %; wrote {out}/recognition.json, .png")


def _print_metrics(metrics: dict, out: Path) -> None:
    if metrics["crashed"]:
        console.print(f"[bold red]CRASHED[/] at t = {metrics['crash_time_s']:.2f} s")
    else:
        line = (f"RMSE APE {metrics['rmse_ape']:.4f} m, max APE {metrics['max_ape']:.4f} m, "
                f"{metrics['duration_s']:.1f} s flown")
        if metrics.get("force_rmse") is not None:
            line += f", force RMSE {1e3 * metrics['force_rmse']:.2f} mN"
        console.print(line)
    for w in metrics.get("warnings", []):  # a latency beyond the design one, for example
        _warn(w)
    console.print(f"wrote {out}/metrics.json, flight.parquet, path3d.png, ape.png")
