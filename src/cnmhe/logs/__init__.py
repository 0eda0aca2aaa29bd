"""The log pipeline: flight logs as packets (replay), the estimators a replay runs, log data sets
and their splits, training a context's model from logs, and a model bank built from logs
(Algorithm 1 with logs as the source). Simulated flights become logs through `_recorder.py`."""

from cnmhe.logs._bank import (
    LogBankResult,
    LogSource,
    bank_estimator_from_folder,
    fit_drag,
    recogniser_drag,
    select_from_logs,
    train_on_logs,
)
from cnmhe.logs._estimators import (
    LOWPASS_CANDIDATES_HZ,
    baseline_estimators,
    choose_cutoff,
    common_vehicle,
    example_log_paths,
    lowpass_name,
    model_estimator,
    reference_estimators,
    replay_config,
    training_digests,
)
from cnmhe.logs._logset import LogSet, load_log_set, log_context_space, rmse_by_context
from cnmhe.logs._plots import force_unit
from cnmhe.logs._recorder import PacketRecorder, record_to_log, recorded_packets
from cnmhe.logs._replay import (
    ESTIMATOR_RATE_HZ,
    PreparedLog,
    ReplayWarning,
    log_to_packets,
    prepare_log,
    replay,
    replay_batch,
    vehicle_for_log,
)
from cnmhe.logs._replay_logs import (
    ReplayResult,
    force_rmse,
    pooled,
    read_logs,
    replay_logs,
    squared_errors,
)
from cnmhe.logs._start import check_init_file, hand_start, tuned_start
from cnmhe.logs._train import (
    DEFAULT_LOG_BATCH,
    LogFlight,
    LogTraining,
    check_log_folder,
    default_log_config,
    log_digest,
    log_loss,
    log_train_config,
    start_network,
    train_from_logs,
    training_flights,
)
from cnmhe.logs._tune import fit_theta, pooled_by_context, save_tuned, theta_of

__all__ = [
    "LOWPASS_CANDIDATES_HZ", "ReplayResult", "choose_cutoff", "force_unit", "lowpass_name",
    "pooled", "reference_estimators", "squared_errors", "fit_theta", "pooled_by_context",
    "save_tuned", "theta_of", "fit_drag", "recogniser_drag",
    "DEFAULT_LOG_BATCH", "ESTIMATOR_RATE_HZ", "LogBankResult", "LogFlight", "LogSet",
    "LogSource", "LogTraining",
    "PacketRecorder", "PreparedLog", "ReplayWarning",
    "bank_estimator_from_folder", "baseline_estimators", "check_log_folder", "common_vehicle",
    "default_log_config", "example_log_paths", "force_rmse", "load_log_set", "log_context_space",
    "log_digest", "log_loss", "log_to_packets", "log_train_config", "model_estimator",
    "prepare_log", "read_logs",
    "record_to_log", "recorded_packets", "replay", "replay_batch", "replay_config",
    "replay_logs", "rmse_by_context", "select_from_logs", "train_from_logs", "train_on_logs",
    "training_digests", "training_flights", "vehicle_for_log",
    "check_init_file", "hand_start", "start_network", "tuned_start",
]
