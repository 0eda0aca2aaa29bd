"""Batched replay over several CPU devices, the estimator's tag per packet, and the deployed MHE
setting of a replay against the exact one."""

import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

from cnmhe.contextual._recognizer import RecognizerConfig
from cnmhe.contextual._switching import BankEstimator
from cnmhe.dynamics import crazyflie21
from cnmhe.estimation._mhe import MHEConfig
from cnmhe.estimation._mhe_estimators import FixedWeightMHE
from cnmhe.estimation._weights import WeightMap, default_theta
from cnmhe.io import read_log
from cnmhe.learning._nets import ConstantNet
from cnmhe.logs._estimators import baseline_estimators, example_log_paths
from cnmhe.logs._replay import group_size, log_to_packets, replay, replay_batch
from cnmhe.runtime._devices import requested_cpu_devices
from cnmhe.world import CONTEXTS

# Three 150-frame pieces of the example logs, replayed in one group: on two devices the group
# is filled to four logs and split two and two.
DEVICE_SCRIPT = """
import json, sys
import jax, numpy as np
import cnmhe
cnmhe.configure()
from cnmhe.runtime._devices import batch_devices, shard_batch
from cnmhe.estimation._mhe_estimators import FixedWeightMHE
from cnmhe.logs._replay import log_to_packets, replay_batch, stack_packets
from cnmhe.logs._estimators import example_log_paths
from cnmhe.io import read_log
items = [jax.tree.map(lambda a: np.asarray(a)[100:250], log_to_packets(read_log(p)))
         for p in example_log_paths()[2:5]]
out = replay_batch(FixedWeightMHE(), items, chunk=150)
meas, _, _ = stack_packets(items + items[:1], 150)
np.savez(sys.argv[1], *[a for r in out for a in r[:2]])
print(json.dumps({"devices": len(batch_devices()), "default": jax.numpy.ones(1).devices().pop().id,
                  "split": len(shard_batch(meas).v_w.sharding.device_set)}))
"""


def _replay_in_process(n_devices, path):
    env = dict(os.environ, CNMHE_CPU_DEVICES=str(n_devices), JAX_PLATFORMS="cpu")
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if "host_platform_device_count" not in f)
    env.pop("JAX_NUM_CPU_DEVICES", None)
    r = subprocess.run([sys.executable, "-c", DEVICE_SCRIPT, str(path)], env=env,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    with np.load(path) as f:
        arrays = [f[k] for k in sorted(f.files, key=lambda k: int(k.split("_")[1]))]
    return json.loads(r.stdout.strip().splitlines()[-1]), arrays


@pytest.mark.slow  # two fresh processes, each compiling the replay from nothing
def test_a_batch_split_over_two_cpu_devices_gives_the_one_device_estimates(tmp_path):
    info2, two = _replay_in_process(2, tmp_path / "two.npz")
    info1, one = _replay_in_process(1, tmp_path / "one.npz")
    assert info2 == {"devices": 2, "default": 0, "split": 2}
    assert info1 == {"devices": 1, "default": 0, "split": 1}
    assert len(two) == len(one) == 6 and np.abs(one[0]).max() > 1e-3
    for a, b in zip(two, one, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-15)


def test_requested_cpu_devices():
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    auto = min(cores, 8)
    assert requested_cpu_devices({}) == (auto if auto > 1 else None)
    assert requested_cpu_devices({"CNMHE_CPU_DEVICES": "3"}) == 3
    assert requested_cpu_devices({"CNMHE_CPU_DEVICES": "1"}) is None
    flag = "--xla_force_host_platform_device_count=4"
    assert requested_cpu_devices({"XLA_FLAGS": f"--xla_cpu_multi_thread_eigen=false {flag}"}) \
        is None  # the user's own count
    assert requested_cpu_devices({"JAX_NUM_CPU_DEVICES": "2"}) is None
    assert requested_cpu_devices({"JAX_PLATFORMS": "cuda", "CNMHE_CPU_DEVICES": "2"}) is None
    assert requested_cpu_devices({"JAX_PLATFORMS": "cuda,cpu", "CNMHE_CPU_DEVICES": "2"}) == 2
    for bad in ("0", "two"):
        with pytest.raises(ValueError, match="CNMHE_CPU_DEVICES"):
            requested_cpu_devices({"CNMHE_CPU_DEVICES": bad})


def test_group_size_is_even_and_divisible_by_the_devices():
    assert group_size(33, 32, 2) == 18  # two groups of 17 logs, rounded up to 18
    assert group_size(64, 32, 2) == 32
    assert group_size(3, None, 2) == 4
    assert group_size(5, 2, 1) == 2
    assert group_size(1, None, 1) == 1
    with pytest.raises(ValueError, match="batch_size"):
        group_size(4, 0, 1)


@pytest.mark.slow
def test_the_tag_is_the_context_the_bank_chose_per_packet():
    wm = WeightMap()
    raw = wm.raw(default_theta())
    scale = tuple(np.maximum(np.abs(raw), 1.0).tolist())
    net = ConstantNet(jnp.asarray(raw / np.asarray(scale)), scale)
    rec = RecognizerConfig.nominal(CONTEXTS, crazyflie21())
    bank = BankEstimator.from_nets([net, net], np.zeros(13, np.int32), rec, mode="oracle")
    meas, info = _head(log_to_packets(read_log(example_log_paths()[1])), 120)
    ctx = np.where(np.arange(120) < 70, 2, 6).astype(np.int32)
    info = info._replace(context=ctx)
    F, _, tag = replay(bank, meas, info)
    np.testing.assert_array_equal(tag, ctx)
    [(F_b, _, tag_b)] = replay_batch(bank, [(meas, info)])
    [(_, _, tag_ekf)] = replay_batch(baseline_estimators(crazyflie21())["ekf"], [(meas, info)])
    np.testing.assert_array_equal(tag_b, ctx)
    np.testing.assert_allclose(F_b, F, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(tag_ekf, np.full(120, -1))  # no tag method


def _head(packets, n):
    """The first n packets of (DownlinkMeas, FrameInfo)."""
    return tuple(type(t)(*(np.asarray(a)[:n] for a in t)) for t in packets)


@pytest.mark.slow
def test_the_deployed_setting_gives_the_exact_settings_force():
    """MHEConfig.deployed (2 iterations, tol 1e-6) against the default (3, 1e-9) on the
    figure-8 log: d_f comes from the translational chains, which one step solves exactly, so
    the force is the same to the last bit (measured: 0); d_t from the rotational block, 2.6e-11
    N m apart. (Where the default's tighter tolerance rejects a solve, which happens on two
    frames of line_left_crosswind_high_s0, it holds its last estimate and the two differ.)"""
    path = next(p for p in example_log_paths() if p.name.startswith("env3_figure8"))
    packets = log_to_packets(read_log(path))
    F_x, tau_x, _ = replay(FixedWeightMHE(MHEConfig()), *packets)
    F_d, tau_d, _ = replay(FixedWeightMHE(MHEConfig.deployed()), *packets)
    assert len(F_x) > 1000 and np.abs(F_x).max() > 1e-2
    np.testing.assert_allclose(F_d, F_x, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tau_d, tau_x, rtol=0, atol=1e-9)
    assert baseline_estimators(crazyflie21())["mhe"].cfg.iterations == 2
    exact = baseline_estimators(crazyflie21(), exact=True)["mhe"].cfg
    assert (exact.iterations, exact.tol) == (MHEConfig().iterations, MHEConfig().tol)
