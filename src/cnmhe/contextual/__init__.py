"""Contextual layer: context space, GP selection (Algorithm 1, Eqs. 4-7), baselines, table V.

NumPy set-up code: it runs between training runs, never inside a compiled loop.
"""

from cnmhe.contextual._acquisition import (
    ALPHA_PAPER,
    BETA_PAPER,
    UNTRAINED_LOSS,
    acquisition_loss,
    acquisition_performance,
    fit_alpha,
    observed_best_loss,
)
from cnmhe.contextual._baselines import (
    StudyResult,
    brute_force,
    budget_trace,
    coverage_loss,
    kmedian_greedy,
    oracle_greedy,
    random_order,
    selection_study,
)
from cnmhe.contextual._gp import GPConfig, GPPrediction, gp_predict, target_standardisation
from cnmhe.contextual._selection import (
    ALPHA_MODES,
    SENSES,
    SelectionConfig,
    SelectionTrace,
    select_contexts,
)
from cnmhe.contextual._space import (
    DIRECTIONS,
    EMBEDDINGS,
    LEVELS,
    MAX_CONTEXTS,
    ContextSpace,
    pairwise_distances,
)
from cnmhe.contextual._table import PerformanceTable, plot_table

__all__ = [
    "ALPHA_MODES", "ALPHA_PAPER", "BETA_PAPER", "DIRECTIONS", "EMBEDDINGS", "LEVELS",
    "MAX_CONTEXTS", "SENSES", "UNTRAINED_LOSS", "ContextSpace", "GPConfig", "GPPrediction",
    "PerformanceTable", "SelectionConfig", "SelectionTrace", "StudyResult", "acquisition_loss",
    "acquisition_performance", "brute_force", "budget_trace", "coverage_loss", "fit_alpha",
    "gp_predict", "kmedian_greedy", "observed_best_loss", "oracle_greedy", "pairwise_distances",
    "plot_table", "random_order", "select_contexts", "selection_study", "target_standardisation",
]
