"""Hardware commands: `cnmhe hw check` and `cnmhe hw fly`, over a real Crazyflie (cflib) or the
simulated one (--uri sim://). docs/hardware.md is the guide."""

from __future__ import annotations

import math
import time
from enum import StrEnum
from pathlib import Path

import typer
from rich.table import Table

from cnmhe.cli._app import _fail, _warn, app, console, err_console
from cnmhe.cli._options import TrajectoryChoice, Vehicle, lab_option, read_lab
from cnmhe.cli._outdir import check_output_folder
from cnmhe.cli._outdir import claim as _claim
from cnmhe.dynamics import vehicle as get_vehicle
from cnmhe.experiments import loop_config, resolve_method
from cnmhe.hardware import (
    KEYS_HELP,
    SIM_SCHEME,
    CflibLink,
    FlightRefused,
    FrameStatus,
    MocapSpec,
    Safety,
    SimCrazyflie,
    TerminalKeys,
    fly_over_link,
    uri_scheme,
    wait_first_state,
)
from cnmhe.hardware._write import write_link_flight
from cnmhe.sim import MAX_LATENCY_FRAMES, environment_scenario, training_scenario

hw_app = typer.Typer(no_args_is_help=True, help="Fly a Crazyflie over its radio (cflib), or "
                                                "the simulated one (--uri sim://).")
app.add_typer(hw_app, name="hw")

URI = typer.Option(..., "--uri", help="sim:// (the simulated Crazyflie) or a cflib URI, e.g. "
                                      "radio://0/80/2M/E7E7E7E7E7")
LAB = lab_option()
MOCAP = typer.Option(None, "--mocap", help="position from a motion-capture system, "
                                           "TYPE:HOST[:BODY] (e.g. vicon:192.168.1.10:cf1; "
                                           "BODY default cf), sent to the Crazyflie's "
                                           "estimator; a real Crazyflie only")
LATENCY = typer.Option(None, "--latency", help="sim:// only: the simulated radio's latency "
                                               "each way, s (whole 20 ms frames; default "
                                               "0.02)")
PACKET_LOSS = typer.Option(None, "--packet-loss", help="sim:// only: the simulated radio's "
                                                       "packet-loss probability (default: "
                                                       "the lab's)")


class LinkMethod(StrEnum):
    """The methods that fly over a link (not the oracle `full`: a real flight has no truth)."""

    base = "base"
    mhe = "mhe"
    neuromhe = "neuromhe"
    one = "one"
    k = "k"


class SetpointChoice(StrEnum):
    """What the loop sends: full-state setpoints (the on-board controller flies) or the
    attitude and thrust of this project's Lee controller run off board."""

    full_state = "full-state"
    attitude = "attitude"


def _radio(uri: str, latency: float | None, packet_loss: float | None, mocap: str | None
           ) -> tuple[dict, MocapSpec | None]:
    """The loop_config arguments of the simulated radio and the motion-capture source, checked
    (ValueError naming the option)."""
    sim = uri_scheme(uri) == SIM_SCHEME
    if not sim and (latency is not None or packet_loss is not None):
        raise ValueError(f"--latency and --packet-loss set the simulated Crazyflie's radio "
                         f"(--uri sim://); {uri} flies over its own radio")
    spec = MocapSpec.parse(mocap) if mocap is not None else None
    if sim and spec is not None:
        raise ValueError("--mocap feeds a real Crazyflie's estimator; the simulated one "
                         "(sim://) senses as the lab says")
    kw: dict = {}
    if latency is not None:
        cap = MAX_LATENCY_FRAMES * 0.02
        if not (math.isfinite(latency) and 0.0 <= latency <= cap):
            raise ValueError(f"--latency {latency}: give a latency in [0, {cap:.2f}] s each way")
        kw.update(uplink_latency_s=latency, downlink_latency_s=latency)
    if packet_loss is not None:
        if not (math.isfinite(packet_loss) and 0.0 <= packet_loss < 1.0):
            raise ValueError(f"--packet-loss {packet_loss}: a probability lies in [0, 1)")
        kw["loss_prob"] = packet_loss
    return kw, spec


def _open(uri: str, cfg, sc, seed: int, params, mocap: MocapSpec | None = None):
    if uri_scheme(uri) == SIM_SCHEME:
        return SimCrazyflie(cfg, sc, seed=seed, uri=uri)
    return CflibLink(uri, params, frame_dt=float(cfg.frame_dt), mocap=mocap)


@hw_app.command("check")
def check_command(uri: str = URI, lab: Path = LAB, mocap: str = MOCAP,
                  latency: float = LATENCY, packet_loss: float = PACKET_LOSS):
    """Connect, read the log table of contents, the decks (or the motion-capture body), the
    estimator and the battery, and say what is missing for a flight (exit code 1 when
    something is)."""
    try:
        radio, spec = _radio(uri, latency, packet_loss, mocap)
        lab_ = read_lab(lab)
        m = resolve_method("base", lab=lab_)
        cfg = loop_config(m, lab_, **radio)
        sc = environment_scenario(3, "hover", lab=lab_)
        link = _open(uri, cfg, sc, 0, get_vehicle("crazyflie21"), spec)
        link.connect()
    except (ValueError, ImportError, ConnectionError) as exc:
        _fail(str(exc))
    try:
        try:
            wait_first_state(link, timeout_s=2.0)
            streaming = (True, "state packets arriving")
        except FlightRefused as exc:
            streaming = (False, str(exc))
        items = [*link.check(), ("state stream", *streaming)]
    finally:
        link.close()
    t = Table(title=f"{uri}")
    for col in ("item", "ok", "detail"):
        t.add_column(col)
    for name, ok, detail in items:
        t.add_row(name, "[green]yes[/]" if ok else "[red]no[/]", detail)
    console.print(t)
    bad = [name for name, ok, _ in items if not ok]
    if bad:
        err_console.print(f"[bold red]missing:[/] {', '.join(bad)} (docs/hardware.md)")
        raise typer.Exit(1)
    console.print("ready to fly")


@hw_app.command("fly")
def fly_command(
    uri: str = URI,
    env: int = typer.Option(3, "--env", help="test environment (its flight space is the "
                                             "geofence): 1, 2 or 3"),
    trajectory: TrajectoryChoice = typer.Option(TrajectoryChoice.figure8, help="reference path"),
    method: LinkMethod = typer.Option(LinkMethod.base, help="base (EKF + Lee), mhe, neuromhe "
                                                            "(--model), or a bank's one, k "
                                                            "(--bank)"),
    model: Path = typer.Option(None, help="trained model file (mhe, neuromhe)"),
    bank: Path = typer.Option(None, help="model bank folder (one, k)"),
    context: str = typer.Option(None, help="the training context the fans are set to: the "
                                           "log's label (sim://: that context's wind, as "
                                           "`cnmhe fly --context`)"),
    corner: int = typer.Option(0, help="hover start corner 0..3"),
    seed: int = typer.Option(0, help="sim:// only: the seed (the same as `cnmhe fly --seed`)"),
    vehicle: Vehicle = typer.Option(Vehicle.crazyflie21, help="vehicle parameter set"),
    min_battery: float = typer.Option(3.7, "--min-battery", help="refuse to take off below "
                                                                 "this battery voltage, V"),
    fence_margin: float = typer.Option(0.3, "--fence-margin", help="geofence: the flight "
                                                                   "space plus this, m"),
    max_tilt: float = typer.Option(60.0, "--max-tilt", help="stop the motors beyond this "
                                                            "tilt, degrees"),
    setpoint: SetpointChoice = typer.Option(SetpointChoice.full_state, "--setpoint",
                                            help="full-state (the on-board controller flies "
                                                 "the reference, the estimate in its "
                                                 "feed-forward) or attitude (this project's "
                                                 "Lee controller off board: roll, pitch, yaw "
                                                 "rate, thrust)"),
    mocap: str = MOCAP,
    latency: float = LATENCY,
    packet_loss: float = PACKET_LOSS,
    out: Path = typer.Option(None, help="output folder (default runs/hw-...)"),
    lab: Path = LAB,
    force: bool = typer.Option(False, "--force", help="replace OUT if it already holds a "
                                                      "run's files"),
    no_key_land: bool = typer.Option(False, "--no-key-land",
                                     help=f"do not land on a key ({KEYS_HELP}); Ctrl-C still "
                                          "lands"),
):
    """Take off, fly the reference, land; write metrics.json (with the loop's timing and any
    safety events), flight.parquet, log.parquet (the flight-log schema) and pictures.

    While it flies, l, space or Enter lands the vehicle where it is, as Ctrl-C does (a second
    Ctrl-C while landing stops the motors); the keys need a terminal on standard input.
    """
    traj, name = trajectory.value, method.value
    try:
        scheme = uri_scheme(uri)
        lab_ = read_lab(lab)
        env_ = lab_.environment(env)
        if context is not None:
            lab_.context_by_name(context)
        if seed < 0:
            raise ValueError(f"--seed must be >= 0, got {seed}")
        if scheme != SIM_SCHEME and seed != 0:
            _warn(f"--seed {seed} only seeds the simulated Crazyflie; {uri} ignores it")
        for flag, value, lo, hi in (("--min-battery", min_battery, 0.0, 5.0),
                                    ("--fence-margin", fence_margin, 0.0, 5.0),
                                    ("--max-tilt", max_tilt, 5.0, 179.0)):
            if not lo <= value <= hi:
                raise ValueError(f"{flag} {value}: give a value in [{lo}, {hi}]")
        safety = Safety(min_battery_v=min_battery, fence_margin_m=fence_margin,
                        max_tilt_deg=max_tilt)
        radio, spec = _radio(uri, latency, packet_loss, mocap)
        att = setpoint == SetpointChoice.attitude
        out = out or Path("runs") / (f"hw-{scheme}-env{env}-{traj}-{name}-s{seed}"
                                     + ("-att" if att else ""))
        check_output_folder(out, "replace", force=force)
        m = resolve_method(name, model=model, bank=bank, env=env_, lab=lab_)
        params = get_vehicle(vehicle.value)
        cfg = loop_config(m, lab_, params=params, **radio)
        if traj == "line":
            sc = training_scenario(context or "no_wind", params=params, lab=lab_)
        else:
            sc = environment_scenario(env, traj, corner=corner, context=context, params=params,
                                      lab=lab_)
        link = _open(uri, cfg, sc, seed, params, spec)
        link.connect()
    except (ValueError, ImportError, ConnectionError) as exc:
        _fail(str(exc))

    shown = ["fly"]  # the phase last shown

    def progress(s: FrameStatus):
        # once a second, and at once when the phase changes (a landing says why)
        if round(s.t / float(cfg.frame_dt)) % 50 == 0 or s.phase != shown[0]:
            shown[0] = s.phase
            why = f" ({s.reason})" if s.reason and s.phase != "fly" else ""
            err_console.print(f"t {s.t:6.1f} s  {s.phase:5s}  error {s.error_m:6.3f} m  "
                              f"battery {s.battery_v:4.2f} V  link {100 * s.link:3.0f} %{why}",
                              highlight=False)

    keys = None if no_key_land else TerminalKeys()
    if keys is not None and keys.usable():
        err_console.print(f"{KEYS_HELP} lands (as Ctrl-C); a second Ctrl-C while landing "
                          "stops the motors", highlight=False)
    elif keys is not None:
        err_console.print("standard input is no terminal in the foreground: no key lands; "
                          "Ctrl-C does", highlight=False)

    t0 = time.perf_counter()
    try:
        flight = fly_over_link(link, cfg, m.estimator, sc, safety=safety, progress=progress,
                               setpoint="attitude" if att else "full_state", keys=keys)
    except FlightRefused as exc:
        link.close()
        _fail(str(exc))
    truth = link.truth() if isinstance(link, SimCrazyflie) else None
    link.close()
    wall = time.perf_counter() - t0
    meta = {"uri": uri, "env": env, "trajectory": traj, "method": name, "context": context,
            "seed": seed, "corner": corner, "vehicle": vehicle.value, "lab": lab_.name,
            "setpoint": setpoint.value, "mocap": spec.as_option() if spec else None,
            "latency_s": int(cfg.uplink.latency_frames) * float(cfg.frame_dt),
            "loss_prob": float(cfg.uplink.loss_prob), "wall_s": round(wall, 3)}
    field = sc.field
    fans = [(field.fans.position_w[i], field.fans.direction_w[i])
            for i in range(field.n_fans) if float(field.fans.outlet_speed[i]) > 0]
    with _claim(out, "replace", force) as dest:
        metrics = write_link_flight(
            flight, dest, meta, params=params, has_estimate=m.has_estimate, truth=truth,
            cfg=cfg, log_context=context or f"env{env}", fans=fans,
            bounds=(sc.bounds_lo, sc.bounds_hi), title=f"{uri}: env {env}, {traj}, {name}",
            lab=lab_)
    _report(metrics, out)


def _report(metrics: dict, out: Path) -> None:
    timing = metrics["loop_timing_ms"]
    if metrics["rmse_ape"] is not None:
        console.print(f"{metrics['outcome']}: RMSE APE {metrics['rmse_ape']:.4f} m "
                      f"({metrics['ape_of']}), max APE {metrics['max_ape']:.4f} m, "
                      f"{metrics['duration_s']:.1f} s flown")
    else:
        console.print(f"{metrics['outcome']}: crashed at t = {metrics['crash_time_s']} s")
    for ev in metrics["events"]:
        _warn(f"t = {ev['t']:.2f} s: {ev['kind']} -> {ev['action']}: {ev['detail']}")
    for w in metrics.get("warnings", []):  # a simulated latency beyond the design one
        _warn(w)
    radio = metrics.get("radio") or {}
    if radio.get("link_quality") is not None:
        line = f"radio: {100 * radio['link_quality']:.0f} % of the frames got a state packet"
        if radio.get("state_to_setpoint_ms") is not None:
            line += (f"; state age {radio['state_age_ms']['p50']:.0f} ms, setpoint age "
                     f"{radio['setpoint_age_ms']['p50']:.0f} ms (p50)")
        console.print(line)
    if timing["frames"]:
        console.print(f"off-board step per frame: p50 {timing['p50_ms']:.2f} ms, p99 "
                      f"{timing['p99_ms']:.2f} ms, max {timing['max_ms']:.2f} ms "
                      f"({timing['frames']} frames)")
    console.print(f"wrote {out}/metrics.json, flight.parquet, log.parquet, path3d.png, ape.png")
