"""Log-replay throughput: 60 s flight logs at 50 Hz replayed through a NeuroMHE, flights per
second for one log at a time and for a batch (one vmapped scan), plus the compile times.

    python benchmarks/bench_replay.py [--model FILE] [--batch 32] [--json PATH]

The logs are the shipped example logs' packets repeated to 60 s (3000 packets each). Without
--model the NeuroMHE has an untrained WeightNet (cnmhe.learning's; the fixed-weight MHE if that
network is not available), which costs the same per step as a trained one.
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
from cnmhe.estimation._mhe import MHEConfig
from cnmhe.estimation._mhe_estimators import FixedWeightMHE, NeuroMHE
from cnmhe.estimation._weights import WeightMap
from cnmhe.experiments._replay import log_to_packets, replay, replay_batch
from cnmhe.experiments._replay_models import example_log_paths, model_estimator
from cnmhe.io import read_log

RATE_HZ = 50.0


def build_estimator(kind: str, model=None):
    """(label, estimator) for the benchmark."""
    if model is not None:
        name, est = model_estimator(model, crazyflie21())
        return name, est
    if kind == "ekf":
        return "disturbance EKF", DisturbanceEKF()
    if kind == "mhe":
        return "fixed-weight MHE", FixedWeightMHE()
    try:
        from cnmhe.learning._weightnet import WeightNet
    except ImportError:
        return "fixed-weight MHE (no WeightNet available)", FixedWeightMHE()
    wm = WeightMap()
    net = WeightNet.scaled(jax.random.key(0), weightmap=wm)
    return "NeuroMHE, untrained WeightNet", NeuroMHE(MHEConfig(), wm, net)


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


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="trained model file (default: untrained)")
    ap.add_argument("--estimator", choices=("neuromhe", "mhe", "ekf"), default="neuromhe")
    ap.add_argument("--batch", type=int, default=32, help="logs per batched replay")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of each log, s")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    if args.batch < 1 or args.seconds <= 0 or args.repeats < 1:
        ap.error("--batch and --repeats must be >= 1 and --seconds > 0")

    label, est = build_estimator(args.estimator, args.model)
    items = synthetic_logs(args.batch, args.seconds)
    T = len(items[0][0].valid)
    chunk = T  # every log has the same length: no padding

    _, compile_s = _timed(lambda: replay(est, *items[0]))
    single = [_timed(lambda i=i: replay(est, *items[i % len(items)]))[1]
              for i in range(args.repeats)]
    single_s = float(np.median(single))
    _, batch_compile_s = _timed(lambda: replay_batch(est, items, chunk=chunk))
    batch = [_timed(lambda: replay_batch(est, items, chunk=chunk))[1]
             for _ in range(args.repeats)]
    batch_s = float(np.median(batch))

    res = {
        "flights_per_s": args.batch / batch_s,
        "flights_per_s_single": 1.0 / single_s,
        "single_flight_s": single_s,
        "batch_size": args.batch,
        "batch_s": batch_s,
        "log_seconds": args.seconds,
        "packets_per_log": T,
        "estimator": label,
        "compile_s": compile_s,
        "batch_compile_s": batch_compile_s,
        "machine": f"{platform.machine()}, {jax.device_count()} x {jax.devices()[0].platform}",
        "device": str(jax.devices()[0].device_kind),
        "jax": jax.__version__,
        "cnmhe": cnmhe.__version__,
    }
    print(f"replay of {args.seconds:g} s logs at 50 Hz through: {label}")
    print(f"{'figure':40s} {'value':>12s}")
    print(f"{'single log, after compile [s]':40s} {single_s:12.3f}")
    print(f"{'flights/s, one at a time':40s} {res['flights_per_s_single']:12.2f}")
    print(f"{'flights/s, batch of ' + str(args.batch):40s} {res['flights_per_s']:12.2f}")
    print(f"{'packets/s, batch':40s} {args.batch * T / batch_s:12,.0f}")
    print(f"{'compile, single (incl. first run) [s]':40s} {compile_s:12.2f}")
    print(f"{'compile, batch (incl. first run) [s]':40s} {batch_compile_s:12.2f}")
    print(f"{'device':40s} {res['device']:>12s}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return res


if __name__ == "__main__":
    main()
