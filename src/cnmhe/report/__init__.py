"""Figures and the report."""

from cnmhe.report._flight_plots import plot_ape_over_time, plot_path_3d, shade_contexts, short_name

__all__ = ["plot_ape_over_time", "plot_path_3d", "shade_contexts", "short_name"]
