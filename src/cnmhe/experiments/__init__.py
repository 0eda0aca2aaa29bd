"""Simulation experiments: methods, flights, metrics, training in the simulator, the evaluation
grid, bank building with the simulator as the source, and the reproduction of the paper's
evaluation."""

from cnmhe.experiments._bands import band_rms, estimate_lag, force_diagnostics, format_diagnostics
from cnmhe.experiments._cltrain import ClosedLoopTraining, train_closed_loop
from cnmhe.experiments._fly import (
    FlightResult,
    fly_batch,
    link_metrics,
    loop_config,
    write_flight,
)
from cnmhe.experiments._fly import fly as fly_one
from cnmhe.experiments._grid import evaluate as evaluate_grid
from cnmhe.experiments._grid import format_table, grid_flights, summarize
from cnmhe.experiments._methods import METHODS, Method, base_method, check_method
from cnmhe.experiments._metrics import ape, flight_metrics, mean_interval
from cnmhe.experiments._recognition import recognition_study
from cnmhe.experiments._reproduce import plan as plan_reproduction
from cnmhe.experiments._reproduce import reproduce as reproduce_run
from cnmhe.experiments._resolve import BANK_METHODS, resolve_method
from cnmhe.experiments._seeds import (
    EVAL_SEED_BASE,
    TRAIN_SEED_BASE,
    VAL_SEED_BASE,
    eval_seed,
    train_seed,
    val_seed,
)
from cnmhe.experiments._simsource import SimSource
from cnmhe.experiments._simtrain import (
    TRAIN_FRAMES,
    SimTraining,
    train_context,
    train_contexts,
    training_summary,
)

__all__ = [
    "BANK_METHODS", "EVAL_SEED_BASE", "METHODS", "TRAIN_FRAMES", "TRAIN_SEED_BASE",
    "VAL_SEED_BASE", "Method",
    "SimSource", "SimTraining", "ape", "base_method", "check_method", "eval_seed", "evaluate_grid",
    "FlightResult",
    "flight_metrics", "fly_batch", "fly_one", "format_table", "grid_flights", "link_metrics",
    "loop_config", "mean_interval", "plan_reproduction", "recognition_study", "reproduce_run",
    "resolve_method", "summarize", "train_context", "train_contexts", "train_seed", "val_seed",
    "write_flight", "band_rms", "estimate_lag", "force_diagnostics", "format_diagnostics",
    "ClosedLoopTraining", "train_closed_loop", "training_summary",
]
