"""Runtime: the JAX set-up (`configure()`, never on import), host devices for batched work, and
the executors that fan independent jobs out over processes or Ray."""

from cnmhe.runtime._devices import (
    MAX_CPU_DEVICES,
    batch_devices,
    configure_cpu_devices,
    requested_cpu_devices,
    shard_batch,
)
from cnmhe.runtime._executor import (
    EXECUTORS,
    ExecutorName,
    JobDone,
    JobError,
    JobFailure,
    run_jobs,
)
from cnmhe.runtime._setup import Runtime, cache_dir, configure

__all__ = [
    "EXECUTORS", "MAX_CPU_DEVICES", "ExecutorName", "JobDone", "JobError", "JobFailure", "Runtime",
    "batch_devices", "cache_dir", "configure", "configure_cpu_devices", "requested_cpu_devices",
    "run_jobs", "shard_batch",
]
