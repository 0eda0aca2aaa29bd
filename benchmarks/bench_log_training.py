"""Training one context from flight logs: wall time of `train_from_logs` with the logs flown one
after another (batch 1, the earlier way) and side by side (all of them, `cnmhe.logs._batch`).

    python benchmarks/bench_log_training.py [--logs DIR --context LABEL] [--n-logs 18]
                                            [--seconds 60] [--episodes 3] [--batches 1 0]
                                            [--json PATH]

Without --logs the logs are the shipped example logs' packets repeated to --seconds (like
bench_replay.py); with --logs, the training logs of --context in DIR (the split of `cnmhe train
--logs`, one log per context held out), for example the simulated ones of

    python scripts/make_example_logs.py --contexts updraft_high,headwind_low --seeds 19 \\
        --seconds 60 --no-env3 --out runs/bench_logs

Each batch size trains from the hand-tuned start for at most --episodes episodes (the stop rule
of `cnmhe train --logs` applies); batch 0 means all the logs at once. The table gives the wall
time of the whole training (the first episode compiles), of one later episode, the episodes run,
the last episode's mean loss (the running loss, taken while the network learns) and the trained
network's own loss on the training logs (one more pass with a vanishing learning rate: the
network as the model file keeps it). JSON keys: rows (one per batch size), the set-up, the
machine.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time

import equinox as eqx
import jax
import numpy as np

import cnmhe
from cnmhe.dynamics import crazyflie21
from cnmhe.io import read_log
from cnmhe.logs._estimators import example_log_paths
from cnmhe.logs._logset import load_log_set
from cnmhe.logs._replay import prepare_log
from cnmhe.logs._train import (
    LogTraining,
    check_log_folder,
    default_log_config,
    train_from_logs,
    training_flights,
)
from cnmhe.runtime._devices import batch_devices

cnmhe.configure()  # float64, CPU devices, compile cache: before any array

RATE_HZ = 50.0


def repeated_flights(n: int, seconds: float):
    """(flights, vehicle): n example-log flights of `seconds`, packets repeated and shifted."""
    preps = [prepare_log(read_log(p)) for p in example_log_paths() if p.name.startswith("line_")]
    T = int(round(seconds * RATE_HZ))
    out = []
    for b in range(n):
        prep = preps[b % len(preps)]
        idx = (np.arange(T) + 37 * b) % len(prep)
        take = lambda a, idx=idx: np.asarray(a)[idx]
        out.append(dataclasses.replace(prep, meas=jax.tree.map(take, prep.meas),
                                       info=jax.tree.map(take, prep.info)))
    return training_flights(out, [f"repeat_{b}" for b in range(n)]), crazyflie21()


def folder_flights(folder, context: str):
    """(flights, vehicle): the training logs of `context` in `folder` (holdout 1)."""
    ls = load_log_set(check_log_folder(folder), 1)
    if context not in ls.contexts:
        raise SystemExit(f"--context {context!r}: the logs hold {ls.contexts}")
    idx = ls.train[context]
    return (training_flights([ls.preps[i] for i in idx], [ls.names[i] for i in idx]),
            ls.vehicle)


def net_loss(flights, vehicle, net) -> float:
    """The mean window loss of `net` on `flights` without learning (a learning rate of 1e-300:
    the network does not move), all logs side by side."""
    cfg = default_log_config(episodes=1, lr=1e-300)
    src = LogTraining(flights, "bench", cfg, vehicle, batch=None)
    _, _, sums = src.run(0, [net], [cfg.optimiser.init(eqx.filter(net, eqx.is_array))], [True])
    return float(sums[0, 0] / max(sums[0, 2], 1))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--logs", default=None, help="folder of logs (default: repeated examples)")
    ap.add_argument("--context", default=None, help="with --logs: the context to train")
    ap.add_argument("--n-logs", type=int, default=18, help="without --logs: training logs")
    ap.add_argument("--seconds", type=float, default=60.0, help="without --logs: log length, s")
    ap.add_argument("--episodes", type=int, default=3, help="most episodes per training")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 0],
                    help="logs side by side (0: all)")
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.n_logs < 1 or args.seconds <= 0 or min(args.batches) < 0:
        ap.error("--episodes and --n-logs must be >= 1, --seconds > 0, --batches >= 0")
    if args.logs is not None and args.context is None:
        ap.error("--logs needs --context")
    flights, vehicle = (folder_flights(args.logs, args.context) if args.logs
                        else repeated_flights(args.n_logs, args.seconds))
    frames = sum(f.n_frames for f in flights)
    cfg = default_log_config(episodes=args.episodes)
    rows = []
    for B in args.batches:
        t0 = time.perf_counter()
        res = train_from_logs(flights, "bench", cfg, vehicle=vehicle, batch=B or None)
        wall = time.perf_counter() - t0
        later = [c["wall_s"] for c in res.curve[1:]]
        rows.append({"batch": B or len(flights), "wall_s": wall,
                     "episode_s": min(later) if later else None,
                     "first_episode_s": res.curve[0]["wall_s"], "episodes": len(res.curve),
                     "converged": res.converged, "last_mean_loss": res.curve[-1]["mean_loss"],
                     "net_loss": net_loss(flights, vehicle, res.net),
                     "updates_per_episode": res.curve[-1]["updates"]})
    print(f"training from {len(flights)} logs ({frames} frames, "
          f"{frames / RATE_HZ / len(flights):.0f} s each), at most {args.episodes} episodes, "
          f"{len(batch_devices())} CPU device(s)")
    print(f"{'batch':>6} {'total s':>8} {'1st ep s':>9} {'ep s':>7} {'episodes':>8} "
          f"{'updates/ep':>10} {'last loss':>10} {'net loss':>9}")
    for r in rows:
        ep = "-" if r["episode_s"] is None else f"{r['episode_s']:.1f}"
        print(f"{r['batch']:>6} {r['wall_s']:>8.1f} {r['first_episode_s']:>9.1f} {ep:>7} "
              f"{r['episodes']:>8} {r['updates_per_episode']:>10} {r['last_mean_loss']:>10.4g} "
              f"{r['net_loss']:>9.4g}")
    out = {"rows": rows, "n_logs": len(flights), "frames": frames, "episodes": args.episodes,
           "logs": args.logs or f"example packets repeated to {args.seconds:g} s",
           "machine": {"platform": platform.platform(), "processor": platform.processor(),
                       "devices": len(batch_devices()), "jax": jax.__version__}}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=1)
    return out


if __name__ == "__main__":
    main()
