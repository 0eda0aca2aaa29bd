"""run_jobs: serial, spawned local processes and a local Ray instance give the same answers.

Starting workers costs seconds, so each parallel executor runs one mixed batch (module-scoped)
that the tests then inspect. Ray starts once, through run_jobs itself (2 CPUs), and is shut down
at the end. The jobs live in tests/executor_jobs.py: workers import them by module and name.
"""

import os
import pickle
import sys
from typing import NamedTuple

import numpy as np
import pytest

from cnmhe.runtime._executor import (
    JobDone,
    JobError,
    JobFailure,
    _core_blocks,
    _worker_environment,
    run_jobs,
)
from executor_jobs import by_kind, fails_on, sum_of_squares

PARALLEL = ("local", "ray")
NS = (3, 100, 1, 57)


def exact_sums(scale=0.1):
    return [n * (n + 1) * (2 * n + 1) / 6 * scale**2 for n in NS]


class Recorder:
    def __init__(self):
        self.calls = []

    def __call__(self, done, total, info):
        self.calls.append((done, total, info))


def batch_jobs(marker):
    """One batch exercising every behaviour, so each executor starts its workers once."""
    return [
        # cannot finish before job 1, and finishes well after it: Ray's wait lists ready results
        # in submission order, so two that finish within one poll would be seen as 0 then 1
        {"kind": "ordered", "value": 0, "after": marker, "delay": 0.5},
        {"kind": "ordered", "value": 1, "delay": 0.2, "marker": marker},
        *({"kind": "sum_of_squares", "n": n, "scale": 0.1} for n in NS),  # jobs 2-5
        {"kind": "fails_on", "x": 2, "bad": 2},  # job 6
        {"kind": "worker_info"},
        {"kind": "worker_info"},
        {"kind": "ordered", "value": 3, "delay": 0.1},  # job 9
    ]


class Batch(NamedTuple):
    executor: str
    jobs: list
    error: JobError
    calls: list
    env_before: dict
    env_after: dict
    cpus_before: set
    cpus_after: set


@pytest.fixture(scope="module")
def ray_session():
    """Ray is started by the first run_jobs(executor="ray") call and shut down at the end."""
    import ray

    if ray.is_initialized():  # a stray instance would hide the start-up path under test
        ray.shutdown()
    yield
    ray.shutdown()


# starting a local Ray instance is an end-to-end run of its own: slow
@pytest.fixture(scope="module", params=["local", pytest.param("ray", marks=pytest.mark.slow)])
def batch(request, tmp_path_factory):
    if request.param == "ray":
        request.getfixturevalue("ray_session")
    jobs = batch_jobs(str(tmp_path_factory.mktemp(request.param) / "job1_done"))
    progress = Recorder()
    env_before, cpus_before = dict(os.environ), os.sched_getaffinity(0)
    with pytest.raises(JobError) as caught:
        run_jobs(by_kind, jobs, executor=request.param, max_workers=2, progress=progress)
    return Batch(request.param, jobs, caught.value, progress.calls, env_before,
                 dict(os.environ), cpus_before, os.sched_getaffinity(0))


@pytest.mark.slow
def test_parallel_results_in_job_order_and_float64(batch):
    results = batch.error.results
    serial = run_jobs(sum_of_squares, [{"n": n, "scale": 0.1} for n in NS], executor="serial")
    # rtol 1e-12 fails for a float32 worker (its error is ~1e-7 relative).
    np.testing.assert_allclose(results[2:6], exact_sums(), rtol=1e-12)
    np.testing.assert_allclose(results[2:6], serial, rtol=1e-14)
    assert [results[i] for i in (0, 1, 9)] == [0, 1, 3]


@pytest.mark.slow
def test_parallel_progress_once_per_job(batch):
    n = len(batch.jobs)
    assert [(done, total) for done, total, _ in batch.calls] == [(i, n) for i in range(1, n + 1)]
    infos = [info for _, _, info in batch.calls]
    assert all(isinstance(info, JobDone) for info in infos)
    assert sorted(info.index for info in infos) == list(range(n))
    for info in infos:
        assert info.job == batch.jobs[info.index]
        if info.index == 6:
            assert info.result is None and info.failure is batch.error.results[6]
        else:
            assert info.failure is None and info.result == batch.error.results[info.index]


def test_parallel_workers_are_separate_float64_single_threaded(batch):
    # The worker set-up does not leak into this process (Ray itself adds RAY_* variables).
    for name in _worker_environment():
        assert batch.env_after.get(name) == batch.env_before.get(name)
    assert batch.cpus_after == batch.cpus_before
    n = len(batch.cpus_before)
    for info in batch.error.results[7:9]:
        assert info["pid"] != os.getpid()
        assert "--xla_cpu_multi_thread_eigen=false" in info["xla_flags"].split()
        assert info["omp"] == "1"
        assert info["dtype"] == "float64"
        if batch.executor == "local":  # each of the 2 workers has its own half of the CPUs
            assert set(info["cpus"]) <= batch.cpus_before
            assert len(info["cpus"]) in (n // 2, n - n // 2)


def test_parallel_failing_job_is_named_and_the_others_are_kept(batch):
    err = batch.error
    assert err.index == 6 and err.job == {"kind": "fails_on", "x": 2, "bad": 2}
    assert ("job 6 of 10 failed: by_kind(**{'kind': 'fails_on', 'x': 2, 'bad': 2}) raised "
            "ValueError: x=2 is the bad value") in str(err)
    # The traceback is the worker's: it shows the raising line of the job.
    assert 'raise ValueError(f"x={x} is the bad value")' in err.traceback
    assert err.traceback in str(err)
    assert [f.index for f in err.failures] == [6]
    assert isinstance(err.results[6], JobFailure) and err.results[6].error_type == "ValueError"
    assert all(not isinstance(r, JobFailure) for i, r in enumerate(err.results) if i != 6)


def test_parallel_order_is_kept_when_jobs_finish_out_of_order(batch):
    finished = [info.index for _, _, info in batch.calls]
    assert finished.index(1) < finished.index(0)  # job 0 waited for job 1's marker
    assert batch.error.results[:2] == [0, 1]


def test_serial_results_progress_and_failure():
    progress = Recorder()
    results = run_jobs(sum_of_squares, [{"n": n, "scale": 0.1} for n in NS],
                       executor="serial", progress=progress)
    np.testing.assert_allclose(results, exact_sums(), rtol=1e-12)
    assert [(d, t, info.index) for d, t, info in progress.calls] == [
        (1, 4, 0), (2, 4, 1), (3, 4, 2), (4, 4, 3)]
    with pytest.raises(JobError) as caught:
        run_jobs(fails_on, [{"x": x, "bad": 2} for x in range(4)], executor="serial")
    err = caught.value
    assert "job 2 of 4 failed: fails_on(**{'x': 2, 'bad': 2}) raised ValueError" in str(err)
    assert "ValueError: x=2 is the bad value" in err.traceback
    assert [err.results[i] for i in (0, 1, 3)] == [0, 10, 30]


def test_several_failures_are_all_reported():
    jobs = [{"x": 1, "bad": 1}, {"x": 2, "bad": 0}, {"x": 3, "bad": 3}]
    with pytest.raises(JobError, match=r"job 0 of 3 failed.*\(2 of 3 jobs failed: 0, 2\)") as c:
        run_jobs(fails_on, jobs, executor="serial")
    copy = pickle.loads(pickle.dumps(c.value))
    assert str(copy) == str(c.value) and copy.results[1] == 20
    assert [f.index for f in copy.failures] == [0, 2]


@pytest.mark.parametrize("executor", PARALLEL)
def test_lambda_and_local_function_are_rejected(executor):
    with pytest.raises(ValueError, match="lambda.*module-level function"):
        run_jobs(lambda x: x, [{"x": 1}], executor=executor)

    def local(x):
        return x

    with pytest.raises(ValueError, match="defined inside a function.*module-level function"):
        run_jobs(local, [{"x": 1}], executor=executor)


def test_serial_accepts_any_callable_and_empty_jobs():
    assert run_jobs(lambda x: x + 1, [{"x": 1}, {"x": 5}], executor="serial") == [2, 6]
    assert run_jobs(sum_of_squares, [], executor="serial") == []
    assert run_jobs(sum_of_squares, [], executor="local") == []


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"executor": "threads"}, "executor='threads' is not one of 'serial', 'local', 'ray'"),
     ({"max_workers": 0}, "max_workers=0 must be None or an integer >= 1"),
     ({"max_workers": 1.5}, "max_workers=1.5"),
     ({"progress": "yes"}, "progress='yes' must be None or a callable"),
     ({"ray_address": "auto"}, "ray_address='auto' is only used with executor='ray'"),
     ({"jobs": {"n": 1}}, "jobs must be a list of dicts"),
     ({"jobs": [{"n": 1}, 3]}, r"jobs\[1\]=3 is not a dict of keyword arguments")],
)
def test_bad_arguments_are_rejected(kwargs, match):
    args = {"jobs": [{"n": 1, "scale": 1.0}], "executor": "serial", **kwargs}
    jobs = args.pop("jobs")
    with pytest.raises(ValueError, match=match):
        run_jobs(sum_of_squares, jobs, **args)


def test_missing_ray_says_how_to_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # makes `import ray` raise ImportError
    with pytest.raises(ImportError, match=r"pip install 'contextual-neuromhe\[ray\]'"):
        run_jobs(sum_of_squares, [{"n": 1, "scale": 1.0}], executor="ray")


@pytest.mark.parametrize("workers", [1, 2, 3])
def test_core_blocks_partition_the_cpus(workers):
    cpus = os.sched_getaffinity(0)
    blocks = _core_blocks(workers)
    if workers > len(cpus):
        assert blocks is None
        return
    assert len(blocks) == workers and set().union(*blocks) == cpus
    assert sum(len(b) for b in blocks) == len(cpus)  # disjoint
    assert max(map(len, blocks)) - min(map(len, blocks)) <= 1


def test_worker_environment_keeps_explicit_settings():
    env = _worker_environment({})
    assert env["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=false"
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "1"
    env = _worker_environment({"XLA_FLAGS": "--xla_dump_to=x", "OMP_NUM_THREADS": "4"})
    assert env["XLA_FLAGS"] == "--xla_dump_to=x --xla_cpu_multi_thread_eigen=false"
    assert env["OMP_NUM_THREADS"] == "4"
    env = _worker_environment({"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=true"})
    assert env["XLA_FLAGS"] == "--xla_cpu_multi_thread_eigen=true"
