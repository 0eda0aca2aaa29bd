"""Log-replay throughput: 60 s flight logs at 50 Hz replayed through a NeuroMHE, in flights per
second, for the replay's default (deployed) MHE setting and the exact (training) one, at two
batch sizes, plus one log at a time and the compile times.

    python benchmarks/bench_replay.py [--model FILE] [--batch 128] [--batches 32 128]
                                      [--json PATH]

The logs are the shipped example logs' packets repeated to 60 s (3000 packets each). Without
--model the NeuroMHE has an untrained WeightNet (cnmhe.learning's; the fixed-weight MHE if that
network is not available), which costs the same per step as a trained one. A batch is one
`replay_batch` call: one vmapped scan, split over the CPU devices (one per core, see
cnmhe/runtime/_devices.py). Each figure is the best of --repeats runs after a compile run; the table
also gives the spread (slowest / best - 1), since other work on the machine slows some runs.
JSON keys: flights_per_s (deployed, batch --batch), the table's rows, and the machine.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import numpy as np

import cnmhe
from cnmhe.dynamics import crazyflie21
from cnmhe.estimation._ekf_dist import DisturbanceEKF
from cnmhe.estimation._mhe_estimators import FixedWeightMHE, NeuroMHE
from cnmhe.estimation._weights import WeightMap
from cnmhe.io import read_log
from cnmhe.logs._estimators import example_log_paths, model_estimator, replay_config
from cnmhe.logs._replay import log_to_packets, replay, replay_batch
from cnmhe.runtime._devices import batch_devices

cnmhe.configure()  # float64, CPU devices, compile cache: before any array

RATE_HZ = 50.0
SETTINGS = {"deployed": False, "exact": True}  # name -> exact


def build_estimator(kind: str, model=None, exact: bool = False):
    """(label, estimator) for the benchmark, in the MHE setting of `replay_config(exact)`."""
    if model is not None:
        return model_estimator(model, crazyflie21(), exact=exact)
    cfg = replay_config(exact)
    if kind == "ekf":
        return "disturbance EKF", DisturbanceEKF()
    if kind == "mhe":
        return "fixed-weight MHE", FixedWeightMHE(cfg)
    try:
        from cnmhe.learning._weightnet import WeightNet
    except ImportError:
        return "fixed-weight MHE (no WeightNet available)", FixedWeightMHE(cfg)
    wm = WeightMap()
    net = WeightNet.scaled(jax.random.key(0), weightmap=wm)
    return "NeuroMHE, untrained WeightNet", NeuroMHE(cfg, wm, net)


def synthetic_logs(n: int, seconds: float):
    """n logs of `seconds` at 50 Hz: the example logs' packets, repeated and shifted."""
    base = [log_to_packets(read_log(p)) for p in example_log_paths()]
    T = int(round(seconds * RATE_HZ))
    items = []
    for b in range(n):
        meas, info = base[b % len(base)]
        idx = (np.arange(T) + 37 * b) % len(meas.valid)
        items.append(jax.tree.map(lambda a, idx=idx: np.asarray(a)[idx], (meas, info)))
    return items


def _timed(fn):
    t0 = time.perf_counter()
    out = jax.block_until_ready(fn())
    return out, time.perf_counter() - t0


def _best(fn, repeats: int) -> tuple[float, float, float]:
    """(compile + first run s, best s, spread) of fn over `repeats` runs after the first."""
    _, first = _timed(fn)
    runs = [_timed(fn)[1] for _ in range(repeats)]
    return first, min(runs), max(runs) / min(runs) - 1.0


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--model", default=None, help="trained model file (default: untrained)")
    ap.add_argument("--estimator", choices=("neuromhe", "mhe", "ekf"), default="neuromhe")
    ap.add_argument("--batch", type=int, default=128, help="logs per batch of the headline")
    ap.add_argument("--batches", type=int, nargs="+", default=[32, 128],
                    help="batch sizes of the table (--batch is added)")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of each log, s")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    batches = sorted({*args.batches, args.batch})
    if min(batches) < 1 or args.seconds <= 0 or args.repeats < 1:
        ap.error("batch sizes and --repeats must be >= 1 and --seconds > 0")

    items = synthetic_logs(max(batches), args.seconds)
    T = len(items[0][0].valid)  # every log has the same length: chunk = T, no padding
    rows, labels = [], {}
    for setting, exact in SETTINGS.items():
        label, est = build_estimator(args.estimator, args.model, exact)
        labels[setting] = label
        if setting == "deployed":
            compile_s, s, spread = _best(lambda est=est: replay(est, *items[0]), args.repeats)
            rows.append({"setting": setting, "batch": 1, "best_s": s, "spread": spread,
                         "compile_s": compile_s})
        for B in batches:
            fn = lambda est=est, B=B: replay_batch(est, items[:B], chunk=T)
            compile_s, s, spread = _best(fn, args.repeats)
            rows.append({"setting": setting, "batch": B, "best_s": s, "spread": spread,
                         "compile_s": compile_s})
    for r in rows:
        r["flights_per_s"] = r["batch"] / r["best_s"]
        r["packets_per_s"] = r["flights_per_s"] * T
    head = next(r for r in rows if r["setting"] == "deployed" and r["batch"] == args.batch)
    single = rows[0]

    n_dev = len(batch_devices())
    res = {
        "flights_per_s": head["flights_per_s"],
        "flights_per_s_single": single["flights_per_s"],
        "single_flight_s": single["best_s"],
        "batch_size": args.batch,
        "batch_s": head["best_s"],
        "log_seconds": args.seconds,
        "packets_per_log": T,
        "estimator": labels["deployed"],
        "compile_s": single["compile_s"],
        "batch_compile_s": head["compile_s"],
        "cpu_devices": n_dev,
        "rows": rows,
        "machine": f"{platform.machine()}, {jax.device_count()} x {jax.devices()[0].platform}",
        "device": str(jax.devices()[0].device_kind),
        "jax": jax.__version__,
        "cnmhe": cnmhe.__version__,
    }
    print(f"replay of {args.seconds:g} s logs ({T} packets at 50 Hz) through: "
          f"{labels['deployed']}; batches split over {n_dev} {jax.default_backend()} device(s)")
    print(f"{'setting':10s} {'batch':>5s} {'flights/s':>10s} {'packets/s':>10s} "
          f"{'best s':>8s} {'spread':>7s} {'compile s':>10s}")
    for r in rows:
        print(f"{r['setting']:10s} {r['batch']:5d} {r['flights_per_s']:10.2f} "
              f"{r['packets_per_s']:10,.0f} {r['best_s']:8.3f} {100 * r['spread']:6.1f}% "
              f"{r['compile_s']:10.2f}")
    print("deployed: MHEConfig.deployed() (2 Gauss-Newton iterations, tol 1e-6), the default of "
          "`cnmhe replay`; exact: the training setting (3, 1e-9)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return res


if __name__ == "__main__":
    main()
