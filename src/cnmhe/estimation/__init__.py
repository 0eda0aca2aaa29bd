"""Estimators: the on-board EKF, the moving-horizon disturbance estimator and its analytic
gradient, the weight map, the disturbance EKF baseline. Nothing here imports the simulator."""

from cnmhe.estimation._ekf import (
    EKFConfig,
    EKFState,
    ekf_init,
    ekf_nav,
    ekf_predict,
    ekf_step,
    ekf_update,
    process_noise,
)
from cnmhe.estimation._ekf_dist import DisturbanceEKF, DisturbanceEKFConfig, DisturbanceEKFState
from cnmhe.estimation._features import FEATURE_SETS, check_features, features_of
from cnmhe.estimation._lowpass import LowPassObserver, LowPassState
from cnmhe.estimation._mhe import (
    STATUS_BAD_INPUT,
    STATUS_NONFINITE,
    STATUS_NOT_CONVERGED,
    STATUS_OK,
    MHEConfig,
    MHESolution,
    MHEState,
    measured_features,
    mhe_carry_sensitivity,
    mhe_init,
    mhe_sensitivity,
    mhe_step,
    mhe_step_and_sensitivity,
)
from cnmhe.estimation._mhe_estimators import FixedWeightMHE, NeuroMHE
from cnmhe.estimation._mhe_model import IDF, IDT, IV, IW
from cnmhe.estimation._nav import NavState
from cnmhe.estimation._oracle import TrueForceOracle
from cnmhe.estimation._protocol import DisturbanceEstimator, DownlinkMeas, FrameInfo
from cnmhe.estimation._scale import REF_INERTIA, REF_MASS, disturbance_scales, theta_scale
from cnmhe.estimation._weights import (
    FixedWeights,
    WeightMap,
    check_theta,
    default_theta,
    theta_from_raw,
    weight_schedule,
)
from cnmhe.estimation._zero import ZeroEstimator

__all__ = [
    "FEATURE_SETS", "check_features", "features_of",
    "REF_INERTIA", "REF_MASS", "LowPassObserver", "LowPassState", "disturbance_scales",
    "theta_scale",
    "STATUS_BAD_INPUT", "STATUS_NONFINITE", "STATUS_NOT_CONVERGED", "STATUS_OK",
    "DisturbanceEKF", "DisturbanceEKFConfig", "DisturbanceEKFState", "DisturbanceEstimator",
    "DownlinkMeas", "EKFConfig", "EKFState", "FixedWeightMHE", "FixedWeights", "FrameInfo", "IDF",
    "IDT", "IV", "IW",
    "MHEConfig", "MHESolution", "MHEState", "NavState", "NeuroMHE", "WeightMap", "ZeroEstimator",
    "check_theta", "default_theta", "ekf_init", "ekf_nav", "ekf_predict", "ekf_step",
    "ekf_update", "measured_features", "mhe_carry_sensitivity", "mhe_init", "mhe_sensitivity",
    "mhe_step", "mhe_step_and_sensitivity", "process_noise", "theta_from_raw",
    "weight_schedule",
    "TrueForceOracle",
]
