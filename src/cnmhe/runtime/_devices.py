"""Host (CPU) devices for batched work.

XLA:CPU runs each of the MHE's small fused loops on one thread, so a vmapped replay of many logs
keeps one core busy however many the machine has. With the host split into one JAX device per
core and the batch axis sharded over them (`shard_batch`), the same program runs on every core
at once, each on its share of the logs (no communication: the logs are independent).

`configure_cpu_devices` runs from cnmhe/__init__.py, before anything starts the JAX backend. It
asks for one CPU device per core this process may use (its affinity mask), at most
MAX_CPU_DEVICES, unless the user chose a count already (XLA_FLAGS'
--xla_force_host_platform_device_count or JAX_NUM_CPU_DEVICES). CNMHE_CPU_DEVICES=n overrides
the automatic count; CNMHE_CPU_DEVICES=1 switches the split off. The count goes through JAX's
`jax_num_cpu_devices` option rather than into XLA_FLAGS, so that it is not inherited by worker
processes (the executor pins each to its own cores; they count their own). Only the CPU
backend's device list changes: on a GPU the default devices, and `shard_batch`, are as before.
Unsharded work runs on device 0 as with a single CPU device.
"""

from __future__ import annotations

import functools
import os

import jax
import jax.numpy as jnp
import numpy as np

MAX_CPU_DEVICES = 8
ENV_VAR = "CNMHE_CPU_DEVICES"
_XLA_FLAG = "xla_force_host_platform_device_count"


def _usable_cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def requested_cpu_devices(environ=None) -> int | None:
    """The CPU device count cnmhe asks for: None where it leaves JAX's default alone.

    Raises ValueError for a CNMHE_CPU_DEVICES that is not an integer >= 1.
    """
    environ = os.environ if environ is None else environ
    platforms = environ.get("JAX_PLATFORMS", "").strip()
    if platforms and "cpu" not in platforms.split(","):
        return None  # no CPU backend at all
    value = environ.get(ENV_VAR, "").strip()
    if value:
        try:
            n = int(value)
        except ValueError:
            n = 0
        if n < 1:
            raise ValueError(f"{ENV_VAR} = {value!r}: must be an integer >= 1")
        return n if n > 1 else None
    if _XLA_FLAG in environ.get("XLA_FLAGS", "") or environ.get("JAX_NUM_CPU_DEVICES"):
        return None  # the user's own choice
    n = min(_usable_cores(), MAX_CPU_DEVICES)
    return n if n > 1 else None


def configure_cpu_devices() -> int | None:
    """Ask JAX for `requested_cpu_devices()` CPU devices; the count set, or None.

    Does nothing (None) once the backend is running: the count can only be chosen before.
    """
    n = requested_cpu_devices()
    if n is None:
        return None
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:  # the backend was started before cnmhe was imported
        return None
    return n


def batch_devices() -> list:
    """The devices a batch is split over: the local CPU devices when JAX runs on the CPU (one
    element when there is no split), else the default device alone."""
    if jax.default_backend() != "cpu":
        return jax.local_devices()[:1]
    return jax.local_devices(backend="cpu")


@functools.cache
def _sharding(devices: tuple):
    mesh = jax.sharding.Mesh(np.array(devices), ("batch",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("batch"))


def shard_batch(tree):
    """Every leaf of `tree` as a JAX array split along its leading (batch) axis over
    `batch_devices()`, when there are several and the batch size divides evenly; otherwise
    the leaves as plain (device 0) JAX arrays.

    A jitted, vmapped function of the result then runs each device's share on its own core.
    """
    leaves = jax.tree.leaves(tree)
    devices = tuple(batch_devices())
    sizes = {np.shape(a)[0] if np.ndim(a) else None for a in leaves}
    size = sizes.pop() if len(sizes) == 1 else None  # None: no common leading axis
    if len(devices) < 2 or size is None or size % len(devices):
        return jax.tree.map(jnp.asarray, tree)
    return jax.device_put(tree, _sharding(devices))
