"""Test set-up: cnmhe's JAX set-up (`cnmhe.configure()`: float64, CPU devices, compile cache) and a
fixed hypothesis profile."""

import os

from hypothesis import settings

import cnmhe

cnmhe.configure()

os.environ.setdefault("MPLBACKEND", "Agg")
settings.register_profile("ci", max_examples=40, deadline=None)
settings.load_profile("ci")
