"""Importing cnmhe sets nothing up; `configure()` does, and the command line calls it first."""

import subprocess
import sys

import pytest

PROBE = """
import jax
from jax._src import xla_bridge
started = []
real = xla_bridge.backends
xla_bridge.backends = lambda *a, **k: (started.append(1), real(*a, **k))[1]
{imports}
print(int(bool(started)), int(jax.config.jax_enable_x64))
"""


def _probe(imports: str) -> tuple[int, int]:
    out = subprocess.run([sys.executable, "-c", PROBE.format(imports=imports)],
                         capture_output=True, text=True, check=True).stdout.split()
    return int(out[-2]), int(out[-1])


@pytest.mark.slow
def test_importing_the_library_starts_no_jax_backend_and_leaves_precision_alone():
    started, x64 = _probe("import cnmhe, cnmhe.world, cnmhe.sim, cnmhe.experiments, cnmhe.logs")
    assert (started, x64) == (0, 0)


def test_configure_switches_on_float64_and_is_idempotent():
    started, x64 = _probe("import cnmhe\na = cnmhe.configure()\nb = cnmhe.configure()\n"
                          "assert a is b and a.x64")
    assert x64 == 1


@pytest.mark.slow
def test_the_command_line_configures_before_any_command_module_is_imported():
    started, x64 = _probe("import cnmhe.cli\nimport jax.numpy as jnp\n"
                          "assert jnp.asarray(1.0).dtype == jnp.float64")
    assert x64 == 1


@pytest.mark.slow
def test_the_shared_compile_cache_is_locked(tmp_path):
    """Workers share the cache folder; JAX locks its reads and writes only when the cache has a
    size cap, so configure() must set one (a reader once aborted on a half-written entry)."""
    code = ("import os, jax, cnmhe\n"
            f"os.environ['CNMHE_JAX_CACHE'] = {str(tmp_path)!r}\n"
            "rt = cnmhe.configure()\n"
            "from jax._src.lru_cache import LRUCache\n"
            "c = LRUCache(rt.cache_dir, max_size=jax.config.jax_compilation_cache_max_size)\n"
            "print(int(c.eviction_enabled), jax.config.jax_compilation_cache_max_size)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.split()
    assert out[0] == "1" and int(out[1]) >= 1 << 30
