"""Generate the example flight logs shipped in src/cnmhe/data/example_logs/ (the simulator).

Seven flights of a simulated Crazyflie 2.1 with the base (disturbance-unaware) controller,
each exported with `record_to_log` from the packets the off-board side received, in the log
schema (Parquet with the metadata embedded), with the measured residual force column F_res_*
(the simulator's true aerodynamic force):

- the straight training line through three contexts (left_crosswind_high, headwind_low,
  updraft_high) with seeds 0 and 1;
- the figure-8 through test environment 3 (context label "environment_3": it crosses several
  wind contexts, one per quadrant).

Usage:  python scripts/make_example_logs.py [--out DIR] [--contexts all|A,B,...] [--seeds N]
        [--first-seed K] [--no-env3] [--seconds S] [--mass KG]
Deterministic for a JAX version and machine (seeded keys); takes about a minute. With
`--contexts all --seeds 3 --no-env3 --out runs/simlogs` it writes a larger set (13 contexts x 3
flights) to try `cnmhe select --logs` on. `--mass 2.0` flies a generic quadrotor of that mass
instead (`cnmhe.dynamics.generic_quadrotor`, inertia scaled as m L^2 from the Crazyflie's; the
default Lee gains scale with the mass and inertia, so that it flies alike), its logs named
"generic" with the vehicle's arm length and rotor drag in the metadata. `--first-seed K` flies
seeds K .. K + N - 1 (fresh flights to hold out: the logs of seeds 0 .. N - 1 are those of an
earlier run, so a model trained on those never saw these).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
from pathlib import Path

import jax
import numpy as np

import cnmhe
from cnmhe.contextual import drag_coefficient
from cnmhe.dynamics import crazyflie21, generic_quadrotor
from cnmhe.estimation._zero import ZeroEstimator
from cnmhe.io import write_log
from cnmhe.logs._recorder import PacketRecorder, record_to_log, recorded_packets
from cnmhe.sim import (
    FRAME_DT,
    LoopConfig,
    environment_scenario,
    sim_key,
    sim_keys,
    simulate,
    stack_scenarios,
    training_scenario,
)

cnmhe.configure()  # float64, CPU devices, compile cache: before any array

CONTEXTS = ("left_crosswind_high", "headwind_low", "updraft_high")
SEEDS = (0, 1)
DEFAULT_OUT = Path(__file__).resolve().parents[1] / "src" / "cnmhe" / "data" / "example_logs"


def _export(rec, carry_est, cfg, context, path, notes):
    n = len(rec.t)
    log = record_to_log(rec, cfg.params, context, packets=recorded_packets(carry_est, n),
                        latency_frames=cfg.downlink.latency_frames, notes=notes)
    if cfg.params.name == "generic":  # what a generic vehicle's metadata would say
        log = dataclasses.replace(log, meta=dataclasses.replace(
            log.meta, arm_length=cfg.params.arm_length,
            rotor_drag=tuple(float(c) for c in drag_coefficient(cfg.params))))
    return write_log(log, path)


def heavy_loop(mass: float) -> LoopConfig:
    """The loop of a generic quadrotor of `mass` kg: inertia m L^2 scaled from the Crazyflie's
    (L = arm length, Froude scaling); the default Lee gains follow its mass and inertia
    (`LeeGains.from_params`)."""
    ref = crazyflie21()
    s = (mass / ref.mass) ** (1 / 3)
    J = np.asarray(ref.inertia) * (mass / ref.mass) * s**2
    return LoopConfig.default(generic_quadrotor(mass, J))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output folder")
    ap.add_argument("--contexts", default=",".join(CONTEXTS),
                    help="comma-separated training contexts, or 'all' (default: the three)")
    ap.add_argument("--seeds", type=int, default=len(SEEDS), help="flights per context")
    ap.add_argument("--first-seed", type=int, default=0,
                    help="the first flight's seed (the flights are seeds K .. K + N - 1)")
    ap.add_argument("--no-env3", action="store_true", help="skip the environment-3 figure-8")
    ap.add_argument("--seconds", type=float, default=None,
                    help="length of each training-line flight (s; default the line's own, "
                         "about 14 s; longer flights hover at the line's end)")
    ap.add_argument("--mass", type=float, default=None,
                    help="fly a generic quadrotor of this mass (kg) instead of the Crazyflie")
    args = ap.parse_args(argv)
    from cnmhe.world import CONTEXT_NAMES, context_by_name

    contexts = (list(CONTEXT_NAMES) if args.contexts == "all"
                else [context_by_name(c.strip()).name for c in args.contexts.split(",")])
    if args.seeds < 1:
        ap.error("--seeds must be >= 1")
    if args.first_seed < 0:
        ap.error(f"--first-seed {args.first_seed}: give a seed >= 0")
    if args.seconds is not None and not args.seconds > 0:
        ap.error("--seconds must be > 0")
    n_frames = None if args.seconds is None else round(args.seconds / FRAME_DT)
    args.out.mkdir(parents=True, exist_ok=True)
    cfg = LoopConfig.default() if args.mass is None else heavy_loop(args.mass)
    written = []

    # Training lines: one batch of flights (same length), one compile.
    cases = [(c, s) for c in contexts
             for s in range(args.first_seed, args.first_seed + args.seeds)]
    scs = [training_scenario(c, n_frames=n_frames) for c, _ in cases]
    n = int(scs[0].ref_p.shape[0])
    rec, carry = simulate(cfg, PacketRecorder(ZeroEstimator(), n), stack_scenarios(scs),
                          sim_keys([s for _, s in cases]), batched=True, chunk_frames=300,
                          return_carry=True)
    for b, (c, s) in enumerate(cases):
        one = lambda x, b=b: x[b]
        path = args.out / f"line_{c}_s{s}.parquet"
        notes = {"scenario": "training line", "controller": "base", "seed": s}
        written.append(_export(jax.tree.map(one, rec), jax.tree.map(one, carry.est), cfg, c,
                               path, notes))

    if args.no_env3:
        print(json.dumps({"written": len(written),
                          "bytes": sum(p.stat().st_size for p in written)}))
        return 0
    # Environment 3, figure-8.
    sc = environment_scenario(3, "figure8")
    n = int(sc.ref_p.shape[0])
    rec, carry = simulate(cfg, PacketRecorder(ZeroEstimator(), n), sc, sim_key(0),
                          chunk_frames=300, return_carry=True)
    notes = {"scenario": "environment 3, figure-8", "controller": "base", "seed": 0}
    written.append(_export(rec, carry.est, cfg, "environment_3",
                           args.out / "env3_figure8_s0.parquet", notes))
    total = sum(p.stat().st_size for p in written)
    print(json.dumps({"written": [p.name for p in written], "bytes": total}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
