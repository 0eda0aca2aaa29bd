"""Packet loss 0 / 0.3 / 0.5 / 0.7 flown with the contextual bank (`--method k`), one compile.

    python scripts/packet_loss_bank.py --bank runs/bank3 [--env 3] [--trajectory figure8]
        [--latency 0.02 --latency 0.2] [--seed 0] [--out runs/packet_loss.md]

Every (latency, loss) pair is one flight of the same seed; the table gives RMSE and max APE,
the fractions of packets lost, whether any float of the record is NaN or infinite, and how
many programs each flight compiled (0 after the first: latency and loss are data). Without
--bank an untrained bank is written to a temporary folder: the code path is the same, the
numbers mean nothing.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cnmhe
from cnmhe.experiments._link_sweep import LOSSES, fly_link_sweep, sweep_markdown, untrained_bank
from cnmhe.experiments._resolve import resolve_method
from cnmhe.sim import environment_scenario
from cnmhe.world import environment

cnmhe.configure()  # float64, CPU devices, compile cache: before any array


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--bank", type=Path, default=None, help="bank folder (cnmhe select)")
    ap.add_argument("--env", type=int, default=3)
    ap.add_argument("--trajectory", default="figure8")
    ap.add_argument("--latency", type=float, action="append", default=None,
                    help="latency each way, s (repeat for several; default 0.02)")
    ap.add_argument("--loss", type=float, action="append", default=None,
                    help="packet-loss probability (repeat; default 0, 0.3, 0.5, 0.7)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=None, help="also write the table here")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        bank = a.bank or untrained_bank(Path(tmp) / "bank")
        method = resolve_method("k", bank=bank, env=environment(a.env))
        sc = environment_scenario(a.env, a.trajectory)
        t0 = time.perf_counter()
        rows = fly_link_sweep(method, sc, losses=a.loss or LOSSES,
                              latencies_s=a.latency or [0.02], seed=a.seed,
                              progress=lambda i, n: print(f"flight {i}/{n} "
                                                          f"({time.perf_counter() - t0:.0f} s)"))
        what = f"bank {a.bank}" if a.bank else "an UNTRAINED bank (numbers mean nothing)"
        text = sweep_markdown(rows, f"--method k, {what}, env {a.env} {a.trajectory}, "
                                    f"seed {a.seed}, {time.perf_counter() - t0:.0f} s")
    print(text)
    if a.out:
        a.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
