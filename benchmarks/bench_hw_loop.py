"""The off-board loop over the simulated Crazyflie: the off-board step's time per 50 Hz frame
(p50, p99, max) and the flight's RMSE APE beside `cnmhe fly`'s with the same seed.

    python benchmarks/bench_hw_loop.py [--methods base,mhe] [--env 3] [--trajectory figure8]
                                       [--seeds 0] [--json PATH]

The step's time is the whole off-board side of a frame: the packet as the estimator's input,
the estimator's update (MHE, network, recogniser), the setpoint, and the wait for its result.
On sim:// the vehicle's frame runs between two steps, not beside them, so the figure is the
off-board side alone; on a shared machine its p99 measures the machine's load as much as the
loop.
"""

from __future__ import annotations

import argparse
import json
import platform

import cnmhe
from cnmhe.experiments import flight_metrics, fly_one, loop_config, resolve_method
from cnmhe.hardware import SimCrazyflie, fly_over_link
from cnmhe.hardware._records import link_record
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab

cnmhe.configure()  # float64, CPU devices, compile cache: before any array


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    ap.add_argument("--methods", default="base,mhe")
    ap.add_argument("--env", type=int, default=3)
    ap.add_argument("--trajectory", default="figure8")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds")
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    lab = default_lab()
    sc = environment_scenario(args.env, args.trajectory, lab=lab)
    rows = []
    for name in args.methods.split(","):
        m = resolve_method(name.strip(), lab=lab)
        cfg = loop_config(m, lab)
        for seed in (int(s) for s in args.seeds.split(",")):
            ref = fly_one(m, sc, seed, cfg=cfg)
            link = SimCrazyflie(cfg, sc, seed=seed)
            link.connect()
            flight = fly_over_link(link, cfg, m.estimator, sc)
            rec = link_record(flight, link.truth())
            hw = flight_metrics(rec, has_estimate=m.has_estimate)
            rows.append({"method": m.name, "seed": seed, "frames": len(flight.t),
                         "rmse_ape_fly": ref.metrics["rmse_ape"], "rmse_ape_hw": hw["rmse_ape"],
                         **flight.timing(), "programs": flight.programs})
    print(f"env {args.env}, {args.trajectory}; machine: {platform.processor() or 'cpu'}")
    print(f"{'method':8s} {'seed':>4s} {'RMSE fly [m]':>13s} {'RMSE sim:// [m]':>16s} "
          f"{'p50 [ms]':>9s} {'p99 [ms]':>9s} {'max [ms]':>9s}")
    for r in rows:
        print(f"{r['method']:8s} {r['seed']:4d} {r['rmse_ape_fly']:13.6f} "
              f"{r['rmse_ape_hw']:16.6f} {r['p50_ms']:9.2f} {r['p99_ms']:9.2f} "
              f"{r['max_ms']:9.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return {"rows": rows}


if __name__ == "__main__":
    main()
