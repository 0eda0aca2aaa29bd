"""Context selection under a budget: the share of the random-to-optimum gap each selector closes.

    python benchmarks/bench_selection.py [--quick] [--problems 8] [--table V.json ...]
                                         [--json PATH]

Synthetic transfer tables, 13 contexts like the paper's: V[i, j] = loss of the model trained on
context i, flown in context j, built as
    V[i, j] = J0(c_i) + w D(c_j) + slope (1 + rho u(c_i)) h(||A (c_j - c_i)||) + noise,
J0 the own-context loss (1 + 0.1 x a unit RBF-GP sample of length `smooth`), D a context
difficulty shared by every model (0.1 x a GP sample, weight w ~ U(0, 1)), u a GP sample (rho ~
U(0, 0.5): the transfer slope varies with the training context), h(d) = d^p (p ~ U(1, 2),
rescaled to the mean distance), A an anisotropic metric (axis ratio `aniso`, random rotation) and
independent noise of std `noise`. The grid: slope 0.05 / 0.3 / 1.0 x smooth 0.3 / 1.0 x aniso
1 / 3 x noise 0 / 0.02, `--problems` tables per cell, the layout cycling over the paper's 2-D
(direction code, speed) embedding, its 3-D wind embedding (the one `cnmhe select` uses) and 13
uniform random points in [0, 1]^2.

Score: gap closed at budget K = (random - selector) / (random - best), coverage loss of Eq. 5;
random is the exact mean over all K-subsets, best the brute-force optimum, so 0 = random, 1 =
optimal, and the score is at most 1. Each cell of the table is the mean over problems with a 95 %
bootstrap percentile interval (2,000 resamples of the problems). Problems whose gap is below 1e-9
are left out of that K. A second table gives each selector's paired difference to the paper's
acquisition (paper/centre), problem by problem, with the same kind of interval.

Selectors: paper, fitted, transfer (`cnmhe select --selector`), each with its first pick by the
centre of the space or by the prior (the 1-median), after the slash; k-median on the embedding;
the structure oracle (knows the table except J0 at untrained contexts: what a perfect transfer
model could reach) and oracle greedy (knows the table) as references.

Tuning and reporting use disjoint problems: compare knob values on `--seed 1000` (or any seed
but 0; each seed draws a different set of problems from the same generator) and report the
default `--seed 0`, which must not be used to choose them. Measured this way (issue 17): kappa
0.25 / 0.5 / 1 / 2, a quality-scale prior of 0.2, 3 optimiser restarts, a quality length-scale
prior of 0.3 / 0.5 and a row-shared (quality-only) optimism term were tried on seed 1000; none
beat the defaults there by more than 1.5 points at K = 3, and the best (length prior 0.5) lost
2.4 points on seed 0, so the defaults were kept. (Knob values set before this split, e.g. the
length-scale priors of 1.0, may have been chosen on seed 0.)

Real tables (`--table`, a bank's V.json from `cnmhe select --full`: square, model i trained on
context i, contexts of the paper's world) are scored the same way, one by one.
JSON keys: config, selectors, groups (factor -> group -> selector -> K -> mean, lo, hi, n),
paired_vs_paper, k3, real (per table), wall_s.
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import time
from dataclasses import replace

import numpy as np
from threadpoolctl import threadpool_limits

import cnmhe
from cnmhe.contextual import (
    ContextSpace,
    PerformanceTable,
    SelectionConfig,
    kmedian_greedy,
    oracle_greedy,
    select_contexts,
)
from cnmhe.contextual._gain import expected_gain

cnmhe.configure()  # float64, CPU devices, compile cache: before any array

KS = (1, 2, 3, 4, 5)
SLOPES = (0.05, 0.3, 1.0)
SMOOTH = (0.3, 1.0)
ANISO = (1.0, 3.0)
NOISE = (0.0, 0.02)
LAYOUTS = ("paper2d", "wind3d", "random2d")


def _selectors() -> dict[str, SelectionConfig | str]:
    """name -> SelectionConfig (run by select_contexts) or a baseline's name."""
    out: dict[str, SelectionConfig | str] = {}
    for name in ("paper", "fitted", "transfer"):
        base = SelectionConfig.from_selector(name)
        other = "prior" if base.first == "centre" else "centre"
        out[f"{name}/{base.first}"] = base
        out[f"{name}/{other}"] = replace(base, first=other)
    out["kmedian"] = "kmedian"
    out["structure_oracle"] = "structure_oracle"
    out["oracle_greedy"] = "oracle_greedy"
    return out


def _gp_sample(rng, emb: np.ndarray, length: float) -> np.ndarray:
    d2 = np.sum((emb[:, None] - emb[None]) ** 2, axis=-1)
    K = np.exp(-0.5 * d2 / length**2) + 1e-9 * np.eye(len(emb))
    return np.linalg.cholesky(K) @ rng.standard_normal(len(emb))


def layout(name: str, rng) -> ContextSpace:
    if name in ("paper2d", "wind3d"):
        return ContextSpace.paper(name)
    pts = rng.uniform(size=(13, 2))
    return ContextSpace.from_features([f"c{i}" for i in range(13)], pts, ("x", "y"))


def synthetic_table(rng, emb: np.ndarray, slope: float, smooth: float, aniso: float,
                    noise: float) -> tuple[np.ndarray, np.ndarray]:
    """(13, 13) loss table of the generator in the module docstring, and J0 (13,)."""
    n, d = emb.shape
    own = 1.0 + 0.1 * _gp_sample(rng, emb, smooth)
    hard = rng.uniform() * 0.1 * _gp_sample(rng, emb, smooth)
    rho = rng.uniform(0.0, 0.5)
    vary = 1.0 + rho * np.tanh(_gp_sample(rng, emb, smooth))
    q, _ = np.linalg.qr(rng.standard_normal((d, d)))
    metric = q @ np.diag([aniso] + [1.0] * (d - 1))
    delta = emb[None, :, :] - emb[:, None, :]
    dist = np.linalg.norm(delta @ metric, axis=-1)
    h = dist ** rng.uniform(1.0, 2.0)
    h *= np.linalg.norm(delta, axis=-1).mean() / h.mean()
    V = own[:, None] + hard[None, :] + slope * vary[:, None] * h
    return V + noise * rng.standard_normal((n, n)), own


def structure_oracle(V: np.ndarray, own: np.ndarray, smooth: float, emb: np.ndarray,
                     budget: int) -> tuple[int, ...]:
    """A reference, not a selector: knows the whole table except J0 at untrained contexts,
    which it predicts by J0's exact GP posterior (the generator's kernel); picks by the expected
    coverage gain (first pick: the lowest expected mean loss). What a perfect transfer model
    could reach when the own-context quality must be explored."""
    rest = V - own[:, None]
    d2 = np.sum((emb[:, None] - emb[None]) ** 2, axis=-1)
    K = 0.01 * np.exp(-0.5 * d2 / smooth**2) + 1e-9 * np.eye(len(emb))
    order: list[int] = []
    for _ in range(budget):
        if not order:
            order.append(int(np.argmin((1.0 + rest).mean(axis=1))))
            continue
        Kt = K[np.ix_(order, order)]
        w = np.linalg.solve(Kt, K[order]).T  # (n, k)
        mu = 1.0 + w @ (own[order] - 1.0)
        sd = np.sqrt(np.maximum(np.diag(K) - np.sum(w * K[:, order], axis=1), 0.0))
        gain = expected_gain(mu[:, None] + rest, np.broadcast_to(sd[:, None], V.shape),
                             V[order].min(axis=0))
        gain[order] = -np.inf
        order.append(int(np.argmax(gain)))
    return tuple(order)


def _subset_stats(V: np.ndarray, ks) -> dict[int, tuple[float, float]]:
    """K -> (mean coverage over all K-subsets, best coverage), by enumeration."""
    out = {}
    for k in ks:
        cov = np.array([V[list(s)].min(axis=0).mean()
                        for s in itertools.combinations(range(V.shape[0]), k)])
        out[k] = (float(cov.mean()), float(cov.min()))
    return out


def score(V: np.ndarray, space: ContextSpace, selectors: dict,
          oracle_info: tuple[np.ndarray, float] | None = None) -> dict[str, list[float]]:
    """selector -> gap closed at each K of KS (NaN where the gap vanishes); `oracle_info`
    (J0, smooth) of a synthetic table adds the structure oracle."""
    stats = _subset_stats(V, KS)
    K = max(KS)
    out = {}
    for name, how in selectors.items():
        if how == "kmedian":
            order = kmedian_greedy(space.embedding, K)
        elif how == "oracle_greedy":
            order = oracle_greedy(V, K)
        elif how == "structure_oracle":
            if oracle_info is None:
                continue
            order = structure_oracle(V, *oracle_info, space.embedding, K)
        else:
            order = select_contexts(space, K, lambda i: V[i], how).order
        cover = np.minimum.accumulate(V[list(order)], axis=0).mean(axis=1)
        out[name] = [(stats[k][0] - cover[k - 1]) / (stats[k][0] - stats[k][1])
                     if stats[k][0] - stats[k][1] > 1e-9 else float("nan") for k in KS]
    return out


def _interval(x: np.ndarray, rng, B: int = 2000) -> tuple[float, float, float, int]:
    x = x[np.isfinite(x)]
    if x.size == 0:
        return float("nan"), float("nan"), float("nan"), 0
    boot = rng.choice(x, size=(B, x.size), replace=True).mean(axis=1)
    lo, hi = np.percentile(boot, [2.5, 97.5])
    return float(x.mean()), float(lo), float(hi), int(x.size)


def _grouped(results: list[dict], key) -> list[tuple]:
    """(group, its results) in group order."""
    groups: dict = {}
    for r in results:
        groups.setdefault(key(r), []).append(r)
    return sorted(groups.items())


def summarise(results: list[dict], key, selectors, seed: int = 0) -> dict:
    """group -> selector -> K -> {mean, lo, hi, n} over the problems of each group."""
    rng = np.random.default_rng(seed)
    out = {}
    for g, rs in _grouped(results, key):
        out[g] = {}
        for name in selectors:
            arr = np.array([r["gap"][name] for r in rs])  # (problems, K)
            out[g][name] = {k: dict(zip(("mean", "lo", "hi", "n"), _interval(arr[:, j], rng),
                                        strict=True)) for j, k in enumerate(KS)}
    return out


def paired(results: list[dict], key, selectors, reference: str, seed: int = 1) -> dict:
    """group -> selector -> K -> {mean, lo, hi, n} of (selector - reference) per problem."""
    rng = np.random.default_rng(seed)
    out = {}
    for g, rs in _grouped(results, key):
        ref = np.array([r["gap"][reference] for r in rs])
        out[g] = {name: {k: dict(zip(("mean", "lo", "hi", "n"),
                                     _interval(np.array([r["gap"][name] for r in rs])[:, j]
                                               - ref[:, j], rng), strict=True))
                         for j, k in enumerate(KS)}
                  for name in selectors if name != reference}
    return out


def _print(title: str, summary: dict, selectors) -> None:
    print(f"\n{title}: gap closed, mean [95 % bootstrap interval] over problems")
    head = " ".join(f"{'K=' + str(k):>17s}" for k in KS)
    for g, by in summary.items():
        n = by[next(iter(selectors))][3]["n"]
        print(f"-- {g} ({n} problems)\n{'selector':18s}{head}")
        for name in selectors:
            cells = " ".join(f"{100 * c['mean']:5.0f} [{100 * c['lo']:4.0f},{100 * c['hi']:4.0f}]"
                             if c["n"] else f"{'-':>17s}" for c in by[name].values())
            print(f"{name:18s}{cells}")


def real_tables(paths) -> list[tuple[str, np.ndarray, ContextSpace]]:
    """(path, V, space) of each usable real table; unusable ones are reported and skipped."""
    from cnmhe.world import CONTEXT_NAMES, context_by_name

    out = []
    for p in paths:
        V = PerformanceTable.load(p)
        names = list(V.context_names)
        if list(V.model_names) != names or not set(names) <= set(CONTEXT_NAMES) \
                or not np.all(np.isfinite(V.values)):
            print(f"skipping {p}: needs a full square V (model i on context i) over the "
                  "world's contexts, no NaN")
            continue
        out.append((str(p), np.asarray(V.values),
                    ContextSpace.paper(contexts=[context_by_name(c) for c in names])))
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--quick", action="store_true", help="2 problems per cell (about a minute)")
    ap.add_argument("--problems", type=int, default=8, help="problems per cell of the grid")
    ap.add_argument("--seed", type=int, default=0,
                    help="problem set: 0 (default) reports, 1000 was used to tune the knobs")
    ap.add_argument("--table", action="append", default=[], help="a real V.json (repeatable)")
    ap.add_argument("--json", default=None, help="write the figures to this JSON file")
    args = ap.parse_args(argv)
    per_cell = 2 if args.quick else args.problems
    if per_cell < 1:
        ap.error(f"--problems must be >= 1, got {args.problems}")
    selectors = _selectors()
    rng = np.random.default_rng(args.seed)
    results, t0 = [], time.perf_counter()
    cells = list(itertools.product(SLOPES, SMOOTH, ANISO, NOISE))
    for p, (slope, smooth, aniso, noise) in enumerate(cells * per_cell):
        lay = LAYOUTS[p % len(LAYOUTS)]
        space = layout(lay, rng)
        V, own = synthetic_table(rng, space.embedding, slope, smooth, aniso, noise)
        results.append({"slope": slope, "smooth": smooth, "aniso": aniso, "noise": noise,
                        "layout": lay, "gap": score(V, space, selectors, (own, smooth))})
    wall = time.perf_counter() - t0
    by_slope = summarise(results, lambda r: f"slope {r['slope']:g}", selectors)
    _print("Synthetic tables by transfer slope", by_slope, selectors)
    others = {}
    for factor in ("smooth", "aniso", "noise", "layout"):
        others[factor] = summarise(results, lambda r, f=factor: f"{f} {r[f]}", selectors)
    ref = "paper/centre"
    diff = paired(results, lambda r: f"slope {r['slope']:g}", selectors, ref)
    _print(f"Paired difference to the paper's acquisition ({ref}), points of gap closed", diff,
           [s for s in selectors if s != ref])
    k3 = {g: {s: by_slope[g][s][3]["mean"] for s in selectors} for g in by_slope}
    print("\nAt K = 3 by factor (mean gap closed, %):")
    names = list(selectors)
    print(f"{'group':16s}" + "".join(f"{s:>16s}" for s in names))
    for summ in [by_slope, *others.values()]:
        for g, by in summ.items():
            print(f"{g:16s}" + "".join(f"{100 * by[s][3]['mean']:16.0f}" for s in names))
    real = {}
    tables = real_tables(args.table)
    if not args.table:
        print("\nreal tables: none given (pass a bank's V.json with --table)")
    for path, V, space in tables:
        gap = score(V, space, selectors)
        real[path] = gap
        print(f"\nreal table {path}: gap closed (%) at K = {KS}")
        for s in gap:
            print(f"{s:18s}" + " ".join(f"{100 * g:6.0f}" for g in gap[s]))
    print(f"\n{len(results)} synthetic problems in {wall:.0f} s; random = mean over all K-subsets,"
          " best = brute force; the first pick rule after the slash")
    res = {"config": {"ks": KS, "slopes": SLOPES, "smooth": SMOOTH, "aniso": ANISO,
                      "noise": NOISE, "layouts": LAYOUTS, "problems_per_cell": per_cell,
                      "seed": args.seed, "interval": "95 % bootstrap percentile, 2000"},
           "selectors": names, "groups": {"slope": by_slope, **others}, "k3": k3,
           "paired_vs_paper": diff,
           "real": real, "wall_s": wall, "machine": platform.machine(),
           "cnmhe": cnmhe.__version__}
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(res, fh, indent=1)
    return res


if __name__ == "__main__":
    with threadpool_limits(1):  # small matrices: one BLAS thread is faster on shared cores
        main()
