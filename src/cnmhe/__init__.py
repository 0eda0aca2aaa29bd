"""Contextual NeuroMHE: learned moving-horizon wind estimation for quadrotors.

Layers, from the bottom: runtime, dynamics, world, trajectories, io, estimation, control, sim,
learning, contextual, report, then experiments (simulation) and logs (flight logs) side by side,
and cli on top; a package imports only those below it (the contract in pyproject.toml, checked by
`make lint`). The estimator and the controller never import the simulator, so the same code runs
on simulated flights, on logs and on hardware.

Importing cnmhe sets nothing up: call `cnmhe.configure()` first (float64, CPU devices, the
compilation cache), as the command line and the tests do.
"""

from cnmhe.runtime import configure

__version__ = "0.1.0"

__all__ = ["__version__", "configure"]
