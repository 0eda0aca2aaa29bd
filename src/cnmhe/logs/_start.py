"""Where training from logs starts: the hand-tuned theta, or a fixed theta fitted by
`cnmhe tune --logs` (`cnmhe train --logs DIR --init PATH`).

A tuned theta is the fixed-weight MHE that fits the logs best; a network that starts at it only
has to learn how the weights should vary with the flight, not first walk from the hand-tuned
weights to the right level (at the paper's Adam rate a weight moves about 2e-4 in log per
update). The file is checked here, at the boundary: it must exist, be a model of kind "fixed"
with the horizon and sample time of the training, and have been fitted on a vehicle of the logs'
mass and inertia (theta is stated for the reference vehicle and scaled by the MHE, so a theta
fitted on another vehicle's logs would be read without error and mean another estimator).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from cnmhe.dynamics import VehicleParams
from cnmhe.estimation import WeightMap, default_theta
from cnmhe.learning import load_model, read_meta, skeleton_from_meta

_FIX = "give the fixed model `cnmhe tune --logs DIR --out OUT` writes (OUT/models/tuned.cnmhe)"


def hand_start(dt: float) -> tuple[np.ndarray, dict]:
    """(theta (25,), start record) of the default start: the hand-tuned weights."""
    theta = np.asarray(default_theta(dt))
    return theta, {"kind": "hand", "theta": theta.tolist()}


def check_init_file(path: str | Path) -> dict:
    """The metadata of `--init PATH` once it is known to be a readable model of kind "fixed";
    ValueError naming the option, the value and the fix otherwise."""
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"--init {path}: no such file; {_FIX}")
    try:
        meta, _ = read_meta(path)
    except ValueError as exc:
        raise ValueError(f"--init {path}: {exc}") from exc
    kind = meta.get("kind")
    if kind != "fixed" or meta.get("net", {}).get("kind") != "fixed":
        raise ValueError(f"--init {path}: a model of kind {kind!r}, not a fixed theta (a "
                         f"network's weights depend on the flight, a start must not); {_FIX}")
    return meta


def tuned_start(path: str | Path, vehicle: VehicleParams, horizon: int, dt: float
                ) -> tuple[np.ndarray, dict]:
    """(theta (25,), start record) of the fixed model file at `path`.

    Args:
        path: a model file of kind "fixed" (`cnmhe tune` writes OUT/models/tuned.cnmhe).
        vehicle: the training logs' vehicle; the file must record the same mass and inertia.
        horizon, dt: the MHE of the training (s); the file's must agree.
    Returns:
        theta in the reference vehicle's units (what a network outputs) and the record that
        goes into the trained model's metadata under training.start.
    Raises:
        ValueError naming --init, the value and the fix.
    """
    path = Path(path)
    meta = check_init_file(path)
    mhe = meta.get("mhe", {})
    got_h, got_dt = int(mhe.get("horizon", -1)), float(mhe.get("dt", np.nan))
    if got_h != horizon or not np.isclose(got_dt, dt, rtol=1e-9):
        raise ValueError(f"--init {path}: fitted for an MHE of horizon {got_h} and dt {got_dt} "
                         f"s, the training uses horizon {horizon} and dt {dt} s; tune again on "
                         "these logs: cnmhe tune --logs DIR")
    rec = meta.get("vehicle")
    if rec is None:
        raise ValueError(f"--init {path}: the file does not say which vehicle it was fitted on "
                         "(written by an older cnmhe); tune again on these logs: cnmhe tune "
                         "--logs DIR")
    m, J = float(vehicle.mass), np.asarray(vehicle.inertia, float)
    J_file = np.asarray(rec["inertia"], float)
    if J_file.shape == (3, 3):
        J_file = np.diag(J_file)
    if not (np.isclose(rec["mass"], m, rtol=1e-9)
            and np.allclose(J_file, J, rtol=1e-9, atol=0.0)):
        raise ValueError(f"--init {path}: fitted on a vehicle of {rec['mass']:g} kg (inertia "
                         f"{J_file.tolist()} kg m^2), the logs are of {m:g} kg "
                         f"({J.tolist()}); tune on these logs: cnmhe tune --logs DIR")
    wm = WeightMap(horizon=horizon)
    net, _ = load_model(path, lambda mt: skeleton_from_meta(mt, wm, dt))
    theta = np.asarray(wm(net(jnp.zeros(6))))
    record = {"kind": "fixed", "model": str(path),
              "model_sha256": hashlib.sha256(path.read_bytes()).hexdigest(),
              "context": meta.get("context"), "theta": theta.tolist()}
    figures = meta.get("training", {}).get("figures")
    if figures is not None:
        record["figures"] = figures
    return theta, record
