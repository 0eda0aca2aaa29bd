"""Contextual NeuroMHE: learned moving-horizon wind estimation for quadrotors.

Layers (imports point down this list only): dynamics, world, trajectories, sim, control,
estimation, learning, contextual, experiments, io, report. The estimator and the controller never
import the simulator, so the same code runs on simulated flights, on logs and on hardware.
"""

import os

import jax

from cnmhe._devices import configure_cpu_devices

# One JAX device per CPU core, so that batched replays use every core (see _devices.py). Must run
# before anything starts the backend.
configure_cpu_devices()

# The MHE gradient checks need 64-bit; the whole package works in float64 for reproducibility.
jax.config.update("jax_enable_x64", True)

# Compiled closed loops take tens of seconds to build on a small CPU; keep them on disk so the
# next run (and every worker process) reuses them. CNMHE_JAX_CACHE="" switches this off.
_cache = os.environ.get("CNMHE_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache",
                                                        "cnmhe", "jax"))
if _cache:
    jax.config.update("jax_compilation_cache_dir", _cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 2.0)

__version__ = "0.1.0"
