"""The vehicle's side of the loop in float32 (LoopConfig.precision) and the batch tiles.

A float32 flight is the float64 flight of the same seed to within a stated tolerance (the noise
is drawn in float64 and cast, the radio's loss draws stay float64); a tick computes nothing in
float64 but scalars; the off-board estimator still runs in float64. Batches are flown in tiles
padded to the device count, and a tiled batch is the same flights as one call."""

import functools
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.experiments import base_method, resolve_method
from cnmhe.experiments._labloop import lab_loop
from cnmhe.sim import (
    LoopConfig,
    _simulate,
    batch_tiles,
    cast_floats,
    environment_scenario,
    init_carry,
    sim_key,
    sim_keys,
    simulate,
    stack_scenarios,
)
from cnmhe.sim._closed_loop import _tick

pytestmark = pytest.mark.slow  # whole flights: `make test-fast` skips this file

N_FRAMES = 250  # 5 s of a figure-8: one chunk of the default length
# Stated tolerances of a float32 flight against the float64 one (seed for seed). Measured on
# whole 19 s figure-8s of environment 3: 0.11 mm, 0.03 mN, quaternion components 8e-5.
TOL_P_M = 1e-3
TOL_F_N = 5e-4
TOL_Q = 1e-3

VEHICLE_FIELDS = ("p_w", "v_w", "q_wb", "omega_b", "p_est", "v_est", "F_true_w", "tau_true_b",
                  "F_est_w", "tau_est_b", "f_cmd", "M_cmd", "wind_w", "F_res_w", "tau_res_b")


def _scenario():
    return environment_scenario(3, "figure8", n_frames=N_FRAMES)


@pytest.fixture(scope="module")
def flights():
    """(method, precision) -> (record, carry): the paper's lab (camera path), seed 3."""
    out = {}
    for m in (base_method(), resolve_method("mhe")):
        for prec in ("float64", "float32"):
            cfg = lab_loop(disturbance_aware=m.disturbance_aware, precision=prec)
            out[m.name, prec] = simulate(cfg, m.estimator, _scenario(), sim_key(3),
                                         return_carry=True)
    return out


@pytest.mark.parametrize("method", ["base", "mhe"])
def test_float32_flight_agrees_with_float64(flights, method):
    a, _ = flights[method, "float64"]
    b, _ = flights[method, "float32"]
    for name in VEHICLE_FIELDS:
        assert getattr(b, name).dtype == np.float32, name
        assert getattr(a, name).dtype == np.float64, name
    assert not a.crashed.any() and not b.crashed.any()
    assert np.abs(a.p_w - b.p_w).max() < TOL_P_M
    assert np.abs(a.q_wb - b.q_wb).max() < TOL_Q
    assert np.abs(a.F_est_w - b.F_est_w).max() < TOL_F_N
    # the same packets were lost, the same contexts flown: float64 draws on both sides
    np.testing.assert_array_equal(a.uplink_ok, b.uplink_ok)
    np.testing.assert_array_equal(a.downlink_ok, b.downlink_ok)
    np.testing.assert_array_equal(a.context, b.context)
    # and the flight is not trivially the same: float32 rounding did change it
    assert np.abs(a.p_w - b.p_w).max() > 0


def test_the_estimator_runs_in_float64_in_a_float32_loop(flights):
    _, carry = flights["mhe", "float32"]
    floats = [x for x in jax.tree.leaves(carry.est) if jnp.issubdtype(x.dtype, jnp.floating)]
    assert floats and all(x.dtype == jnp.float64 for x in floats)
    on = [x for x in jax.tree.leaves(carry.onboard) if jnp.issubdtype(x.dtype, jnp.floating)]
    assert on and all(x.dtype == jnp.float32 for x in on)


def _float64_values(jaxpr) -> list:
    """(primitive, shape) of every float64 value a jaxpr computes, sub-jaxprs included."""
    out = []
    for e in jaxpr.eqns:
        out += [(e.primitive.name, v.aval.shape) for v in e.outvars
                if getattr(v.aval, "dtype", None) == jnp.float64]
        for p in e.params.values():
            for sub in p if isinstance(p, list | tuple) else [p]:
                inner = getattr(sub, "jaxpr", sub)
                if hasattr(inner, "eqns"):
                    out += _float64_values(inner)
    return out


@pytest.mark.parametrize("path", ["direct", "camera"])
@pytest.mark.parametrize("aware", [False, True])
def test_a_float32_tick_computes_nothing_in_float64_but_scalars(path, aware):
    """Sensors, EKF, Lee control, mixing, wind and plant: a float64 constant or zeros slipped
    into any of them would show here as a float64 array (and cost the float32 path its speed)."""
    cfg = LoopConfig.default(path=path, disturbance_aware=aware, precision="float32")
    sc = cast_floats(_scenario(), np.float32)
    c = init_carry(cfg, base_method().estimator, sc, sim_key(0))
    xs = (jnp.asarray(0), jnp.zeros(12, np.float32), jnp.zeros(c.onboard.gust.shape, np.float32))
    jx = jax.make_jaxpr(lambda on, x: _tick(cfg, sc, c.uplink.last, jnp.asarray(3), on, x))(
        c.onboard, xs)
    wide = [(p, s) for p, s in _float64_values(jx.jaxpr) if int(np.prod(s)) > 1]
    assert len(jx.jaxpr.eqns) > 100 and wide == []


def test_precision_is_checked_at_the_boundary():
    with pytest.raises(ValueError, match="precision = 'float16'"):
        LoopConfig.default(precision="float16")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"LoopConfig.precision = 'half'.*float32"):
        LoopConfig(**{**LoopConfig.default().__dict__, "precision": "half"})
    cfg = LoopConfig.default(precision="float32")
    assert cfg.dtype == np.float32 and cfg.params.inertia.dtype == np.float32
    assert cfg.uplink.loss_prob.dtype == np.float64  # the radio's figures stay float64
    back = cfg.with_precision("float64")
    assert back.ekf.accel_noise.dtype == np.float64


def test_batch_tiles_by_hand():
    assert [t.tolist() for t in batch_tiles(3, 2)] == [[0, 1, 2]]  # small: not padded
    assert [t.tolist() for t in batch_tiles(13, 2)] == [list(range(13)) + [12]]
    assert [t.tolist() for t in batch_tiles(4, 2)] == [[0, 1, 2, 3]]
    assert [t.tolist() for t in batch_tiles(5, 1, tile=2)] == [[0, 1], [2, 3], [4, 4]]
    tiles = batch_tiles(1025, 2, tile=1024)  # two tiles of 513, padded to 514 each
    assert [len(t) for t in tiles] == [514, 514]
    assert np.unique(np.concatenate(tiles)).tolist() == list(range(1025))
    with pytest.raises(ValueError, match="at least one flight"):
        batch_tiles(0)


def test_a_tiled_batch_is_the_same_flights(monkeypatch):
    """Three flights in tiles of two (the last filled by a copy of flight 2), with the carry
    joined and the progress reported per chunk over the whole batch, against the same flights
    in batches of two flown whole (one compiled program serves both)."""
    m = base_method()
    cfg = LoopConfig.default()
    scs = [environment_scenario(e, "square", n_frames=60) for e in (1, 2, 3)]
    seeds = [5, 6, 7]

    def fly(idx, **kw):
        return simulate(cfg, m.estimator, stack_scenarios([scs[i] for i in idx]),
                        sim_keys([seeds[i] for i in idx]), batched=True, chunk_frames=40,
                        return_carry=True, **kw)

    first, c_first = fly([0, 1])
    last, c_last = fly([1, 2])
    monkeypatch.setattr(_simulate, "batch_tiles", functools.partial(batch_tiles, tile=2))
    seen = []
    tiled, c_tiled = fly([0, 1, 2], progress=lambda a, n: seen.append((a, n)))
    assert seen == [(40, 60), (60, 60)]
    for name, x in tiled._asdict().items():
        assert x.shape[:2] == (3, 60), name
        want = np.concatenate([getattr(first, name), getattr(last, name)[1:]])
        np.testing.assert_allclose(x, want, rtol=1e-12, atol=1e-12, err_msg=name)
    want_p = np.concatenate([c_first.onboard.plant.p_w, c_last.onboard.plant.p_w[1:]])
    np.testing.assert_allclose(c_tiled.onboard.plant.p_w, want_p, rtol=1e-12, atol=1e-12)
    assert not np.allclose(tiled.p_w[0], tiled.p_w[2])  # three different flights


def test_fly_and_evaluate_take_the_precision(tmp_path, monkeypatch):
    """`cnmhe fly --precision float32` flies the float64 flight to the stated tolerance and
    says so in metrics.json; `evaluate` hands the precision to its grid; a bad value is named."""
    from typer.testing import CliRunner

    from cnmhe.cli import _sim, app

    runner = CliRunner()
    args = ["fly", "--env", "2", "--trajectory", "hover", "--corner", "1", "--seed", "7"]
    got = {}
    for prec in ("float64", "float32"):
        r = runner.invoke(app, [*args, "--precision", prec, "--out", str(tmp_path / prec)])
        assert r.exit_code == 0, r.output
        got[prec] = json.loads((tmp_path / prec / "metrics.json").read_text())
    assert got["float32"]["precision"] == "float32" and got["float64"]["precision"] == "float64"
    assert abs(got["float32"]["rmse_ape"] - got["float64"]["rmse_ape"]) < TOL_P_M
    assert got["float32"]["rmse_ape"] != got["float64"]["rmse_ape"]

    seen = []

    def grid(method, flights, *, cfg=None, **kw):
        seen.append(cfg.precision)
        raise RuntimeError("stop after the configuration")

    monkeypatch.setattr(_sim, "evaluate_grid", grid)
    r = runner.invoke(app, ["evaluate", "--seeds", "1", "--envs", "3", "--precision", "float32",
                            "--out", str(tmp_path / "ev")])
    assert seen == ["float32"] and isinstance(r.exception, RuntimeError)
    r = runner.invoke(app, ["fly", "--precision", "float16"])
    assert r.exit_code == 2
    assert "'float16' is not one of 'float64', 'float32'" in " ".join(
        r.stderr.replace("\u2502", " ").split())
