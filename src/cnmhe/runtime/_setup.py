"""The JAX set-up every entry point asks for: `configure()`.

Importing cnmhe changes nothing in JAX. The command line, the tests, the benchmarks, the scripts
and every worker process call `configure()` once, first thing, before any array exists:
- float64 (the MHE's gradient checks and the bit-for-bit reproducibility need it);
- one JAX CPU device per usable core, so batched replays use every core (`_devices.py`; this
  can only be chosen before the JAX backend starts);
- a persistent compilation cache, so the next run and every worker reuse compiled loops
  (CNMHE_JAX_CACHE="" switches it off, another path moves it). It is given a size cap, which is
  what makes JAX take a file lock around each read and write: without one, a worker could read
  an entry another process was still writing and abort inside XLA's deserialiser.
CNMHE_COMPILE_LOG=PATH makes a process append, as it goes and when it exits, one JSON line per
program it traced or compiled (what, how long, which command and which test), for finding where
a run's time goes (`scripts/compile_report.py` sums a run's lines).
A library user who builds on cnmhe calls it too (`cnmhe.configure()`).
"""

from __future__ import annotations

import atexit
import json
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import jax

from cnmhe.runtime._devices import configure_cpu_devices

CACHE_ENV = "CNMHE_JAX_CACHE"
DEFAULT_CACHE = Path("~/.cache/cnmhe/jax")
CACHE_MAX_BYTES = 4 << 30  # least-recently-used entries go beyond 4 GiB
COMPILE_LOG_ENV = "CNMHE_COMPILE_LOG"


@dataclass(frozen=True)
class Runtime:
    """What `configure()` set: float64, the CPU device count it asked for (None: JAX's
    default), and the compilation cache folder (None: off)."""

    x64: bool
    cpu_devices: int | None
    cache_dir: str | None


_configured: Runtime | None = None


def cache_dir(environ=None) -> str | None:
    """The compilation cache folder from CNMHE_JAX_CACHE (unset: ~/.cache/cnmhe/jax; "": off)."""
    environ = os.environ if environ is None else environ
    value = environ.get(CACHE_ENV)
    if value is None:
        return str(DEFAULT_CACHE.expanduser())
    return value or None


def configure(*, x64: bool = True) -> Runtime:
    """Set up JAX for cnmhe (see the module docstring). Idempotent: later calls return what the
    first one set."""
    global _configured  # one process, one JAX set-up: the state JAX itself keeps
    if _configured is not None:
        return _configured
    devices = configure_cpu_devices()
    jax.config.update("jax_enable_x64", x64)
    folder = cache_dir()
    if folder:
        jax.config.update("jax_compilation_cache_dir", folder)
        # Not the small programs: a cache write and lookup cost more than their compile (a
        # floor of 0 s made the test suite's small compiles 598 -> 763 s, measured).
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)
        jax.config.update("jax_compilation_cache_max_size", CACHE_MAX_BYTES)
    if os.environ.get(COMPILE_LOG_ENV):
        _log_compiles(os.environ[COMPILE_LOG_ENV])
    _configured = Runtime(x64=x64, cpu_devices=devices, cache_dir=folder)
    return _configured


FLUSH_EVERY = 200  # events: a process that dies by a signal loses at most these


def _log_compiles(path: str) -> None:
    """Record JAX's trace, lowering and compile events (compile includes a cache load) of this
    process and append them to `path`, one JSON line each, every FLUSH_EVERY events and at
    exit (a test worker killed by a signal, which skips the exit hooks, kept nothing before)."""
    events: list[dict] = []
    kinds = {"/jax/core/compile/jaxpr_trace_duration": "trace",
             "/jax/core/compile/jaxpr_to_mlir_module_duration": "lower",
             "/jax/core/compile/backend_compile_duration": "compile"}

    def listen(event: str, duration_secs: float, **meta: str | int) -> None:
        if event in kinds:
            events.append({"kind": kinds[event], "s": round(duration_secs, 4),
                           "fun": str(meta.get("fun_name", "")),
                           "test": os.environ.get("PYTEST_CURRENT_TEST", "")})
            if len(events) >= FLUSH_EVERY:
                write()

    def write() -> None:
        command = " ".join(sys.argv)
        lines = "".join(json.dumps({**e, "pid": os.getpid(), "command": command}) + "\n"
                        for e in events)
        events.clear()
        if not lines:
            return
        # one write of an O_APPEND file: the lines of processes writing at once do not mix
        fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, lines.encode())
        finally:
            os.close(fd)

    jax.monitoring.register_event_duration_secs_listener(listen)
    atexit.register(write)
