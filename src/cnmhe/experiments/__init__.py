"""Simulation experiments: methods, flights, metrics, the evaluation grid, bank building with the
simulator as the source, and the reproduction of the paper's evaluation."""

from cnmhe.experiments._methods import METHODS, Method, base_method, check_method
from cnmhe.experiments._metrics import ape, flight_metrics, mean_interval

__all__ = ["METHODS", "Method", "ape", "base_method", "check_method", "flight_metrics",
           "mean_interval"]
