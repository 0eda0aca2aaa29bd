"""The off-board loop over the simulated Crazyflie: the off-board step's time per 50 Hz frame
(p50, p99, max), the flight's RMSE APE beside `cnmhe fly`'s with the same seed, and the radio's
measured delays, for each setpoint path (full-state, attitude).

    python benchmarks/bench_hw_loop.py [--methods base,mhe] [--env 3] [--trajectory figure8]
                                       [--seeds 0] [--setpoints full_state,attitude]
                                       [--latency 0.02] [--json PATH]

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
from cnmhe.hardware._write import radio_figures
from cnmhe.sim import environment_scenario
from cnmhe.world import default_lab

cnmhe.configure()  # float64, CPU devices, compile cache: before any array


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--methods", default="base,mhe")
    ap.add_argument("--env", type=int, default=3)
    ap.add_argument("--trajectory", default="figure8")
    ap.add_argument("--seeds", default="0", help="comma-separated seeds")
    ap.add_argument("--setpoints", default="full_state,attitude",
                    help="comma-separated setpoint paths")
    ap.add_argument("--latency", type=float, default=0.02, help="radio latency each way, s")
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    lab = default_lab()
    sc = environment_scenario(args.env, args.trajectory, lab=lab)
    rows = []
    for name in args.methods.split(","):
        m = resolve_method(name.strip(), lab=lab)
        cfg = loop_config(m, lab, uplink_latency_s=args.latency,
                          downlink_latency_s=args.latency)
        for seed in (int(s) for s in args.seeds.split(",")):
            ref = fly_one(m, sc, seed, cfg=cfg)
            for setpoint in args.setpoints.split(","):
                link = SimCrazyflie(cfg, sc, seed=seed)
                link.connect()
                flight = fly_over_link(link, cfg, m.estimator, sc, setpoint=setpoint)
                truth = link.truth()
                hw = flight_metrics(link_record(flight, truth), has_estimate=m.has_estimate)
                radio = radio_figures(flight, truth)
                rows.append({"method": m.name, "seed": seed, "setpoint": setpoint,
                             "frames": len(flight.t), "outcome": flight.outcome,
                             "rmse_ape_fly": ref.metrics["rmse_ape"],
                             "rmse_ape_hw": hw["rmse_ape"], **flight.timing(),
                             "programs": flight.programs,
                             "state_age_ms": radio["state_age_ms"]["p50"],
                             "setpoint_age_ms": radio["setpoint_age_ms"]["p50"],
                             "link_quality": radio["link_quality"]})
    print(f"env {args.env}, {args.trajectory}, latency {args.latency} s each way; machine: "
          f"{platform.processor() or 'cpu'}")
    print(f"{'method':8s} {'seed':>4s} {'setpoint':10s} {'RMSE fly [m]':>13s} "
          f"{'RMSE sim:// [m]':>16s} {'p50 [ms]':>9s} {'p99 [ms]':>9s} {'max [ms]':>9s} "
          f"{'state age':>10s} {'sp age':>7s}")
    for r in rows:
        print(f"{r['method']:8s} {r['seed']:4d} {r['setpoint']:10s} {r['rmse_ape_fly']:13.6f} "
              f"{r['rmse_ape_hw']:16.6f} {r['p50_ms']:9.2f} {r['p99_ms']:9.2f} "
              f"{r['max_ms']:9.2f} {r['state_age_ms']:10.1f} {r['setpoint_age_ms']:7.1f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return {"rows": rows}


if __name__ == "__main__":
    main()
