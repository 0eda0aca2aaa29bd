"""Where the MHE step spends its time: XLA's cost, the counted flops, the compile time and the
run time of the solve's parts, of the auxiliary-MHE gradient and of both together, for one
window and for a batch, and the flop rate each part reaches against a measured peak.

    python benchmarks/profile_mhe.py [--batch 256] [--quick] [--json PATH]

The windows are real: a batch of figure-8 flights (environment 3, one seed each, the base
method's loop) is flown frame by frame and its downlink packets, as the off-board side receives
them, are fed to the MHE of the training setting (`MHEConfig()`: N = 10, 3 Gauss-Newton
iterations, tol 1e-9; the hand-tuned weights `default_theta`) from its first packet on; after
`--warm` packets, the next `--steps` packets and the estimator states they meet are the inputs
of every part. Parts (src/cnmhe/estimation): the weight schedule; the solve (`solve_window`)
and its pieces — the three translational chains' one exact step (`gauss_newton_trans`), one
Gauss-Newton iteration of the rotational block (`gauss_newton_rot`, run `iterations` times),
the KKT residual (`_kkt_fast`); `mhe_step` (push, solve, divergence guard); the gradient
(`mhe_sensitivity`) and its rotational Jacobians and costate Hessians; `mhe_step_and_sensitivity`.

Columns as in profile_frame.py (whose tools this script shares): XLA's `cost_analysis()` of
the one-call program (it counts a loop body once), the jaxpr's flops with every loop multiplied
out ("counted"), the compile time with the compilation cache off, and the median time per call:
a lone jitted call, per call inside a `lax.scan` over the windows (the state threaded where the
part has one), and per window of a vmapped batch split over the CPU devices. The second table
divides the counted flops by those times and compares them with the peak of this machine as
measured here: a float64 matrix product (XLA's dot, all cores) for flops; beside it the
streaming rate of a 64 MB update (main memory) and XLA's bytes accessed of each batched call
per second (the parts' data fit in cache, so these can exceed the streaming rate).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))  # profile_frame.py, beside this file

import cnmhe  # noqa: E402
from cnmhe.estimation import (  # noqa: E402
    DownlinkMeas,
    MHEConfig,
    ZeroEstimator,
    default_theta,
    mhe_init,
    mhe_sensitivity,
    mhe_step,
    mhe_step_and_sensitivity,
    weight_schedule,
)
from cnmhe.estimation._mhe_model import NW, step  # noqa: E402
from cnmhe.estimation._mhe_rot import rot_costate_hessian, rot_jacobians  # noqa: E402
from cnmhe.estimation._mhe_solver import (  # noqa: E402
    _kkt_fast,
    gauss_newton_rot,
    gauss_newton_trans,
    solve_window,
)
from cnmhe.runtime import shard_batch  # noqa: E402
from cnmhe.sim import (  # noqa: E402
    LoopConfig,
    environment_scenario,
    frame_keys,
    init_carry,
    link_step,
    run_frames,
    sim_keys,
    stack_scenarios,
)
from profile_frame import (  # noqa: E402
    _REFS,
    Row,
    build,
    machine,
    median_s,
    no_compile_cache,
    profile_part,
)

cnmhe.configure()  # float64, CPU devices, compile cache: before any array


def flight_packets(B: int, n: int):
    """(B, n) downlink packets of B base-method figure-8 flights, as the off-board side
    receives them (after the radio link), frame by frame."""
    cfg, est = LoopConfig.default(), ZeroEstimator()
    sc_b = shard_batch(stack_scenarios([environment_scenario(3, "figure8")] * B))
    keys = shard_batch(sim_keys(np.arange(B)))
    one = lambda k: sc_b._replace(**{f: getattr(sc_b, f)[:, k:k + 1] for f in _REFS})
    carry = jax.jit(jax.vmap(init_carry, (None, None, 0, 0)), static_argnums=1)(
        cfg, est, one(0), keys)

    def receive(c, k):
        _, _, k_l, _ = frame_keys(c.key, k)
        _, d, ok = link_step(cfg.downlink, c.downlink, c.down_out, jax.random.uniform(k_l))
        return DownlinkMeas(d.nav.v_w, d.nav.omega_b, d.nav.q_wb, d.f, d.M_b, ok)

    recv = jax.jit(jax.vmap(receive, (0, None)))
    fly = jax.jit(jax.vmap(lambda c, sc, k: run_frames(cfg, est, sc, c, k)[0], (0, 0, None)))
    packets = []
    for k in range(n):
        packets.append(recv(carry, k))
        carry = fly(carry, one(k), jnp.asarray(k))
    return jax.tree.map(lambda *a: jnp.stack(a, 1), *packets)


def windows(cfg: MHEConfig, theta, packets, warm: int):
    """The MHE run over every flight's packets from its first: (the states packets warm.. meet,
    those packets, the problems they pose: `_problem`), each (B, n - warm, ...)."""
    def run(meas):
        def body(s, m):
            new, problem = _problem(cfg, theta, s, m)
            return new, (s, problem)
        s0 = mhe_init(cfg, jax.tree.map(lambda a: a[0], meas))
        return jax.lax.scan(body, s0, meas)[1]

    states, problems = jax.jit(jax.vmap(run))(packets)
    cut = lambda t: jax.tree.map(lambda a: a[:, warm:], t)
    return cut(states), cut(packets), cut(problems)


# The parts, in profile_frame's form step(model, const, shared, state, x) -> (state, out), with
# model = (cfg, theta) and x = (the state the packet meets, the packet) for the stateless ones.

def _problem(cfg: MHEConfig, theta, state, meas):
    """mhe_step and what it solved for this packet: (new state, (window, weights, x_init,
    w_init, solution))."""
    new, sol = mhe_step(cfg, state, meas, theta)
    th = theta * cfg.theta_scale()
    weights = weight_schedule(th, cfg.horizon, cfg.r11, cfg.eps)
    u_last = jax.tree.map(lambda a: a[-1], sol.window.u)
    x_end = step(cfg.model, state.x[-1], u_last, jnp.zeros(NW), cfg.dt)
    x_init = jnp.concatenate([state.x[1:], x_end[None]], 0)
    w_init = jnp.concatenate([state.w[1:], jnp.zeros((1, NW))], 0)
    return new, (sol.window, weights, x_init, w_init, sol)


def p_weights(model, const, shared, state, x):
    cfg, theta = model
    return state, weight_schedule(theta * cfg.theta_scale(), cfg.horizon, cfg.r11, cfg.eps)


def p_trans(model, const, shared, state, x):
    cfg, _ = model
    window, weights, x_init, w_init, _ = x
    return state, gauss_newton_trans(cfg.model, cfg.dt, window, weights, x_init, w_init)


def p_rot(model, const, shared, state, x):
    cfg, _ = model
    window, weights, x_init, w_init, _ = x
    return state, gauss_newton_rot(cfg.model, cfg.dt, window, weights, x_init[:, 6:],
                                   w_init[:, 3:])


def p_kkt(model, const, shared, state, x):
    cfg, _ = model
    window, weights, _, _, sol = x
    return state, _kkt_fast(cfg.model, cfg.dt, window, weights, sol.xhat, sol.w, sol.lam)


def p_solve(model, const, shared, state, x):
    cfg, _ = model
    window, weights, x_init, w_init, _ = x
    return state, solve_window(cfg.model, cfg.dt, window, weights, x_init, w_init,
                               cfg.iterations)


def p_step(model, const, shared, state, meas):
    cfg, theta = model
    state, sol = mhe_step(cfg, state, meas, theta)
    return state, sol.x_new


def p_derivs(model, const, shared, state, x):
    cfg, theta = model
    sol = x[4]
    xr, wr, lr = sol.xhat[:-1, 6:], sol.w[:, 3:], sol.lam[:, 6:]
    u = sol.window.u
    F, G = jax.vmap(rot_jacobians, (None, 0, 0, 0, None))(cfg.model, xr, u, wr, cfg.dt)
    H = jax.vmap(rot_costate_hessian, (None, 0, 0, 0, 0, None))(cfg.model, xr, u, wr, lr,
                                                                 cfg.dt)
    return state, (F, G, H)


def p_grad(model, const, shared, state, x):
    cfg, theta = model
    return state, mhe_sensitivity(cfg, x[4], theta)


def p_step_grad(model, const, shared, state, meas):
    cfg, theta = model
    state, sol, X = mhe_step_and_sensitivity(cfg, state, meas, theta)
    return state, (sol.x_new, X[-1])


# row name -> (step, calls per MHE step, threads the estimator state)
PARTS = {
    "weights: weight_schedule": (p_weights, 1, False),
    "solve: chains, 1 exact step": (p_trans, 1, False),
    "solve: rot. block, 1 GN iter.": (p_rot, 0, False),
    "solve: KKT residual": (p_kkt, 1, False),
    "solve_window (all)": (p_solve, 1, False),
    "mhe_step (push+solve+guard)": (p_step, 1, True),
    "grad: rot. Jacobians+Hessians": (p_derivs, 1, False),
    "grad: mhe_sensitivity (all)": (p_grad, 1, False),
    "mhe_step_and_sensitivity": (p_step_grad, 1, True),
}


def peaks(n: int, repeats: int) -> dict:
    """Measured float64 peaks of this machine: a matrix product (flop/s, XLA's dot on all
    cores) and a streaming update of a large array (bytes/s)."""
    a = jnp.asarray(np.random.default_rng(0).standard_normal((n, n)))
    mm = build(lambda a: a @ a, a)
    v = jnp.ones(8 << 20)  # 64 MB
    st = build(lambda v: v * 1.000001 + 1.0, v)
    return {"flop_per_s": 2.0 * n**3 / median_s(mm, repeats), "matmul_n": n,
            "bytes_per_s": 2.0 * v.size * 8 / median_s(st, repeats)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--batch", type=int, default=256, help="windows of the batched rows")
    ap.add_argument("--warm", type=int, default=30, help="packets before the profiled ones")
    ap.add_argument("--steps", type=int, default=25, help="packets (windows) profiled")
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per row (batched: /4)")
    ap.add_argument("--only", action="append", default=[], metavar="TEXT",
                    help="profile only the parts whose name contains TEXT (repeatable)")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: batch 2, 12 + 2 packets, 2 repeats, no lone calls (its "
                         "time is compiles: a few minutes on 2 cores, less with --only)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.warm, args.steps, args.repeats = 2, 12, 2, 2
    if min(args.batch, args.warm, args.steps, args.repeats) < 1:
        ap.error("--batch, --warm, --steps and --repeats must be positive")
    restore = no_compile_cache()
    try:
        return _run(args)
    finally:
        restore()


def _run(args) -> dict:
    t_start = time.perf_counter()
    B, S = args.batch, args.steps
    cfg = MHEConfig()
    theta = jnp.asarray(default_theta(cfg.dt))
    packets = flight_packets(B, args.warm + S)
    states, meas, problems = windows(cfg, theta, packets, args.warm)
    states, meas, problems = shard_batch((states, meas, problems))
    shared = jnp.arange(S)
    rows: dict[str, Row] = {}
    for name, (part, calls, stateful) in PARTS.items():
        if args.only and not any(o in name for o in args.only):
            continue
        st, xs = (states, meas) if stateful else ((), problems)
        rows[name] = profile_part(name, part, calls or cfg.iterations, (cfg, theta),
                                  jnp.zeros((B,)), shared, st, xs, args.repeats,
                                  min_calls=100, lone=not args.quick)
    peak = peaks(512 if args.quick else 1024, args.repeats)
    cores = jax.device_count()
    rates = {}
    for name, r in rows.items():
        flops = r.counted_kflop * 1e3
        single, batch = flops / (r.scan_us * 1e-6), flops / (r.batch_us * 1e-6)
        rates[name] = {"gflop_per_s_single": single / 1e9, "gflop_per_s_batch": batch / 1e9,
                       "peak_share_single": single / (peak["flop_per_s"] / cores),
                       "peak_share_batch": batch / peak["flop_per_s"],
                       "gbyte_per_s_batch": r.xla_kB * 1e3 / (r.batch_us * 1e-6) / 1e9}
    solve_grad = rows.get("mhe_step_and_sensitivity")
    res = {
        "rows": [r.__dict__ for r in rows.values()], "rates": rates, "peak": peak,
        "batch": B, "steps": S, "warm": args.warm, "horizon": cfg.horizon,
        "iterations": cfg.iterations, "tol": cfg.tol,
        "solve_grad_per_s_batch": 1e6 / solve_grad.batch_us if solve_grad else None,
        "machine": machine(), "jax": jax.__version__, "cnmhe": cnmhe.__version__,
        "wall_s": time.perf_counter() - t_start,
    }
    print_tables(res)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2))
    return res


def print_tables(res: dict) -> None:
    print(f"MHE step, N = {res['horizon']}, {res['iterations']} Gauss-Newton iterations, "
          f"batch {res['batch']}, {res['machine']}; times per call, us")
    print(f"{'part':30s} {'n':>2s} {'XLA':>8s} {'counted':>8s} {'XLA':>7s} {'compile s':>11s} "
          f"{'lone':>7s} {'in scan':>8s} {'batch':>8s}")
    print(f"{'':30s} {'':>2s} {'kflop':>8s} {'kflop':>8s} {'kB':>7s} {'1':>5s} {'B':>5s} "
          f"{'call':>7s} {'1':>8s} {'/window':>8s}")
    for r in res["rows"]:
        print(f"{r['name']:30s} {r['calls']:2d} {r['xla_kflop']:8.1f} {r['counted_kflop']:8.1f} "
              f"{r['xla_kB']:7.1f} {r['compile_s']:5.2f} {r['batch_compile_s']:5.1f} "
              f"{r['lone_us']:7.1f} {r['scan_us']:8.2f} {r['batch_us']:8.3f}")
    p = res["peak"]
    print()
    cores = res["machine"].split(",")[1].split("x")[0].strip()
    print(f"Rates (counted flops / time) against the peaks measured here: "
          f"{p['flop_per_s'] / 1e9:.1f} GFLOP/s")
    print(f"(f64 matmul n = {p['matmul_n']}, all cores; single rows: / {cores}); "
          f"streaming 64 MB: {p['bytes_per_s'] / 1e9:.1f} GB/s (parts fit in cache)")
    print(f"{'part':30s} {'GFLOP/s 1':>10s} {'of peak':>8s} {'GFLOP/s B':>10s} {'of peak':>8s} "
          f"{'GB/s B':>8s}")
    for name, q in res["rates"].items():
        print(f"{name:30s} {q['gflop_per_s_single']:10.3f} {q['peak_share_single']:8.2%} "
              f"{q['gflop_per_s_batch']:10.3f} {q['peak_share_batch']:8.2%} "
              f"{q['gbyte_per_s_batch']:8.2f}")
    if res["solve_grad_per_s_batch"]:
        print(f"solve + gradient, batched: {res['solve_grad_per_s_batch']:,.0f} windows/s")


if __name__ == "__main__":
    main()
