"""A flight over a link as the project's two records: the simulator's `FlightRecord` (what
`cnmhe fly` writes as flight.parquet, metrics and pictures) and a `FlightLog` in the log
schema (what `cnmhe replay` and `cnmhe train --logs` read).

A real vehicle tells only what it measured, so the FlightRecord's "true" columns hold its own
estimate (position, velocity, attitude, rate) and NaN for what nobody measured (the wind's force
and torque, the wind); the simulated Crazyflie adds its truths (`SimCrazyflie.truth`), so the
same flight over ``sim://`` gives the metrics `cnmhe fly` gives.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cnmhe.dynamics import VehicleParams
from cnmhe.hardware._loop import LinkFlight
from cnmhe.io import FlightLog, LogMeta
from cnmhe.sim import FlightRecord


def link_record(flight: LinkFlight, truth=None) -> FlightRecord:
    """The flight as a FlightRecord (NumPy leaves, one row per frame).

    Args:
        flight: from `fly_over_link`.
        truth: a `SimTruth` (stacked, at least as many frames), or None on a real vehicle.
    """
    T = len(flight.t)
    pk = flight.packets
    nan3 = np.full((T, 3), np.nan)
    true: dict[str, Any]
    if truth is None:
        true = dict(p_w=pk.p_w, v_w=pk.v_w, q_wb=pk.q_wb, omega_b=pk.omega_b, p_est=pk.p_w,
                    v_est=pk.v_w, F_true_w=nan3, tau_true_b=nan3, F_res_w=nan3,
                    tau_res_b=nan3, wind_w=nan3, context=np.full(T, -1, np.int32),
                    crashed=np.zeros(T, bool))
    else:
        true = {name: np.asarray(getattr(truth, name))[:T] for name in (
            "p_w", "v_w", "q_wb", "omega_b", "p_est", "v_est", "F_true_w", "tau_true_b",
            "F_res_w", "tau_res_b", "wind_w", "context", "crashed")}
        # the simulation knows what the uplink delivered; a real link only what was sent
        true["uplink_ok"] = np.asarray(truth.uplink_ok, bool)[:T]
    cols: dict[str, Any] = dict(
        t=flight.t, p_ref=flight.p_ref, F_est_w=flight.F_est_w, tau_est_b=flight.tau_est_b,
        f_cmd=pk.f, M_cmd=pk.M_b, downlink_ok=flight.valid, est_tag=flight.est_tag,
        **{"uplink_ok": flight.sent, **true})
    return FlightRecord(**cols)


def link_log(flight: LinkFlight, params: VehicleParams, context: str, *, source: str,
             notes: dict | None = None) -> FlightLog:
    """The flight as a FlightLog: row k is the packet the off-board side held in frame k
    (valid: it arrived in that frame), labelled with `context` (a context's name, or
    "unlabelled"), as `cnmhe.logs.record_to_log` writes a simulated flight's packets."""
    pk = flight.packets
    T = len(flight.t)
    meta = LogMeta.from_vehicle(params, context, source=source, notes={
        "rows": "packets received off board, one per 50 Hz frame",
        "outcome": flight.outcome, **(notes or {})})
    a = np.asarray
    return FlightLog(t=flight.t, p_w=a(pk.p_w), v_w=a(pk.v_w), q_wb=a(pk.q_wb),
                     omega_b=a(pk.omega_b), meta=meta, thrust=a(pk.f), M_b=a(pk.M_b),
                     context=np.full(T, context, object), valid=flight.valid)
