"""Lab pictures: the force-fraction numbers by hand, and each figure written as a PNG."""

from types import SimpleNamespace

import numpy as np
import pytest

from cnmhe.dynamics import GRAVITY
from cnmhe.report._fig_lab import (
    force_fractions,
    path_labels,
    plot_context_speeds,
    plot_path_forces,
    plot_wind_labels,
    reference_paths,
)
from cnmhe.world import CONTEXTS, ENVIRONMENTS, context_by_name, training_field

pytestmark = pytest.mark.slow  # flights and pictures: `make test-fast` skips this file


def test_force_fractions_by_hand():
    m = 0.03
    weight = m * GRAVITY
    # airborne frames carry 1, 2, 3, 4, 10 % of the weight; the two on the floor 50 %
    frac = np.array([0.5, 0.01, 0.02, 0.03, 0.04, 0.10, 0.5])
    F = np.zeros((7, 3))
    F[:, 1] = frac * weight
    p = np.zeros((7, 3))
    p[1:6, 2] = 0.5
    med, p95 = force_fractions(F, p, m)
    assert med == pytest.approx(0.03)
    assert p95 == pytest.approx(0.04 + 0.8 * (0.10 - 0.04))  # linear interpolation, 4 gaps
    with pytest.raises(ValueError, match="never left"):
        force_fractions(F, np.zeros((7, 3)), m)


def test_labels_along_a_training_line_cross_the_jet():
    ctx = context_by_name("updraft_high")
    pts = np.stack([np.linspace(0.0, 1.5, 31), np.full(31, 0.75), np.full(31, 0.5)], 1)
    lab = path_labels(training_field(ctx), pts, CONTEXTS)
    assert lab[0] == 0 and lab[-1] == 0  # calm at both ends
    assert lab[15] == ctx.index  # the jet's axis at the middle


def test_lab_figures_are_written(tmp_path):
    env = ENVIRONMENTS[0]
    paths = reference_paths(env, 0.5)
    assert set(paths) == {"hover", "square", "figure8"}
    assert np.allclose(paths["square"][:, 2], 0.5)
    out = plot_wind_labels(tmp_path / "labels.png", ENVIRONMENTS[:2], CONTEXTS, 0.5)
    assert out.stat().st_size > 10_000
    t = np.arange(100) * 0.02
    rec = SimpleNamespace(t=t, p_w=np.c_[t, t, np.full(100, 0.5)],
                          F_true_w=np.c_[0.01 * np.sin(t), np.zeros(100), np.zeros(100)])
    out = plot_path_forces(tmp_path / "forces.png", {(1, "square"): rec, (2, "hover"): rec},
                           0.03)
    assert out.stat().st_size > 10_000
    met = {c.index: np.full(5, c.speed) + 0.1 for c in CONTEXTS[1:4]}
    out = plot_context_speeds(tmp_path / "speeds.png", CONTEXTS, met)
    assert out.stat().st_size > 10_000
