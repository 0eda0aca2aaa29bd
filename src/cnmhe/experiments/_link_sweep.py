"""One method flown over several packet-loss and latency values through one compiled loop.

Latency and loss are array leaves of the loop configuration (sim/_link.py), so every value of
the sweep reuses the program the first flight compiled; each row records how many programs its
flight added (0 after the first), so the claim is checked, not assumed.

`untrained_bank` writes a bank folder of untrained networks: the cheapest way to fly the
contextual method's whole code path (`--method k`: recognition, switching, the MHE) when the
numbers do not matter (tests, plumbing checks). Its RMSE says nothing about a trained bank.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from cnmhe.contextual import BankManifest, PerformanceTable, write_manifest
from cnmhe.estimation import WeightMap
from cnmhe.experiments._fly import fly, loop_config
from cnmhe.experiments._methods import Method
from cnmhe.learning import build_net, net_spec, save_model
from cnmhe.sim import Scenario, compiled_programs
from cnmhe.world import CONTEXTS

LOSSES: tuple[float, ...] = (0.0, 0.3, 0.5, 0.7)


def _all_finite(record) -> bool:
    return all(bool(np.all(np.isfinite(x))) for x in jax.tree.leaves(record)
               if np.issubdtype(np.asarray(x).dtype, np.floating))


def fly_link_sweep(method: Method, sc: Scenario, *, losses: Sequence[float] = LOSSES,
                   latencies_s: Sequence[float] = (0.02,), seed: int = 0, params=None,
                   progress=None) -> list[dict]:
    """Fly `method` on `sc` once per (latency, loss) pair, both links alike.

    Args:
        method: the Method (for example from `resolve_method("k", bank=...)`).
        sc: one scenario (no batch axis).
        losses: packet-loss probabilities per 50 Hz packet, each in [0, 1).
        latencies_s: latencies each way, s (whole frames, up to the link's cap).
        seed: the flight seed (the same noise and loss draws for every row).
        params: VehicleParams of the loop (default the Crazyflie 2.1).
        progress: called as progress(row_index, n_rows) after each flight.
    Returns:
        One dict per flight: latency_s, loss_prob, rmse_ape, max_ape (m; None when crashed),
        crashed, all_finite (no NaN or inf in any float of the record), uplink_loss and
        downlink_loss (the fractions lost in this flight), latency_beyond_design, and
        new_programs (programs this flight compiled).
    """
    pairs = [(float(lat), float(p)) for lat in latencies_s for p in losses]
    rows = []
    for i, (lat, p) in enumerate(pairs):
        kw = {} if params is None else {"params": params}
        cfg = loop_config(method, loss_prob=p, uplink_latency_s=lat, downlink_latency_s=lat,
                          **kw)
        before = compiled_programs()
        res = fly(method, sc, seed, cfg=cfg)
        m = res.metrics
        rows.append({"latency_s": lat, "loss_prob": p, "rmse_ape": m["rmse_ape"],
                     "max_ape": m["max_ape"], "crashed": m["crashed"],
                     "all_finite": _all_finite(res.record), "uplink_loss": m["uplink_loss"],
                     "downlink_loss": m["downlink_loss"],
                     "latency_beyond_design": m["latency_beyond_design"],
                     "new_programs": compiled_programs() - before})
        if progress is not None:
            progress(i + 1, len(pairs))
    return rows


def sweep_markdown(rows: list[dict], title: str) -> str:
    """The sweep as a Markdown table (one row per flight)."""
    num = lambda x, d=4: "crashed" if x is None else f"{x:.{d}f}"
    lines = [f"**{title}**", "",
             "| latency [s] | loss | RMSE APE [m] | max APE [m] | lost up / down | finite | "
             "new programs |", "|---" * 7 + "|"]
    for r in rows:
        flag = " (beyond design)" if r["latency_beyond_design"] else ""
        lines.append(f"| {r['latency_s']:.2f}{flag} | {r['loss_prob']:.1f} | "
                     f"{num(r['rmse_ape'])} | {num(r['max_ape'])} | {r['uplink_loss']:.2f} / "
                     f"{r['downlink_loss']:.2f} | {'yes' if r['all_finite'] else 'NO'} | "
                     f"{r['new_programs']} |")
    return "\n".join(lines)


def untrained_bank(root: str | Path, contexts: Sequence[str] = ("no_wind", "headwind_high",
                                                                "left_crosswind_high"),
                   seed: int = 0) -> Path:
    """A bank folder of untrained weight networks with a made-up V (for plumbing checks).

    Every listed context gets a randomly initialised network; V (models x the 13 contexts)
    is drawn uniformly from [0.05, 0.15] m with `seed`, and the GP selection is the contexts in
    the order given, so `--method k` with budget len(contexts) flies all of them.
    """
    root = Path(root)
    (root / "models").mkdir(parents=True, exist_ok=True)
    names = list(contexts)
    for i, c in enumerate(names):
        net = build_net("weightnet", jax.random.key(seed + i), WeightMap())
        save_model(root / "models" / f"{c}.cnmhe", net,
                   {"kind": "neuromhe", "context": c, "net": net_spec("weightnet")})
    all_names = tuple(c.name for c in CONTEXTS)
    V = np.random.default_rng(seed).uniform(0.05, 0.15, (len(names), len(all_names)))
    table = PerformanceTable(V, tuple(names), all_names, metric="rmse_ape", seeds=(seed,),
                             command="untrained_bank", notes="untrained: numbers mean nothing")
    manifest = BankManifest(source="sim", models=tuple(names), space_contexts=all_names,
                            budget=len(names), full=False, recognizer=None,
                            selection={"gp": {"names": names}}, notes={"untrained": True})
    write_manifest(root, manifest, table=table)
    return root
