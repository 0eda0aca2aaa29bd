"""Figures and the report: the paper's evaluation (Table I, Figs. 4-7, the headline
percentages) from an `EvalResults`, side by side with the paper's own numbers."""

from cnmhe._intervals import mean_interval
from cnmhe.report._aggregate import (
    MAX_APE_CASES,
    METRICS,
    TABLE1_COLUMNS,
    CellStats,
    aggregate,
    crash_counts,
    mean_over_cells,
)
from cnmhe.report._claims import FULL_TOLERANCE_PCT, VERDICTS, Claim, assess_claims
from cnmhe.report._fig_envs import plot_environments
from cnmhe.report._fig_flights import load_records, plot_flight_figures, read_record
from cnmhe.report._fig_max_ape import plot_max_ape
from cnmhe.report._fig_selection import plot_budget, plot_selection
from cnmhe.report._figures import new_figure, save_figure
from cnmhe.report._flight_plots import plot_ape_over_time, plot_path_3d, shade_contexts, short_name
from cnmhe.report._paper import (
    PAPER_HEADLINE,
    PAPER_LABELS,
    PAPER_MAX_APE_MEAN,
    ROLES,
    TABLE1,
    TABLE1_BOLD,
    Headline,
    headline,
    paper_headline,
    reduction,
)
from cnmhe.report._report import write_report
from cnmhe.report._results import (
    DEFAULT_LABELS,
    ENVS,
    EVAL_TRAJECTORIES,
    EvalResults,
    FlightRow,
)
from cnmhe.report._table1 import best_marks, table1
from cnmhe.report._training import plot_training_curve

__all__ = [
    "DEFAULT_LABELS", "ENVS", "EVAL_TRAJECTORIES", "FULL_TOLERANCE_PCT", "MAX_APE_CASES",
    "METRICS", "PAPER_HEADLINE", "PAPER_LABELS", "PAPER_MAX_APE_MEAN", "ROLES", "TABLE1",
    "TABLE1_BOLD", "TABLE1_COLUMNS", "VERDICTS", "CellStats", "Claim", "EvalResults",
    "FlightRow", "Headline", "aggregate", "assess_claims", "best_marks", "crash_counts",
    "headline", "load_records", "mean_interval", "mean_over_cells", "paper_headline",
    "plot_ape_over_time", "plot_budget", "plot_environments", "plot_flight_figures",
    "plot_max_ape", "plot_path_3d", "plot_selection", "read_record", "reduction",
    "new_figure", "plot_training_curve", "save_figure", "shade_contexts", "short_name", "table1",
    "write_report",
]
