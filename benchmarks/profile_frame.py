"""Where one 50 Hz frame of the closed loop spends its time: XLA's cost and the measured time of
each of its parts, for one flight and for a batch of flights.

    python benchmarks/profile_frame.py [--batch 256] [--frames 50] [--quick] [--json PATH]

A batch of figure-8 flights (environment 3, one seed each) is flown for `--warm-chunks` chunks
of `--frames` frames with the hand-tuned MHE feeding the controller
(`FixedWeightMHE(MHEConfig.deployed())`, as the closed-loop study flies it); then the first
`--record` frames of the next chunk are flown by a recording copy of the frame (the project's
own functions, called as `_frame` and `_tick` call them) that keeps the inputs of every part at
every frame and tick (its flight is checked against `run_frames`'). Each part is then timed
on exactly those inputs: in a `lax.scan` over the recorded sequence, run over again to 200
calls, its state threaded as the loop threads it (per call, no dispatch), as a lone jitted
call (dispatch included), and vmapped over the batch (split over the CPU devices as batched
flights are). The whole frame is `run_frames` over the same chunk from the same carry,
for the hand-tuned MHE and for the EKF-only base method (ZeroEstimator, disturbance-unaware).

Parts, with their calls per frame: the frame's keys and noise draws; the radio link (downlink
and uplink); the off-board estimator step; and, per on-board tick, the sensors, the EKF, the
reference + Lee control + mixing, the wind at the hubs + gust update, and the plant step with
its rotor model. "rest" in the share table is the frame minus its parts: the loops themselves,
the crash check and the residuals the record keeps, and whatever fusion across parts saves
(negative when the parts cost more alone than inside the frame).

Flops: `cost_analysis()` of the compiled one-call program ("XLA"), and the same program's jaxpr
counted with every loop multiplied by its trip count ("counted"): XLA counts the body of a
while loop (every `lax.scan`) once, whatever its trip count. Bytes are XLA's. Times are the
median of `--repeats` calls after two warm-up calls, with `jax.block_until_ready`. Compile time
is that of `jit(...).lower(...).compile()` with the persistent compilation cache off.
"""

from __future__ import annotations

import argparse
import json
import math
import platform
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

import cnmhe
from cnmhe.control import Setpoint, lee_control, mix, thrust_to_omega
from cnmhe.estimation import (
    DownlinkMeas,
    FixedWeightMHE,
    FrameInfo,
    MHEConfig,
    ZeroEstimator,
    ekf_step,
)
from cnmhe.runtime import shard_batch
from cnmhe.sim import (
    LoopCarry,
    LoopConfig,
    command,
    environment_scenario,
    frame_context,
    frame_keys,
    hub_positions_w,
    init_carry,
    link_step,
    onboard_frame,
    plant_step,
    run_frames,
    sensors_step,
    sim_keys,
    stack_scenarios,
)
from cnmhe.sim._closed_loop import onboard_reference
from cnmhe.world import gust_step, wind_at

cnmhe.configure()  # float64, CPU devices, compile cache: before any array

_REFS = ("ref_p", "ref_v", "ref_a", "ref_j", "ref_yaw", "ref_yaw_rate")

# ---------------------------------------------------------------------------------------------
# Tools shared with profile_mhe.py: compile with timing and cost, flops counted from the jaxpr,
# median wall time.

_ARITH = frozenset(
    "add sub mul div neg max min abs sign square sqrt rsqrt cbrt exp exp2 log log1p expm1 sin "
    "cos tan asin acos atan atan2 sinh cosh tanh logistic erf erf_inv pow integer_pow rem floor "
    "ceil round".split())
_REDUCE = frozenset("reduce_sum reduce_max reduce_min reduce_prod cumsum cummax cummin cumprod "
                    "cumlogsumexp argmax argmin".split())


def _size(v) -> int:
    return int(math.prod(v.aval.shape))


def _subjaxprs(params):
    for v in params.values():
        for item in v if isinstance(v, tuple | list) else (v,):
            if hasattr(item, "eqns"):
                yield item
            elif hasattr(item, "jaxpr") and hasattr(item.jaxpr, "eqns"):
                yield item.jaxpr


def jaxpr_flops(jaxpr) -> float:
    """Floating-point operations of a jaxpr, with every scan body counted `length` times, the
    costlier branch of a cond and a while body once (its trip count is data). Element-wise
    arithmetic on floats is one flop per element (a transcendental too), a reduction one per
    input element, dot_general 2 per multiply-add; moves, selects and comparisons are free."""
    total = 0.0
    for eqn in jaxpr.eqns:
        name, p = eqn.primitive.name, eqn.params
        if name == "scan":
            total += p["length"] * jaxpr_flops(p["jaxpr"].jaxpr)
        elif name == "cond":
            total += max(jaxpr_flops(b.jaxpr) for b in p["branches"])
        elif name == "dot_general":
            (contract, _), _ = p["dimension_numbers"]
            k = math.prod(eqn.invars[0].aval.shape[d] for d in contract)
            total += 2.0 * k * _size(eqn.outvars[0])
        elif name in _ARITH:
            out = eqn.outvars[0]
            if jnp.issubdtype(out.aval.dtype, jnp.inexact):
                total += _size(out)
        elif name in _REDUCE:
            total += _size(eqn.invars[0])
        elif name == "cholesky":
            n = eqn.invars[0].aval.shape[-1]
            total += _size(eqn.invars[0]) / n / n * n**3 / 3.0
        elif name == "triangular_solve":
            a, b = eqn.invars[0].aval.shape, eqn.invars[1].aval.shape
            total += math.prod(b) * a[-1]
        else:  # pjit, custom_jvp/vjp calls, remat, while: their inner jaxprs once
            total += sum(jaxpr_flops(j) for j in _subjaxprs(p))
    return total


@dataclass
class Program:
    """A compiled function of fixed (static) structure, called on its array leaves."""

    compiled: Any
    dynamic: Any
    compile_s: float
    xla_flops: float
    xla_bytes: float
    counted_flops: float

    def __call__(self):
        return self.compiled(self.dynamic)

    def on(self, *args):
        """Call on other arguments of the same structure, shapes and placement."""
        return self.compiled(eqx.partition(args, eqx.is_array)[0])


def build(fn, *args) -> Program:
    """Compile fn(*args) (arrays are inputs, everything else static) and read its cost."""
    dyn, static = eqx.partition(args, eqx.is_array)

    def flat(d):
        return fn(*eqx.combine(d, static))

    counted = jaxpr_flops(jax.make_jaxpr(flat)(dyn).jaxpr)
    t0 = time.perf_counter()
    compiled = jax.jit(flat).lower(dyn).compile()
    compile_s = time.perf_counter() - t0
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list | tuple) else cost
    cost = cost or {}
    return Program(compiled, dyn, compile_s, float(cost.get("flops", 0.0)),
                   float(cost.get("bytes accessed", 0.0)), counted)


def median_s(prog: Program, repeats: int) -> float:
    """Median wall time of one call, s, after two warm-up calls."""
    for _ in range(2):
        jax.block_until_ready(prog())
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(prog())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def no_compile_cache():
    """Switch the persistent compilation cache off (compile times are then real compiles);
    returns a function that restores the setting."""
    old = getattr(jax.config, "jax_enable_compilation_cache")  # noqa: B009 (untyped)
    jax.config.update("jax_enable_compilation_cache", False)
    return lambda: jax.config.update("jax_enable_compilation_cache", old)


def machine() -> str:
    return f"{platform.machine()}, {jax.device_count()} x {jax.devices()[0].platform}"


def first(tree):
    """Flight 0 of a batched tree, on the default device."""
    return jax.tree.map(lambda a: jax.device_put(a[0], jax.devices()[0]), tree)


# ---------------------------------------------------------------------------------------------
# The parts of a frame. Each is step(model, const, shared, state, x) -> (state, out): model =
# (cfg, estimator), const the flight's constant data, shared what every flight of a batch has
# in common at that call (frame and tick counters: under vmap they stay unbatched, as in the
# loop), state what the part carries from call to call (threaded through the timing scan, as
# the loop threads it) and x the call's other recorded inputs.

def step_rng(model, gust, k, state, key):
    cfg, _ = model
    k_s, k_g, k_l, k_u = frame_keys(key, k)
    T = cfg.ticks_per_frame
    return state, (jax.random.uniform(k_l), jax.random.uniform(k_u),
                   jax.random.normal(k_s, (T, 12)), jax.random.normal(k_g, (T,) + gust.shape))


def step_link(model, const, shared, queues, x):
    cfg, _ = model
    down_out, u_l, up_packet, u_u = x
    qd, down_in, ok_d = link_step(cfg.downlink, queues[0], down_out, u_l)
    qu, up_in, ok_u = link_step(cfg.uplink, queues[1], up_packet, u_u)
    return (qd, qu), (down_in, ok_d, up_in, ok_u)


def step_estimator(model, const, shared, est, x):
    est, F, tau = model[1].update(est, *x)
    return est, (F, tau)


def step_sensors(model, const, tick, sens, x):
    cfg, _ = model
    plant, noise = x
    return sensors_step(cfg.sensors, sens, plant, tick, noise)


def step_ekf(model, const, tick, ekf, x):
    cfg, _ = model
    r, f_last = x
    return ekf_step(cfg.ekf, cfg.params, ekf, r.gyro_b, f_last, r.p_w, r.v_w, r.q_wb, r.new_p,
                    r.new_v, r.new_q, cfg.dt, cov_now=tick % cfg.ekf_cov_period == 0,
                    cov_dt=cfg.dt * cfg.ekf_cov_period)


def step_control(model, const, i, state, x):
    cfg, _ = model
    nav, up = x
    sp, F_d, tau_d = onboard_reference(cfg, up, i * cfg.dt)
    f, M = lee_control(cfg.params, cfg.gains, nav, sp, F_d, tau_d)
    thrusts = mix(cfg.geom, cfg.params, f, M)
    return state, (thrusts, thrust_to_omega(cfg.params, thrusts))


def step_wind(model, field, shared, gust, x):
    cfg, _ = model
    plant, noise = x
    wind_hubs = wind_at(field, gust, hub_positions_w(cfg.geom, plant))
    return gust_step(field, gust, noise, cfg.dt), wind_hubs


def step_plant(model, const, shared, plant, x):
    cfg, _ = model
    omega_cmd, wind_hubs = x
    return plant_step(cfg.params, cfg.geom, plant, omega_cmd, wind_hubs, cfg.dt)


def record_chunk(cfg: LoopConfig, estimator, sc, c: LoopCarry, k0):
    """Fly the chunk `sc` from carry c as `run_frames` does, keeping every part's inputs
    (state, x) at every frame and tick.

    The off-board side and the vehicle's advance are the project's functions, called as
    `_frame` calls them (the carry returned equals `run_frames`'); the ticks are replayed by
    the calls `_tick` makes, to keep their inputs, and the largest difference of the replayed
    plant from `onboard_frame`'s is returned with them."""
    T = cfg.ticks_per_frame
    model = (cfg, estimator)

    def tick(up, k, on, xs):
        i, noise_s, noise_g = xs
        t = (k * T + i).astype(jnp.int32)
        sens, r = step_sensors(model, None, t, on.sens, (on.plant, noise_s))
        ekf, nav = step_ekf(model, None, t, on.ekf, (r, on.f_last))
        _, (thrusts, omega_cmd) = step_control(model, None, i, (), (nav, up))
        gust, wind_hubs = step_wind(model, sc.field, None, on.gust, (on.plant, noise_g))
        plant, _ = step_plant(model, None, None, on.plant, (omega_cmd, wind_hubs))
        new = on._replace(plant=plant, sens=sens, ekf=ekf, gust=gust, f_last=jnp.sum(thrusts))
        inputs = {"sensors": (on.sens, (on.plant, noise_s)), "ekf": (on.ekf, (r, on.f_last)),
                  "control": ((), (nav, up)), "wind": (on.gust, (on.plant, noise_g)),
                  "plant": (on.plant, (omega_cmd, wind_hubs))}
        return new, inputs

    def frame(c: LoopCarry, i):
        k = k0 + i
        on = c.onboard
        k_s, k_g, k_l, k_u = frame_keys(c.key, k)
        u_l, u_u = jax.random.uniform(k_l), jax.random.uniform(k_u)
        qd, down_in, ok_down = link_step(cfg.downlink, c.downlink, c.down_out, u_l)
        meas = DownlinkMeas(down_in.nav.v_w, down_in.nav.omega_b, down_in.nav.q_wb, down_in.f,
                            down_in.M_b, ok_down)
        r = jnp.minimum(i, sc.ref_p.shape[0] - 1)
        sp = Setpoint(*(getattr(sc, f)[r] for f in _REFS))
        info = FrameInfo(k * cfg.frame_dt, down_in.nav.p_w, sp.p, sp.v, c.F_true, c.tau_true,
                         frame_context(sc, on.plant.p_w))
        est, F_est, tau_est = estimator.update(c.est, meas, info)
        up_packet = command(cfg, sp, F_est, tau_est)
        qu, up_in, _ = link_step(cfg.uplink, c.uplink, up_packet, u_u)
        on_new, fo = onboard_frame(cfg, sc, on, up_in, k, k_s, k_g)
        ticks = (jnp.arange(T), jax.random.normal(k_s, (T, 12)),
                 jax.random.normal(k_g, (T,) + on.gust.shape))
        replayed, tick_inputs = jax.lax.scan(lambda o, xs: tick(up_in, k, o, xs), on, ticks)
        diff = jnp.max(jnp.abs(replayed.plant.p_w - on_new.plant.p_w))
        inputs = {"rng": ((), c.key),
                  "link": ((c.downlink, c.uplink), (c.down_out, u_l, up_packet, u_u)),
                  "estimator": (c.est, (meas, info)), **tick_inputs}
        new = LoopCarry(on_new, est, qu, qd, fo.down, fo.F_true_w, fo.tau_true_b, c.key)
        return new, (inputs, diff, on.plant.p_w)

    return jax.lax.scan(frame, c, jnp.arange(sc.ref_p.shape[0]))


_STEPS = {"rng": step_rng, "link": step_link, "estimator": step_estimator,
          "sensors": step_sensors, "ekf": step_ekf, "control": step_control, "wind": step_wind,
          "plant": step_plant}
# row name -> (step, recorded inputs, calls per frame; 0: once per tick)
PARTS = {
    "frame keys + noise draws": ("rng", 1),
    "link (down + up)": ("link", 1),
    "estimator: hand MHE": ("estimator", 1),
    "estimator: base (EKF only)": ("estimator", 1),
    "tick: sensors": ("sensors", 0),
    "tick: EKF": ("ekf", 0),
    "tick: ref + Lee + mixing": ("control", 0),
    "tick: wind at hubs + gusts": ("wind", 0),
    "tick: plant + rotor model": ("plant", 0),
}

_EST_ROWS = {"hand MHE": "estimator: hand MHE", "base": "estimator: base (EKF only)"}


@dataclass
class Row:
    """One row of the table (kflop and kB of one call; times in us per call)."""

    name: str
    calls: int
    xla_kflop: float
    counted_kflop: float
    xla_kB: float
    compile_s: float
    batch_compile_s: float
    lone_us: float
    scan_us: float
    batch_us: float  # per flight


def _scan(step, model, const, shared, state0, xs):
    """The part called once per recorded input, its state threaded (as the loop threads it)."""
    body = lambda st, sx: step(model, const, sx[0], st, sx[1])
    return jax.lax.scan(body, state0, (shared, xs))


def _batched_scan(step, model, const, shared, state0, xs):
    return jax.vmap(_scan, (None, None, 0, None, 0, 0))(step, model, const, shared, state0, xs)


def _tile(tree, n: int, axis: int):
    return jax.tree.map(lambda a: jnp.concatenate([a] * n, axis) if n > 1 else a, tree)


def profile_part(name, step, calls, model, const_b, shared, states_b, xs_b, repeats,
                 min_calls: int = 200, lone: bool = True) -> Row:
    """Time one part on its recorded inputs: states_b, xs_b (B, S, ...), shared (S, ...).

    The timing scans run the recorded sequence over again until it has `min_calls` calls (the
    state threaded on), so that one dispatch per scan does not count."""
    B = jax.tree.leaves(xs_b)[0].shape[0]
    S = jax.tree.leaves(shared)[0].shape[0]
    n = -(-min_calls // S)
    at0 = lambda t: jax.tree.map(lambda a: a[:, 0], t)
    const, state0, xs = first(const_b), first(at0(states_b)), first(xs_b)
    x0, s0 = jax.tree.map(lambda a: a[0], xs), shared[0]
    shared, xs, xs_b = _tile(shared, n, 0), _tile(xs, n, 0), _tile(xs_b, n, 1)
    one = build(step, model, const, s0, state0, x0)
    scan = build(lambda *a: _scan(step, *a), model, const, shared, state0, xs)
    batch = build(lambda *a: _batched_scan(step, *a), model, shard_batch(const_b), shared,
                  shard_batch(at0(states_b)), shard_batch(xs_b))
    return Row(name, calls, one.xla_flops / 1e3, one.counted_flops / 1e3,
               one.xla_bytes / 1e3, one.compile_s, batch.compile_s,
               1e6 * median_s(one, repeats) if lone else float("nan"),
               1e6 * median_s(scan, repeats) / (n * S),
               1e6 * median_s(batch, max(3, repeats // 4)) / (n * S) / B)


def _run_batch(cfg, estimator, sc, carry, k0):
    return jax.vmap(run_frames, (None, None, 0, 0, None))(cfg, estimator, sc, carry, k0)


_init_b = eqx.filter_jit(jax.vmap(init_carry, (None, None, 0, 0)))
_record_b = eqx.filter_jit(jax.vmap(record_chunk, (None, None, 0, 0, None)))


def fly_frames(cfg, estimator, sc_b, keys, S, chunks, repeats):
    """The whole frame, single and batched: the project's `run_frames` over chunks of S frames
    (compiled once each). Flies `chunks` chunks from the start (the batched program), then times
    the next chunk. Returns (the frame's Row, the carry before that chunk, that chunk)."""
    cut = lambda a, b: sc_b._replace(**{f: getattr(sc_b, f)[:, a:b] for f in _REFS})
    carry = shard_batch(_init_b(cfg, estimator, cut(0, S), keys))
    batch = build(_run_batch, cfg, estimator, cut(0, S), carry, jnp.asarray(0))
    for j in range(chunks):
        carry = shard_batch(batch.on(cfg, estimator, cut(j * S, (j + 1) * S), carry,
                                     jnp.asarray(j * S))[0])
    k0, chunk = jnp.asarray(chunks * S), cut(chunks * S, (chunks + 1) * S)
    batch.dynamic = eqx.partition((cfg, estimator, chunk, carry, k0), eqx.is_array)[0]
    single = build(run_frames, cfg, estimator, first(chunk), first(carry), k0)
    B = jax.tree.leaves(keys)[0].shape[0]
    row = Row("", 1, single.xla_flops / 1e3, single.counted_flops / S / 1e3,
              single.xla_bytes / 1e3, single.compile_s, batch.compile_s, float("nan"),
              1e6 * median_s(single, repeats) / S,
              1e6 * median_s(batch, max(3, repeats // 4)) / S / B)
    return row, carry, chunk, batch


def shares(rows: dict[str, Row], frame: Row, estimator: str, ticks: int) -> dict:
    """Share of the frame of each part (calls x time per call / frame time), single and
    batched, and the rest (the frame minus its parts)."""
    out = {}
    for col, attr in (("single", "scan_us"), ("batch", "batch_us")):
        total = getattr(frame, attr)
        sh = {name: (r.calls or ticks) * getattr(r, attr) / total for name, r in rows.items()
              if not name.startswith("estimator") or name == estimator}
        sh["rest (loops, crash check, record)"] = 1.0 - sum(sh.values())
        out[col] = sh
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=(__doc__ or "").partition("\n")[0])
    ap.add_argument("--batch", type=int, default=256, help="flights of the batched rows")
    ap.add_argument("--frames", type=int, default=50, help="frames per run_frames call")
    ap.add_argument("--record", type=int, default=10, help="frames whose inputs the parts run "
                                                           "on (the first of the timed chunk)")
    ap.add_argument("--warm-chunks", type=int, default=1,
                    help="chunks of --frames frames flown before the recorded one")
    ap.add_argument("--repeats", type=int, default=20, help="timed calls per row (batched: /4)")
    ap.add_argument("--only", action="append", default=[], metavar="TEXT",
                    help="profile only the parts whose name contains TEXT (repeatable; the "
                         "frames always)")
    ap.add_argument("--quick", action="store_true",
                    help="smoke run: the base method only (no MHE to compile), batch 2, "
                         "4 frames, 2 recorded, 2 repeats, no lone calls (its time is "
                         "compiles: a minute or two on 2 cores, less with --only)")
    ap.add_argument("--json", type=Path, default=None, help="write the figures here")
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.frames, args.record, args.repeats = 2, 4, 2, 2
    if min(args.batch, args.frames, args.record, args.warm_chunks, args.repeats) < 1:
        ap.error("--batch, --frames, --record, --warm-chunks and --repeats must be positive")
    restore = no_compile_cache()
    try:
        return _run(args)
    finally:
        restore()


def _run(args) -> dict:
    B, S = args.batch, args.frames
    t_start = time.perf_counter()
    sc_b = shard_batch(stack_scenarios([environment_scenario(3, "figure8")] * B))
    keys = shard_batch(sim_keys(np.arange(B)))
    methods = {"hand MHE": (LoopConfig.default(disturbance_aware=True),
                            FixedWeightMHE(MHEConfig.deployed())),
               "base": (LoopConfig.default(), ZeroEstimator())}
    if args.quick:
        methods.pop("hand MHE")
    frames, flown = {}, {}
    for m, (cfg, est) in methods.items():
        frames[m], carry_b, chunk_b, prog = fly_frames(cfg, est, sc_b, keys, S, args.warm_chunks,
                                                       args.repeats)
        frames[m].name = f"frame: {m} (run_frames)"
        flown[m] = (carry_b, chunk_b, prog)

    # The parts' inputs: the first method's flight (the hand MHE's, or the base's with --quick).
    m0 = next(iter(methods))
    cfg, est = methods[m0]
    carry_b, chunk_b, prog = flown[m0]
    k0 = jnp.asarray(args.warm_chunks * S)
    R = min(S, args.record)  # the parts run on the first R frames of the chunk
    head = chunk_b._replace(**{f: getattr(chunk_b, f)[:, :R] for f in _REFS})
    end_b, (inputs, diff, p_w) = _record_b(cfg, est, head, carry_b, k0)
    flight = prog()[1]  # run_frames over the whole chunk from the same carry
    replica = max(float(jnp.max(diff)), float(jnp.max(jnp.abs(p_w - flight.p_w[:, :R]))))
    crashed = int(jnp.sum(end_b.onboard.crashed))

    T = cfg.ticks_per_frame
    frame_idx = k0 + jnp.arange(R)
    tick_idx = (k0 * T + jnp.arange(R * T)).astype(jnp.int32)
    per_tick = lambda t: jax.tree.map(lambda a: a.reshape((B, R * T) + a.shape[3:]), t)
    none = jnp.zeros((B,))
    est_state, est_x = inputs["estimator"]
    est_rows = {m: n for m, n in _EST_ROWS.items() if m in methods}  # method -> its row
    base_state = jnp.zeros((B, R)) if m0 != "base" else est_state
    rows: dict[str, Row] = {}
    for name, (key, calls) in PARTS.items():
        if args.only and not any(o in name for o in args.only):
            continue
        model, const, shared = (cfg, est), none, (frame_idx if calls else tick_idx)
        states, xs = inputs[key] if calls else per_tick(inputs[key])
        if key == "rng":
            const = carry_b.onboard.gust
        elif key == "wind":
            const = chunk_b.field
        elif key == "control":
            shared = jnp.tile(jnp.arange(T), R)
        elif key == "estimator":
            m = next((m for m, n in est_rows.items() if n == name), None)
            if m is None:
                continue
            model, xs = methods[m], est_x
            states = est_state if m == m0 else base_state
        rows[name] = profile_part(name, _STEPS[key], calls, model, const, shared, states, xs,
                                  args.repeats, lone=not args.quick)
    share = {m: shares(rows, frames[m], est_rows[m], T) for m in methods}
    res = {
        "rows": [asdict(r) for r in [*rows.values(), *frames.values()]],
        "shares": share, "batch": B, "frames": S, "warm_frames": int(k0), "recorded_frames": R,
        "ticks_per_frame": T,
        "parts_from": m0, "replica_max_diff": replica, "crashed_flights": crashed,
        "drone_steps_per_s": {m: {"single": T / (f.scan_us * 1e-6),
                                  "batch": T / (f.batch_us * 1e-6)} for m, f in frames.items()},
        "machine": machine(), "jax": jax.__version__, "cnmhe": cnmhe.__version__,
        "wall_s": time.perf_counter() - t_start,
    }
    print_tables(res)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(res, indent=2))
    return res


def print_tables(res: dict) -> None:
    B, T = res["batch"], res["ticks_per_frame"]
    print(f"One closed-loop frame ({T} ticks), figure-8 flights, batch {B}, {res['machine']}; "
          f"times per call, us")
    print(f"{'part':28s} {'n':>3s} {'XLA':>8s} {'counted':>8s} {'XLA':>7s} {'compile s':>11s} "
          f"{'lone':>7s} {'in scan':>8s} {'batch':>8s}")
    print(f"{'':28s} {'':>3s} {'kflop':>8s} {'kflop':>8s} {'kB':>7s} {'1':>5s} {'B':>5s} "
          f"{'call':>7s} {'1':>8s} {'/flight':>8s}")
    for r in res["rows"]:
        calls = r["calls"] or T
        if r["name"].startswith("frame"):
            calls = 1
        print(f"{r['name']:28s} {calls:3d} {r['xla_kflop']:8.1f} {r['counted_kflop']:8.1f} "
              f"{r['xla_kB']:7.1f} {r['compile_s']:5.2f} {r['batch_compile_s']:5.1f} "
              f"{r['lone_us']:7.1f} {r['scan_us']:8.2f} {r['batch_us']:8.3f}")
    print()
    ms = list(res["shares"])
    print(f"Share of the frame (calls x time per call / frame time; parts timed on the "
          f"{res['parts_from']} flight)")
    head = "".join(f" {m + ', 1':>12s} {m + ', B':>12s}" for m in ms)
    print(f"{'part':34s}{head}")
    names = list(dict.fromkeys(n for m in ms for n in res["shares"][m]["single"]))
    names.append(names.pop(names.index("rest (loops, crash check, record)")))
    for n in names:
        cells = ""
        for m in ms:
            for col in ("single", "batch"):
                v = res["shares"][m][col].get(n)
                cells += f" {'-' if v is None else f'{v:.3f}':>12s}"
        print(f"{n:34s}{cells}")
    steps = res["drone_steps_per_s"]
    print("drone-steps/s: " + "; ".join(
        f"{m}: {v['single']:,.0f} single, {v['batch']:,.0f} batched" for m, v in steps.items()))
    print(f"replica of the frame vs run_frames: max |diff| {res['replica_max_diff']:.1e}; "
          f"crashed flights {res['crashed_flights']}")


if __name__ == "__main__":
    main()
