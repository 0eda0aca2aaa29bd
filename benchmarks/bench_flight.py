"""Closed-loop throughput: drone-steps per second (500 Hz plant ticks) for one flight and
for a batch, the wall time of one 20 s figure-8 after compilation, and the compile time, with
the vehicle's side in float64 and in float32 (LoopConfig.precision), side by side.

    python benchmarks/bench_flight.py [--batch 1024] [--path direct|camera]
                                      [--precision float64 float32] [--json PATH]

--path picks the loop's sensing and control path (docs/sensing.md): "direct" (default) or
"camera", the paper's overhead camera, Flow deck and position setpoints.
"""

from __future__ import annotations

import argparse
import json
import platform
import time

import jax
import numpy as np

import cnmhe
from cnmhe.experiments import base_method
from cnmhe.sim import (
    LOOP_PATHS,
    PRECISIONS,
    LoopConfig,
    environment_scenario,
    sim_key,
    sim_keys,
    simulate,
    stack_scenarios,
)

cnmhe.configure()  # float64, CPU devices, compile cache: before any array

T = 1000  # frames of the single flight: 20 s at 50 Hz
_REF = ("ref_p", "ref_v", "ref_a", "ref_j", "ref_yaw", "ref_yaw_rate")


def _timed(fn):
    t0 = time.perf_counter()
    out = fn()
    jax.block_until_ready(out)
    return out, time.perf_counter() - t0


def flights(precision: str, path: str, batch: int, frames: int):
    """(fly one 20 s figure-8 with seed r, fly the batch) for one precision."""
    m = base_method()
    cfg = LoopConfig.default(path=path, precision=precision)  # type: ignore[arg-type]
    sc = environment_scenario(3, "figure8")
    sc20 = sc._replace(**{f: getattr(sc, f)[:T] for f in _REF})
    scb = stack_scenarios([sc20] * batch)
    scb = scb._replace(**{f: getattr(scb, f)[:, :frames] for f in _REF})
    keys = sim_keys(np.arange(batch))

    def one(r):
        return simulate(cfg, m.estimator, sc20, sim_key(r), chunk_frames=250)

    def many():
        return simulate(cfg, m.estimator, scb, keys, batched=True, chunk_frames=frames)

    return one, many


def measure(precisions, path: str, batch: int, frames: int, repeats: int) -> dict:
    """The figures of each precision: compiles first, then the timed runs of the precisions
    in turn, round after round, so that a slow spell of a shared machine falls on all of them
    alike; the median and the best of the rounds."""
    ticks = LoopConfig.default().ticks_per_frame
    fns = {p: flights(p, path, batch, frames) for p in precisions}
    figs = {}
    for p, (one, many) in fns.items():
        figs[p] = {"compile_s": _timed(lambda one=one: one(0))[1],
                   "batch_compile_s": _timed(many)[1], "single": [], "batch": []}
    for r in range(repeats):
        for p, (one, many) in fns.items():
            figs[p]["single"].append(_timed(lambda one=one, r=r: one(r))[1])
            figs[p]["batch"].append(_timed(many)[1])
    out = {}
    for p, f in figs.items():
        single, batched = np.array(f.pop("single")), np.array(f.pop("batch"))
        out[p] = {**f, "single_flight_s": float(np.median(single)),
                  "single_drone_steps_per_s": T * ticks / float(np.median(single)),
                  "batch_drone_steps_per_s": batch * frames * ticks / float(np.median(batched)),
                  "batch_drone_steps_per_s_best": batch * frames * ticks / float(batched.min()),
                  "repeats": repeats}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--batch", type=int, default=1024)
    ap.add_argument("--batch-frames", type=int, default=100, help="frames flown by the batch")
    ap.add_argument("--repeats", type=int, default=5, help="timed rounds (median, best)")
    ap.add_argument("--path", choices=LOOP_PATHS, default="direct",
                    help="sensing and control path of the loop")
    ap.add_argument("--precision", nargs="+", choices=PRECISIONS, default=list(PRECISIONS),
                    help="float type(s) of the vehicle's side of the loop (default both)")
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)

    figs = measure(args.precision, args.path, args.batch, args.batch_frames, args.repeats)
    res = {"path": args.path, "batch_size": args.batch, **figs,
           "machine": f"{platform.machine()}, {jax.device_count()} x {jax.devices()[0].platform}",
           "jax": jax.__version__, "cnmhe": cnmhe.__version__}
    rows = [("one 20 s figure-8 after compile [s]", "single_flight_s", "{:14.3f}"),
            ("single flight drone-steps/s", "single_drone_steps_per_s", "{:14,.0f}"),
            (f"batch of {args.batch} drone-steps/s", "batch_drone_steps_per_s", "{:14,.0f}"),
            ("  the best round", "batch_drone_steps_per_s_best", "{:14,.0f}"),
            ("compile, single (incl. first run) [s]", "compile_s", "{:14.2f}"),
            ("compile, batch (incl. first run) [s]", "batch_compile_s", "{:14.2f}")]
    print(f"{'figure (path ' + args.path + ')':38s}" + "".join(f"{p:>14s}" for p in figs))
    for label, key, fmt in rows:
        print(f"{label:38s}" + "".join(fmt.format(f[key]) for f in figs.values()))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=2)
    return res


if __name__ == "__main__":
    main()
