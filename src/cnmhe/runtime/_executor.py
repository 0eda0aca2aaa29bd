"""Run independent jobs in parallel: in this process, in local worker processes, or on Ray.

The experiments train one model per context and evaluate every model on every context (the rows
of V). Those jobs share nothing, so they fan out over spawned processes (`executor="local"`) or a
Ray cluster (`executor="ray"`). Results come back in job order. A failing job never becomes a
silent None: the other jobs still finish, then a `JobError` names the failed job and carries its
traceback.
"""

from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import pickle
import sys
import traceback
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from typing import Any, Literal, NamedTuple

from cnmhe.runtime._setup import configure

# A spawned worker imports nothing of the parent's set-up: `_run_one` calls `configure()` first.

EXECUTORS = ("serial", "local", "ray")
ExecutorName = Literal["serial", "local", "ray"]

# Oversubscription. jaxlib's CPU client has no thread-count option; it sizes its thread pool to
# the process's CPU affinity, so local workers are each given their own block of cores (see
# _core_blocks). The XLA flag below makes Eigen kernels single-threaded; with jaxlib 0.10 most
# work goes through XLA's own pool, which ignores it (measured: a float64 matmul and solve still
# ran on 5 threads with it, on 1 with a one-core affinity). The companion token
# "intra_op_parallelism_threads=1" often quoted with it is not an XLA flag: bare it is ignored,
# with "--" it aborts the process. BLAS pools of NumPy/SciPy obey the *_NUM_THREADS variables.
# Preallocation off lets several workers share one GPU.
_XLA_THREAD_FLAG = "--xla_cpu_multi_thread_eigen=false"
_WORKER_DEFAULTS = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
}


@dataclass(frozen=True)
class JobFailure:
    """What is known about a job that raised (or whose worker died).

    Attributes:
        index: position of the job in the `jobs` list.
        job: its keyword arguments.
        error_type: name of the exception class, e.g. "ValueError".
        message: str() of the exception.
        traceback: the formatted traceback text, from the process that ran the job.
    """

    index: int
    job: dict
    error_type: str
    message: str
    traceback: str


class JobDone(NamedTuple):
    """Passed to `progress` as each job finishes: result is None iff failure is not None."""

    index: int
    job: dict
    result: Any
    failure: JobFailure | None


class JobError(RuntimeError):
    """One or more jobs of `run_jobs` raised; every other job was still run to completion.

    Attributes:
        failures: JobFailure of every failed job, by index.
        results: one entry per job in job order: the result, or the JobFailure of a failed job.
        index, job, traceback: those of the first failed job (lowest index).
    """

    def __init__(self, failures: Sequence[JobFailure], results: list, fn_name: str = "fn"):
        if not failures:
            raise ValueError("JobError needs at least one failure")
        self.failures = tuple(sorted(failures, key=lambda f: f.index))
        self.results = results
        self.fn_name = fn_name
        first = self.failures[0]
        self.index, self.job, self.traceback = first.index, first.job, first.traceback
        n = len(results)
        message = (f"job {first.index} of {n} failed: {fn_name}(**{_short_repr(first.job)}) "
                   f"raised {first.error_type}: {first.message}")
        if len(self.failures) > 1:
            indices = ", ".join(str(f.index) for f in self.failures)
            message += f" ({len(self.failures)} of {n} jobs failed: {indices})"
        message += f"\n--- traceback of job {first.index} ---\n{first.traceback}"
        super().__init__(message)

    def __reduce__(self):
        # The default pickling would call __init__ with the message only.
        return (type(self), (self.failures, self.results, self.fn_name))


def run_jobs(fn: Callable[..., Any], jobs: Sequence[Mapping[str, Any]], *,
             executor: ExecutorName = "local", max_workers: int | None = None,
             progress: Callable[[int, int, Any], None] | None = None,
             ray_address: str | None = None) -> list:
    """Run `fn(**job)` for every job and return the results in job order.

    Args:
        fn: the work. With executor "local" or "ray" it is sent to other processes by name, so it
            must be a module-level function (a `def` at the top level of an importable module, or
            a functools.partial of one); lambdas and functions defined inside functions are
            rejected. Jobs and results must be picklable.
        jobs: one dict of keyword arguments per call.
        executor: "serial" runs in this process, one job after the other (tests, debugging).
            "local" uses a ProcessPoolExecutor with the "spawn" start method (JAX is not fork
            safe): each worker is a fresh float64 interpreter that does not oversubscribe the
            cores: on Linux it is pinned to its own share of this process's CPUs (when
            max_workers <= CPUs), XLA_FLAGS gets --xla_cpu_multi_thread_eigen=false and
            OMP/OPENBLAS/MKL_NUM_THREADS default to 1. As with any spawn pool, a calling script
            needs an `if __name__ == "__main__":` guard. "ray" runs one Ray task per job (needs
            the `ray` extra) with the same environment variables (Ray does the placement).
        max_workers: "local": number of processes, default min(len(jobs), CPUs this process
            may use).
            "ray": at most this many tasks in flight (default all), and the CPU count of the
            local Ray instance if this call starts one.
        progress: called in this process as each job finishes, in completion order, as
            progress(n_done, n_jobs, JobDone(index, job, result, failure)); n_done runs 1..n.
        ray_address: address of a running Ray cluster ("auto", "ray://host:10001"). None starts
            a local instance (no dashboard, Ray logs errors only), whose workers get this process's
            sys.path. Used only when Ray is not yet initialised in this process; Ray stays up
            after the call (ray.shutdown() to stop it).

    Returns:
        list with fn(**jobs[i]) at position i.

    Raises:
        ValueError: an unknown executor, a bad max_workers, job, progress or ray_address, or an
            fn that cannot be sent to workers.
        ImportError: executor "ray" without Ray installed.
        JobError: after all jobs have run, if any raised; it names the first failed job and
            holds the other results.
    """
    job_list = _check_arguments(fn, jobs, executor, max_workers, progress, ray_address)
    collector = _Collector(job_list, progress)
    if job_list:
        if executor == "serial":
            for i, job in enumerate(job_list):
                collector.add(i, *_run_one(fn, job))
        elif executor == "local":
            _run_local(fn, job_list, max_workers, collector)
        else:
            _run_ray(fn, job_list, max_workers, ray_address, collector)
    return collector.finish(getattr(fn, "__qualname__", repr(fn)))


def _run_one(fn: Callable[..., Any], job: dict) -> tuple[bool, Any]:
    """Worker side: (True, result) or (False, (error_type, message, traceback text)).

    Failures travel as text: exception objects need not be picklable, tracebacks never are.
    """
    try:
        configure()  # a spawned worker starts bare: the same JAX set-up as its parent
        return True, fn(**job)
    except Exception as exc:
        return False, _describe(exc)


def _describe(exc: BaseException) -> tuple[str, str, str]:
    return type(exc).__name__, str(exc), "".join(traceback.format_exception(exc))


class _Collector:
    """Gathers outcomes in any order, reports progress, returns results in job order."""

    def __init__(self, jobs: list[dict], progress: Callable[[int, int, Any], None] | None):
        self.jobs = jobs
        self.progress = progress
        self.results: list[Any] = [None] * len(jobs)
        self.failures: list[JobFailure] = []
        self.done = 0

    def add(self, index: int, ok: bool, payload: Any) -> None:
        failure = None
        if not ok:
            failure = JobFailure(index, self.jobs[index], *payload)
            self.failures.append(failure)
            payload = failure
        self.results[index] = payload
        self.done += 1
        if self.progress is not None:
            result = None if failure is not None else payload
            self.progress(self.done, len(self.jobs),
                          JobDone(index, self.jobs[index], result, failure))

    def finish(self, fn_name: str) -> list:
        if self.failures:
            raise JobError(self.failures, self.results, fn_name)
        return self.results


def _run_local(fn: Callable[..., Any], jobs: list[dict], max_workers: int | None,
               collector: _Collector) -> None:
    workers = max_workers or min(len(jobs), _cpu_count())
    blocks = _core_blocks(workers)
    context = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=context) as pool:
        # With "spawn" the pool starts worker k inside the k-th submit(), in this thread, so the
        # worker inherits the environment and the CPU affinity in force at that moment; both
        # must be in place before it imports JAX, which sizes its thread pool to the affinity.
        futures = {}
        with _environ(_worker_environment()):
            for i, job in enumerate(jobs):
                with _thread_affinity(blocks[i] if blocks and i < workers else None):
                    futures[pool.submit(_run_one, fn, job)] = i
        try:
            for future in as_completed(futures):
                # exception() rather than result(): re-raising a pool-wide error (a worker
                # died) would lengthen its shared traceback at every future.
                exc = future.exception()
                ok, payload = future.result() if exc is None else (False, _describe(exc))
                collector.add(futures[future], ok, payload)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _run_ray(fn: Callable[..., Any], jobs: list[dict], max_workers: int | None,
             ray_address: str | None, collector: _Collector) -> None:
    ray = _import_ray()
    if not ray.is_initialized():
        options: dict[str, Any] = {"address": ray_address or None,
                                   "logging_level": logging.ERROR}
        if ray_address is None:
            # A local instance behaves like the spawn pool: workers see this process's sys.path.
            path = os.pathsep.join(p for p in sys.path if p)
            options.update(num_cpus=max_workers, include_dashboard=False,
                           runtime_env={"env_vars": {"PYTHONPATH": path}})
        with warnings.catch_warnings():
            # Ray starts its daemons with subprocess (fork, then exec at once), which JAX's
            # at-fork hook flags as unsafe; nothing runs in the forked copy, so it is noise.
            warnings.filterwarnings("ignore", message=r"os\.fork\(\) was called",
                                    category=RuntimeWarning)
            ray.init(**options)
    # Task-level env_vars are merged with the job-level ones and also apply on a cluster that
    # someone else initialised.
    remote = ray.remote(_run_one).options(runtime_env={"env_vars": _worker_environment()})
    limit = max_workers or len(jobs)
    pending: dict[Any, int] = {}
    submitted = 0
    try:
        while submitted < len(jobs) or pending:
            while submitted < len(jobs) and len(pending) < limit:
                pending[remote.remote(fn, jobs[submitted])] = submitted
                submitted += 1
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                index = pending.pop(ref)
                try:
                    ok, payload = ray.get(ref)
                except Exception as exc:  # the worker died or could not import fn
                    ok, payload = False, _describe(exc)
                collector.add(index, ok, payload)
    except BaseException:
        for ref in pending:
            ray.cancel(ref)
        raise


def _import_ray():
    try:
        import ray  # here, not at the top: Ray is an optional extra (contextual-neuromhe[ray])
    except ImportError as exc:
        raise ImportError("executor='ray' needs Ray, which is not installed: "
                          "pip install 'contextual-neuromhe[ray]'") from exc
    return ray


def _worker_environment(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """Environment variables for worker processes; explicit settings in `base` are kept."""
    base = os.environ if base is None else base
    flags = base.get("XLA_FLAGS", "")
    if "xla_cpu_multi_thread_eigen" not in flags:
        flags = f"{flags} {_XLA_THREAD_FLAG}".strip()
    env = {"XLA_FLAGS": flags}
    env.update({name: base.get(name, value) for name, value in _WORKER_DEFAULTS.items()})
    return env


def _cpu_count() -> int:
    """CPUs this process may run on (its affinity mask where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _core_blocks(workers: int) -> list[set[int]] | None:
    """This process's CPUs split into `workers` contiguous blocks whose sizes differ by at most
    one; None where affinity is not supported or there are more workers than CPUs."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    if workers > len(cpus):
        return None
    n = len(cpus)
    return [set(cpus[k * n // workers:(k + 1) * n // workers]) for k in range(workers)]


@contextlib.contextmanager
def _thread_affinity(cpus: set[int] | None) -> Iterator[None]:
    """Restrict the calling thread (on Linux pid 0 means the thread) to `cpus` for the block."""
    if cpus is None:
        yield
        return
    saved = os.sched_getaffinity(0)
    os.sched_setaffinity(0, cpus)
    try:
        yield
    finally:
        os.sched_setaffinity(0, saved)


@contextlib.contextmanager
def _environ(values: Mapping[str, str]) -> Iterator[None]:
    """Set environment variables for the duration of the block, then restore them."""
    saved = {name: os.environ.get(name) for name in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for name, old in saved.items():
            if old is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = old


def _check_arguments(fn, jobs, executor, max_workers, progress, ray_address) -> list[dict]:
    if executor not in EXECUTORS:
        raise ValueError(f"executor={executor!r} is not one of {', '.join(map(repr, EXECUTORS))}")
    if not callable(fn):
        raise ValueError(f"fn={fn!r} is not callable")
    if max_workers is not None and (isinstance(max_workers, bool)
                                    or not isinstance(max_workers, int) or max_workers < 1):
        raise ValueError(f"max_workers={max_workers!r} must be None or an integer >= 1")
    if progress is not None and not callable(progress):
        raise ValueError(f"progress={progress!r} must be None or a callable "
                         "(n_done, n_jobs, JobDone) -> None")
    if ray_address is not None and executor != "ray":
        raise ValueError(f"ray_address={ray_address!r} is only used with executor='ray', "
                         f"not executor={executor!r}")
    if isinstance(jobs, Mapping) or not isinstance(jobs, Sequence):
        raise ValueError(f"jobs must be a list of dicts of keyword arguments, got "
                         f"{type(jobs).__name__}")
    job_list = []
    for i, job in enumerate(jobs):
        if not isinstance(job, Mapping) or not all(isinstance(k, str) for k in job):
            raise ValueError(f"jobs[{i}]={_short_repr(job)} is not a dict of keyword arguments "
                             "(str keys)")
        job_list.append(dict(job))
    if executor != "serial":
        _check_sendable(fn, executor)
    if executor == "ray":
        _import_ray()
    return job_list


def _check_sendable(fn: Callable[..., Any], executor: str) -> None:
    """Workers receive fn by module and name: it must be importable there."""
    name = getattr(fn, "__qualname__", "")
    hint = ("it must be a module-level function (a def at the top of an importable module); "
            "or use executor='serial'")
    if "<lambda>" in name or "<locals>" in name:
        raise ValueError(f"fn={name!r} is a lambda or a function defined inside a function, "
                         f"which executor={executor!r} cannot send to worker processes; {hint}")
    main = sys.modules.get("__main__")
    if (executor == "local" and getattr(fn, "__module__", None) == "__main__"
            and not getattr(main, "__file__", None)):
        # Spawned workers re-import the main script; an interactive session has none.
        raise ValueError(f"fn={name!r} is defined in an interactive __main__, which spawned "
                         f"workers cannot import; {hint}")
    try:
        pickle.dumps(fn)
    except Exception as exc:
        raise ValueError(f"fn={fn!r} cannot be pickled ({exc}); {hint}") from exc


def _short_repr(value: Any, limit: int = 300) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[:limit] + "..."
