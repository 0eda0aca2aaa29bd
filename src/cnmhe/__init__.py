"""Contextual NeuroMHE: learned moving-horizon wind estimation for quadrotors.

Layers (imports point down this list only): dynamics, world, trajectories, sim, control,
estimation, learning, contextual, experiments, io, report. The estimator and the controller never
import the simulator, so the same code runs on simulated flights, on logs and on hardware.
"""

import jax

# The MHE gradient checks need 64-bit; the whole package works in float64 for reproducibility.
jax.config.update("jax_enable_x64", True)

__version__ = "0.1.0"
