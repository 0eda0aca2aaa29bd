"""Module-level jobs for tests/test_executor.py: workers import them by name."""

import os
import pathlib
import time

import jax.numpy as jnp


def sum_of_squares(n: int, scale: float) -> float:
    """sum_{k=1..n} (scale k)^2 in JAX; exactly n (n + 1) (2 n + 1) / 6 scale^2.

    With scale = 0.1 a float32 JAX misses the formula by ~1e-7 relative, float64 by ~1e-15, so
    the result shows whether the worker's JAX runs in 64 bits.
    """
    k = jnp.arange(1, n + 1, dtype=jnp.float64)
    return float(jnp.sum((scale * k) ** 2))


def worker_info() -> dict:
    """The worker's process id, thread-related environment, JAX float dtype and CPU affinity."""
    return {
        "pid": os.getpid(),
        "xla_flags": os.environ.get("XLA_FLAGS", ""),
        "omp": os.environ.get("OMP_NUM_THREADS"),
        "dtype": str(jnp.asarray(1.0).dtype),
        "cpus": sorted(os.sched_getaffinity(0)),
    }


def fails_on(x: int, bad: int) -> int:
    if x == bad:
        raise ValueError(f"x={x} is the bad value")
    return 10 * x


def ordered(value: int, delay: float = 0.0, after: str | None = None,
            marker: str | None = None) -> int:
    """Wait for the file `after` to exist (at most 60 s), sleep `delay`, touch `marker`."""
    if after is not None:
        deadline = time.monotonic() + 60.0
        while not pathlib.Path(after).exists():
            if time.monotonic() > deadline:
                raise TimeoutError(f"{after} never appeared")
            time.sleep(0.01)
    time.sleep(delay)
    if marker is not None:
        pathlib.Path(marker).touch()
    return value


def by_kind(kind: str, **kwargs):
    """Run the job function named `kind`: lets one batch mix several kinds of job."""
    return {"sum_of_squares": sum_of_squares, "worker_info": worker_info, "fails_on": fails_on,
            "ordered": ordered}[kind](**kwargs)
