"""Which estimators a log replay runs: the classical baselines (the disturbance EKF, the
hand-tuned MHE), the references (zero force, low-pass observers of the velocity-derived residual
with a cutoff chosen on training logs), a trained model file, and the example logs shipped with
the package."""

from __future__ import annotations

import re
from importlib import resources
from pathlib import Path

import numpy as np

from cnmhe.dynamics import VehicleParams
from cnmhe.estimation import (
    DisturbanceEKF,
    FixedWeightMHE,
    LowPassObserver,
    MHEConfig,
    NeuroMHE,
    WeightMap,
    ZeroEstimator,
)
from cnmhe.learning import load_model, read_meta, skeleton_from_meta
from cnmhe.logs._replay import ESTIMATOR_RATE_HZ, replay_batch, vehicle_for_log
from cnmhe.logs._replay_logs import pooled, squared_errors

# The cutoffs `choose_cutoff` tries, Hz: half an octave apart from slow to the Nyquist's fifth.
LOWPASS_CANDIDATES_HZ: tuple[float, ...] = (0.25, 0.5, 1.0, 2.0, 3.0, 5.0)


def example_log_paths() -> list[Path]:
    """The example flight logs shipped in cnmhe/data/example_logs (Parquet, sorted by name)."""
    folder = resources.files("cnmhe") / "data" / "example_logs"
    paths = sorted(Path(str(p)) for p in folder.iterdir() if p.name.endswith(".parquet"))
    if not paths:
        raise FileNotFoundError(f"no example logs in {folder}; regenerate them with "
                                "scripts/make_example_logs.py")
    return paths


def common_vehicle(logs) -> VehicleParams:
    """The vehicle (mass, inertia) the logs share; ValueError if they disagree."""
    params, _ = vehicle_for_log(logs[0].meta)
    for log in logs[1:]:
        m = log.meta
        if not (np.isclose(m.mass, logs[0].meta.mass, rtol=1e-9)
                and np.allclose(m.inertia, logs[0].meta.inertia, rtol=1e-9, atol=0.0)):
            raise ValueError(f"logs disagree on the vehicle: mass {m.mass} kg / inertia "
                             f"{np.diag(m.inertia).tolist()} vs {logs[0].meta.mass} kg / "
                             f"{np.diag(logs[0].meta.inertia).tolist()}; replay one vehicle's "
                             "logs at a time")
    return params


def replay_config(exact: bool = False, **fields) -> MHEConfig:
    """The MHE setting of a replay: `MHEConfig.deployed` (a replay needs no gradient), or with
    exact=True the default (training) setting.

    The force d_f is the same in both wherever both accept the solve (its linear chains are
    solved exactly either way), d_t within ~1e-10 N m; the default's tighter tolerance rejects
    a few more solves (it then holds the last estimate: 2 of the example logs' 4825 frames).
    """
    return MHEConfig(**fields) if exact else MHEConfig.deployed(**fields)


def baseline_estimators(vehicle: VehicleParams, exact: bool = False) -> dict:
    """The classical baselines: the disturbance EKF and the hand-tuned fixed-weight MHE (in the
    setting of `replay_config(exact)`)."""
    return {"ekf": DisturbanceEKF(vehicle=vehicle),
            "mhe": FixedWeightMHE(replay_config(exact, vehicle=vehicle))}


def lowpass_name(cutoff_hz: float) -> str:
    """The estimator name of a low-pass observer: "lp2Hz", "lp0_5Hz" (a column name)."""
    return f"lp{cutoff_hz:g}Hz".replace(".", "_")


def reference_estimators(vehicle: VehicleParams, lowpass_hz=()) -> dict:
    """The references every estimate is judged against: "zero" (no force at all) and a
    low-pass observer per cutoff in `lowpass_hz` (Hz; `LowPassObserver`)."""
    out: dict = {"zero": ZeroEstimator()}
    for fc in lowpass_hz:
        out[lowpass_name(float(fc))] = LowPassObserver(vehicle, float(fc),
                                                       1.0 / ESTIMATOR_RATE_HZ)
    return out


def choose_cutoff(preps, vehicle: VehicleParams, candidates=LOWPASS_CANDIDATES_HZ,
                  warmup_s: float = 2.0) -> tuple[float, dict[float, float | None]]:
    """The low-pass cutoff (Hz) of the lowest pooled force RMSE over `preps` (training logs
    only: choosing it on the logs it is scored on would flatter it), and every candidate's
    pooled RMSE (N)."""
    if not preps:
        raise ValueError("choose_cutoff: no training logs given")
    items = [(p.meas, p.info) for p in preps]
    scores: dict[float, float | None] = {}
    for fc in candidates:
        out = replay_batch(LowPassObserver(vehicle, float(fc), 1.0 / ESTIMATOR_RATE_HZ), items)
        errs = [squared_errors(F, np.asarray(p.info.F_true_w), np.asarray(p.meas.valid),
                               np.asarray(p.info.t), warmup_s)
                for (F, _, _), p in zip(out, preps, strict=True)]
        scores[float(fc)] = pooled(errs)["rmse"]
    finite = {fc: v for fc, v in scores.items() if v is not None}
    if not finite:
        raise ValueError("choose_cutoff: no training log has a reference force")
    return min(finite, key=lambda fc: finite[fc]), scores


def model_estimator(path: str | Path, vehicle: VehicleParams, exact: bool = False):
    """(name, estimator) of a trained model file (cnmhe.learning's format): a NeuroMHE with the
    file's network, weight map and horizon, on `vehicle`, in the setting of
    `replay_config(exact)`.

    Raises ValueError when the file is not a readable model (the loader says why).
    """
    def skeleton(meta):
        horizon = int(meta.get("weightmap", {}).get("horizon", 10))
        return skeleton_from_meta(meta, WeightMap(horizon=horizon))

    net, meta = load_model(path, skeleton)
    mhe = meta.get("mhe", {})
    horizon = int(mhe.get("horizon", 10))
    cfg = replay_config(exact, horizon=horizon, dt=float(mhe.get("dt", 0.02)), vehicle=vehicle)
    name = f"{meta.get('kind', 'model')}-{meta.get('context', Path(path).stem)}"
    return re.sub(r"[^A-Za-z0-9_\-]", "-", name), NeuroMHE(cfg, WeightMap(horizon=horizon), net)


def training_digests(*paths: str | Path) -> set[str]:
    """The SHA-256 digests of the logs the model files were trained on (empty for models
    trained in the simulator); `replay_logs(trained_on=...)` flags those logs."""
    out: set[str] = set()
    for p in paths:
        logs = read_meta(p)[0].get("training", {}).get("logs") or []
        out |= {d["sha256"] for d in logs if "sha256" in d}
    return out
