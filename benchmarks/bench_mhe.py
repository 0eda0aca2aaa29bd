"""Speed of the MHE, its analytic gradient and a NeuroMHE training step (N = 10 by default).

Prints a table of ms per call (median of repeats, after warm-up, with block_until_ready) and
steps/s, single and batched (vmap over B windows), and writes a JSON summary with --json:

    python benchmarks/bench_mhe.py --json runs/bench_mhe.json

Rows: "solve" (one MHE step), "gradient" (the auxiliary MHE's X = dxhat/dtheta of a solved
step), "solve+gradient" (both, as training calls them) and "train step": exactly what training
runs per frame, `LearningNeuroMHE.update` (features, theta by the network, solve and X, the
supervised loss and its chain rule of Eq. 9, clipping and one Adam step); "VJP, X route" and
"VJP, adjoint": what closed-loop training runs per frame, one solve and its custom VJP (the
gradient in theta and the window's data), theta's cotangent by the auxiliary MHE's 25
columns (the route before 2026-12) or by the one-column adjoint (the default).
Keys: solve_grad_ms_single, estimator_steps_per_s_batched (the solve alone),
solve_grad_steps_per_s_batched (solve and gradient, as training runs them),
train_step_ms_single, solve_grad_ms_in_scan (per step inside a lax.scan, as the closed loop
runs it), plus every row of the table. The windows come from a synthetic flight of the MHE's
own model (hover with sinusoidal rates, noisy measurements), so that every solve
is a realistic warm-started one. With --closed-loop: the closed-loop training update of one
context (`closed_loop` in the JSON: seconds per update, ms per 2 s window) and, with --cl-train,
one context trained end to end.
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp

import cnmhe
from cnmhe.estimation import (
    DownlinkMeas,
    FrameInfo,
    MHEConfig,
    WeightMap,
    default_theta,
    mhe_init,
    mhe_sensitivity,
    mhe_step,
    mhe_step_and_sensitivity,
)
from cnmhe.estimation._mhe_model import ModelParams, TransitionInputs, step
from cnmhe.estimation._mhe_vjp import ThetaRoute, solve_mhe
from cnmhe.experiments import ClosedLoopTraining, train_closed_loop
from cnmhe.learning import LossConfig, TrainConfig, build_net, learner
from cnmhe.runtime import shard_batch
from cnmhe.world import default_lab

cnmhe.configure()  # float64, CPU devices, compile cache: before any array


def synthetic_packets(cfg: MHEConfig, T: int, seed: int = 0
                      ) -> tuple[DownlinkMeas, FrameInfo]:
    """(packets, frame infos) of T frames of a hover with sinusoidal body rates and a constant
    wind force (the infos carry the true disturbance, the supervised loss's target)."""
    params = ModelParams.from_vehicle(cfg.vehicle)
    m, J = params.mass, params.inertia
    key = jax.random.PRNGKey(seed)

    def body(x, t):
        M = J * (-5.0 * x[6:9] + 5.0 * jnp.array([jnp.sin(3 * t), jnp.cos(2 * t), jnp.sin(t)]))
        u = TransitionInputs(jnp.asarray(m * 9.81), M, jnp.eye(3), jnp.asarray(1.0))
        x = step(params, x, u, jnp.zeros(6), cfg.dt)
        x = x.at[0:3].multiply(0.98)  # keep the velocity bounded (a crude position loop)
        return x, (x, M)

    x0 = jnp.zeros(12).at[3:6].set(jnp.array([0.02, -0.01, 0.0]))
    xs, Ms = jax.lax.scan(body, x0, jnp.arange(T) * cfg.dt)[1]
    noise = 0.02 * jax.random.normal(key, (T, 6))
    q = jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (T, 1))
    meas = DownlinkMeas(xs[:, :3] + noise[:, :3], xs[:, 6:9] + noise[:, 3:], q,
                        jnp.full(T, m * 9.81), Ms, jnp.ones(T, bool))
    t = jnp.arange(T) * cfg.dt
    info = FrameInfo(t, jnp.zeros((T, 3)), jnp.zeros((T, 3)), jnp.zeros((T, 3)), xs[:, 3:6],
                     xs[:, 9:12], jnp.zeros(T, jnp.int32))
    return meas, info


def solve_vjp(cfg: MHEConfig, route: ThetaRoute):
    """The backward pass closed-loop training runs per frame: the gradient of <x, cot> through
    one window's solve (its custom VJP) in theta, the measurements, the inputs and the prior,
    with theta's cotangent by `route`."""
    def grads(sol, theta, cot):
        def value(theta, y, u, xbar):
            window = sol.window._replace(y=y, u=u, xbar=xbar)
            res = solve_mhe(cfg.model, cfg.dt, window, theta * cfg.theta_scale(), sol.xhat,
                            sol.w, horizon=cfg.horizon, r11=cfg.r11, eps=cfg.eps,
                            iterations=cfg.iterations, theta_route=route)
            return jnp.sum(res.x * cot)
        w = sol.window
        return jax.grad(value, argnums=(0, 1, 2, 3))(theta, w.y, w.u, w.xbar)
    return grads


def timed(fn, *args, repeats: int) -> float:
    """Median wall time of fn(*args) in ms after two warm-up calls."""
    for _ in range(2):
        jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times)


def closed_loop_rows(repeats: int, train_one: bool) -> dict:
    """Time the closed-loop training update of one context (tailwind_high's route, the default
    2 s windows) and, with `train_one`, one context trained end to end (fixed theta, then the
    network, compiles included)."""
    lab = default_lab()
    ctx = lab.context_by_name("tailwind_high")
    cfg = TrainConfig(net="fixed")
    src = ClosedLoopTraining([ctx], cfg, lab)
    nets = [build_net("fixed", jax.random.key(0), WeightMap(), src.mhe.dt)]
    opts = [cfg.optimiser.init(eqx.filter(nets[0], eqx.is_array))]
    t0 = time.perf_counter()
    src.run(0, nets, opts, [True])
    first = time.perf_counter() - t0
    times = []
    for s in range(repeats):
        t0 = time.perf_counter()
        src.run(s, nets, opts, [True])
        times.append(time.perf_counter() - t0)
    update = statistics.median(times)
    out = {"update_s": update, "windows": src.n_windows, "window_frames": src.frames,
           "per_window_ms": 1e3 * update / src.n_windows, "first_update_s": first}
    print(f"closed-loop update, one context: {update:.2f} s for {src.n_windows} windows of "
          f"{src.frames * src.loop.frame_dt:.0f} s ({out['per_window_ms']:.0f} ms per window; "
          f"the first, compiling, {first:.0f} s)")
    if train_one:
        t0 = time.perf_counter()
        res, starts = train_closed_loop([ctx], TrainConfig(), lab=lab)
        out["one_context_trained_s"] = time.perf_counter() - t0
        out["episodes"] = {"fixed": len(starts[0].curve), "network": len(res[0].curve)}
        print(f"one context trained (fixed theta, then the network; compiles included): "
              f"{out['one_context_trained_s']:.0f} s, episodes {out['episodes']}")
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--horizon", type=int, default=10, help="N (the window has N + 1 samples)")
    ap.add_argument("--iterations", type=int, default=3, help="Gauss-Newton iterations")
    ap.add_argument("--tol", type=float, default=1e-9, help="relative KKT tolerance")
    ap.add_argument("--batch", type=int, default=256, help="windows per batched call")
    ap.add_argument("--repeats", type=int, default=500, help="timed calls per single row")
    ap.add_argument("--json", type=Path, default=None, help="write the summary here")
    ap.add_argument("--quick", action="store_true", help="single calls only (no lax.scan or "
                                                         "batched rows): a smoke run")
    ap.add_argument("--closed-loop", action="store_true",
                    help="also time the closed-loop training step (one context's route: a "
                         "forward flight, its 2 s windows re-flown in reverse mode, one Adam "
                         "step) and, with --cl-train, one context trained end to end")
    ap.add_argument("--cl-train", action="store_true", help="with --closed-loop: train "
                                                            "tailwind_high (both stages)")
    args = ap.parse_args(argv)
    if args.horizon < 1 or args.batch < 1 or args.repeats < 1:
        ap.error("--horizon, --batch and --repeats must be positive")

    cfg = MHEConfig(horizon=args.horizon, iterations=args.iterations, tol=args.tol)
    wm = WeightMap(horizon=cfg.horizon, r11=cfg.r11)
    theta = jnp.asarray(default_theta(cfg.dt))
    # The learning NeuroMHE as training builds it for a window loss (the supervised one).
    train_cfg = TrainConfig(horizon=cfg.horizon, loss=LossConfig(kind="supervised"))
    net = build_net(train_cfg.net, jax.random.key(train_cfg.init_seed), wm, cfg.dt)
    est = learner(train_cfg, cfg, train_cfg.loss.as_loss(), net,
                  train_cfg.optimiser.init(eqx.filter(net, eqx.is_array)), delay=1)

    # Warm states (full window, known targets), and one more frame to step with.
    packets, infos = synthetic_packets(cfg, 3 * (cfg.horizon + 1) + 1)
    frame = lambda k: (jax.tree.map(lambda a: a[k], packets), jax.tree.map(lambda a: a[k], infos))
    state, learn = mhe_init(cfg), est.init()
    warm = jax.jit(lambda s, m: mhe_step(cfg, s, m, theta))
    warm_learn = eqx.filter_jit(lambda st, m, i: est.update(st, m, i)[0])
    for k in range(packets.f.shape[0] - 1):
        state, _ = warm(state, frame(k)[0])
        learn = warm_learn(learn, *frame(k))
    meas, info = frame(-1)
    _, sol = warm(state, meas)

    def train_step(st, m, i):  # exactly what training runs per frame
        return est.update(st, m, i)[0]

    fns = {
        "solve": (lambda s, m: mhe_step(cfg, s, m, theta), (state, meas)),
        "gradient": (lambda so: mhe_sensitivity(cfg, so, theta), (sol,)),
        "solve+gradient": (lambda s, m: mhe_step_and_sensitivity(cfg, s, m, theta),
                           (state, meas)),
        "train step": (train_step, (learn, meas, info)),
        # closed-loop training's backward pass through one solve, both routes to theta
        "VJP, X route": (solve_vjp(cfg, "sensitivity"), (sol, theta, sol.xhat)),
        "VJP, adjoint": (solve_vjp(cfg, "adjoint"), (sol, theta, sol.xhat)),
    }
    # The same steps as the closed loop runs them: a lax.scan over S packets, per step. The jit
    # call of a single step also pays the dispatch of its ~40 input and output buffers.
    S = 100
    seq = jax.tree.map(lambda a: jnp.broadcast_to(a, (S,) + a.shape), meas)
    info_seq = jax.tree.map(lambda a: jnp.broadcast_to(a, (S,) + a.shape), info)
    scans = {
        "solve": lambda s, ms: jax.lax.scan(
            lambda c, m: (mhe_step(cfg, c, m, theta)[0], None), s, ms)[0],
        "solve+gradient": lambda s, ms: jax.lax.scan(
            lambda c, m: (mhe_step_and_sensitivity(cfg, c, m, theta)[0], None), s, ms)[0],
        "train step": lambda st, ms, infos: jax.lax.scan(
            lambda c, mi: (train_step(c, *mi), None), st, (ms, infos))[0],
    }
    scan_args = {"solve": (state, seq), "solve+gradient": (state, seq),
                 "train step": (learn, seq, info_seq)}
    B = args.batch
    batch = lambda t: jax.tree.map(lambda a: jnp.broadcast_to(a, (B,) + a.shape), t)
    # All single calls first, then the scans, then the batches: a batched call leaves large
    # buffers behind that slow the next small one down.
    single = {name: timed(jax.jit(fn), *fargs, repeats=args.repeats)
              for name, (fn, fargs) in fns.items()}
    in_scan = ({} if args.quick else
               {name: timed(jax.jit(scans[name]), *scan_args[name], repeats=10) / S
                for name in scans})
    rows = []
    for name, (fn, fargs) in fns.items():
        # train step: B independent learners; the batch split over the CPU devices as
        # cnmhe's batched runs do (`shard_batch`)
        bargs = shard_batch(tuple(batch(a) for a in fargs))
        batched = (float("nan") if args.quick else
                   timed(jax.jit(jax.vmap(fn)), *bargs, repeats=max(5, args.repeats // 20)))
        rows.append({"name": name, "single_ms": single[name], "single_per_s": 1e3 / single[name],
                     "in_scan_ms": in_scan.get(name, float("nan")), "batched_ms": batched,
                     "batched_per_s": 1e3 * B / batched})

    print(f"MHE benchmark: N = {cfg.horizon}, {cfg.iterations} Gauss-Newton iterations, "
          f"batch {B}, {jax.devices()[0].platform}, {jax.device_count()} device(s); "
          "median ms per call")
    print(f"{'':16s} {'single':>9s} {'single /s':>10s} {'in scan':>9s} {'batch':>9s} "
          f"{'batch /s':>10s}")
    for r in rows:
        print(f"{r['name']:16s} {r['single_ms']:9.3f} {r['single_per_s']:10.0f} "
              f"{r['in_scan_ms']:9.3f} {r['batched_ms']:9.2f} {r['batched_per_s']:10.0f}")
    by = {r["name"]: r for r in rows}
    summary = {
        "solve_grad_ms_single": by["solve+gradient"]["single_ms"],
        "solve_grad_ms_in_scan": by["solve+gradient"]["in_scan_ms"],
        "estimator_steps_per_s_batched": by["solve"]["batched_per_s"],  # the solve alone
        "solve_grad_steps_per_s_batched": by["solve+gradient"]["batched_per_s"],
        "train_step_ms_single": by["train step"]["single_ms"],
        "horizon": cfg.horizon, "iterations": cfg.iterations, "tol": cfg.tol, "batch": B,
        "rows": rows,
    }
    if args.closed_loop:
        summary["closed_loop"] = closed_loop_rows(max(2, min(args.repeats, 5)), args.cl_train)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(args.json.suffix + ".tmp")
        tmp.write_text(json.dumps(summary, indent=2))
        tmp.replace(args.json)  # atomic
    return summary


if __name__ == "__main__":
    main()
