"""Methods, flights, metrics and the evaluation grid."""

from cnmhe.experiments._executor import EXECUTORS, JobDone, JobError, JobFailure, run_jobs
from cnmhe.experiments._methods import METHODS, Method, base_method, check_method
from cnmhe.experiments._metrics import ape, flight_metrics, mean_interval

__all__ = ["EXECUTORS", "METHODS", "JobDone", "JobError", "JobFailure", "Method", "ape",
           "base_method", "check_method", "flight_metrics", "mean_interval", "run_jobs"]
