"""The profiling benchmarks (benchmarks/profile_frame.py, profile_mhe.py) in their smoke
configuration, in-process, on a few of their parts (`--only`: their time is compiles): the
table's rows are there and fit 100 columns, every cost and time is positive and finite, and
the frame's shares (its parts and the rest) sum to one."""

import importlib.util
import json
import math
import sys
from pathlib import Path

import pytest

BENCH = Path(__file__).resolve().parents[1] / "benchmarks"


def _load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCH / f"{name}.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[name] = module  # profile_mhe imports profile_frame by this name
    spec.loader.exec_module(module)
    return module


def _positive(x) -> bool:
    return isinstance(x, float | int) and math.isfinite(x) and x > 0


@pytest.mark.slow
def test_profile_frame_quick(tmp_path, capsys):
    out = tmp_path / "frame.json"
    res = _load("profile_frame").main(["--quick", "--only", "EKF", "--only", "link",
                                       "--only", "estimator", "--json", str(out)])
    printed = capsys.readouterr().out
    assert json.loads(out.read_text())["batch"] == res["batch"] == 2
    assert max(len(line) for line in printed.splitlines()) <= 100
    names = [r["name"] for r in res["rows"]]
    assert names == ["link (down + up)", "estimator: base (EKF only)", "tick: EKF",
                     "frame: base (run_frames)"]
    for r in res["rows"]:
        assert r["name"] in printed
        for key in ("counted_kflop", "xla_kB", "compile_s", "batch_compile_s", "scan_us",
                    "batch_us"):
            if key == "counted_kflop":  # the link and the base estimator: no float arithmetic
                assert r[key] >= 0 and math.isfinite(r[key]), r["name"]
                continue
            assert _positive(r[key]), (r["name"], key, r[key])
    assert res["replica_max_diff"] < 1e-9  # the recorded parts fly exactly the loop's flight
    for col in ("single", "batch"):
        sh = res["shares"]["base"][col]
        assert math.isclose(sum(sh.values()), 1.0, abs_tol=1e-9)
        assert all(math.isfinite(v) for v in sh.values())
        assert all(v > 0 for k, v in sh.items() if not k.startswith("rest"))


@pytest.mark.slow
def test_profile_mhe_quick(tmp_path, capsys):
    out = tmp_path / "mhe.json"
    res = _load("profile_mhe").main(["--quick", "--only", "weight", "--only", "chains",
                                     "--only", "KKT", "--json", str(out)])
    printed = capsys.readouterr().out
    assert json.loads(out.read_text())["steps"] == res["steps"] == 2
    assert max(len(line) for line in printed.splitlines()) <= 100
    names = [r["name"] for r in res["rows"]]
    assert names == ["weights: weight_schedule", "solve: chains, 1 exact step",
                     "solve: KKT residual"]
    for r in res["rows"]:
        assert r["name"] in printed
        for key in ("xla_kflop", "counted_kflop", "xla_kB", "compile_s", "scan_us",
                    "batch_us"):
            assert _positive(r[key]), (r["name"], key, r[key])
    for q in res["rates"].values():
        assert all(_positive(v) for v in q.values())
    assert _positive(res["peak"]["flop_per_s"]) and _positive(res["peak"]["bytes_per_s"])


def test_counted_flops_multiply_loops_out():
    """XLA counts a loop body once; the jaxpr count multiplies it by the trip count."""
    import jax
    import jax.numpy as jnp

    pf = _load("profile_frame")
    x = jnp.ones((16, 16))
    body = lambda c, _: (jnp.sin(c) @ c + 1.0, None)
    once = pf.build(lambda x: body(x, None)[0], x)
    loop = pf.build(lambda x: jax.lax.scan(body, x, None, length=10)[0], x)
    per_call = 2 * 16**3 + 2 * 16**2  # the product, the sine and the addition
    assert once.counted_flops == per_call
    assert loop.counted_flops == 10 * per_call
    assert loop.xla_flops < 2 * once.xla_flops  # XLA's count: the body once
