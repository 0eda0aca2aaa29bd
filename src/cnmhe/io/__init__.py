"""Flight logs (schema, importers, validation, resampling) and atomic artifact writing.

Schema and conventions: docs/flight_logs.md. Everything here is NumPy set-up code that runs
once, before anything is compiled; it never imports the simulator or runs an estimator.
"""

from cnmhe.io._atomic import (
    atomic_path,
    atomic_paths,
    atomic_write_bytes,
    atomic_write_text,
    process_alive,
)
from cnmhe.io._crazyflie import import_crazyflie
from cnmhe.io._csvmap import ColumnSpec, CsvMapping, import_csv
from cnmhe.io._frames import (
    Q_ENU_NED,
    Q_FRD_FLU,
    R_ENU_NED,
    R_FRD_FLU,
    euler_zyx_to_quat,
    frd_to_flu,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
    quat_to_euler_zyx,
    rot_ned_frd_to_enu_flu,
)
from cnmhe.io._json import json_default
from cnmhe.io._logfile import read_log, sidecar_path, write_log
from cnmhe.io._meta import FRAMES, SCHEMA_VERSION, LogMeta, ThrustMap
from cnmhe.io._records import write_record
from cnmhe.io._resample import ResampleReport, resample_log
from cnmhe.io._schema import FlightLog
from cnmhe.io._ulog import import_ulog
from cnmhe.io._validate import (
    LogIssue,
    LogValidationError,
    LogValidationWarning,
    ValidationConfig,
    check_columns,
    validate_columns,
    validate_log,
)

__all__ = [
    "FRAMES", "Q_ENU_NED", "Q_FRD_FLU", "R_ENU_NED", "R_FRD_FLU", "SCHEMA_VERSION",
    "ColumnSpec", "CsvMapping", "FlightLog", "LogIssue", "LogMeta", "LogValidationError",
    "LogValidationWarning", "ResampleReport", "ThrustMap", "ValidationConfig", "atomic_path",
    "atomic_paths", "atomic_write_bytes", "atomic_write_text", "check_columns", "process_alive",
    "euler_zyx_to_quat", "frd_to_flu", "import_crazyflie", "import_csv", "import_ulog",
    "json_default", "ned_to_enu", "quat_ned_frd_to_enu_flu", "quat_to_euler_zyx", "read_log",
    "resample_log", "rot_ned_frd_to_enu_flu", "sidecar_path", "validate_columns", "validate_log",
    "write_log", "write_record",
]
