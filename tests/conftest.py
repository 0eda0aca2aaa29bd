"""Test set-up: 64-bit JAX (enabled by importing cnmhe) and a fixed hypothesis profile."""

import os

from hypothesis import settings

import cnmhe  # noqa: F401  (enables float64)

os.environ.setdefault("MPLBACKEND", "Agg")
settings.register_profile("ci", max_examples=40, deadline=None)
settings.load_profile("ci")
