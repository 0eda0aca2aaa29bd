"""Write a flight over a link as `cnmhe fly` writes one: metrics.json, flight.parquet and the
two pictures, plus log.parquet in the flight-log schema (for `cnmhe replay` and
`cnmhe train --logs`)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cnmhe.dynamics import VehicleParams
from cnmhe.experiments import FlightResult, flight_metrics, link_metrics, write_flight
from cnmhe.hardware._loop import LinkFlight
from cnmhe.hardware._records import link_log, link_record
from cnmhe.io import write_log
from cnmhe.sim import LoopConfig
from cnmhe.world import CONTEXT_NAMES, Lab


def _stats_ms(x) -> dict:
    x = 1e3 * np.asarray(x, float)
    if x.size == 0:
        return {"p50": None, "max": None}
    return {"p50": float(np.percentile(x, 50)), "max": float(x.max())}


def radio_figures(flight: LinkFlight, truth=None) -> dict:
    """The radio as the flight measured it: `link_quality`, the fraction of frames in which a
    new state packet arrived (all frames flown); on ``sim://`` also the measured ages, ms (p50,
    max): `state_age_ms`, of each state packet when the off-board side took it (its frame's
    time minus the vehicle's send stamp), `setpoint_age_ms`, of each setpoint when the vehicle
    took it, and `state_to_setpoint_ms`, their sum at the medians (a state's effect on the
    vehicle's commands). On a real link the two clocks differ and only the quality is given."""
    valid = np.asarray(flight.valid, bool)
    out: dict = {"link_quality": float(valid.mean()) if valid.size else None}
    if truth is not None:
        T = len(flight.t)
        state_age = (np.asarray(flight.t) - np.asarray(flight.packets.t))[valid]
        got = np.asarray(truth.uplink_ok, bool)[:T] & np.asarray(flight.sent, bool)
        sp_age = np.asarray(truth.uplink_age_s, float)[:T][got]
        out["state_age_ms"], out["setpoint_age_ms"] = _stats_ms(state_age), _stats_ms(sp_age)
        a, b = out["state_age_ms"]["p50"], out["setpoint_age_ms"]["p50"]
        out["state_to_setpoint_ms"] = None if a is None or b is None else a + b
    return out


def link_metrics_of(flight: LinkFlight, record, *, has_estimate: bool, truth: bool,
                    cfg: LoopConfig | None, radio: dict | None = None) -> dict:
    """metrics.json of a flight over a link: `cnmhe fly`'s metrics (APE against the truth on
    ``sim://``, against the vehicle's own estimate on a real one), the outcome, the safety
    events and the off-board step's timing per frame."""
    names = list(CONTEXT_NAMES) if truth else None
    m = flight_metrics(record, has_estimate=has_estimate and truth, context_names=names)
    if cfg is not None and truth:
        m.update(link_metrics(cfg))
    m.update({"ape_of": "simulator truth" if truth else "vehicle's own estimate",
              "outcome": flight.outcome,
              "events": [ev._asdict() for ev in flight.events],
              "loop_timing_ms": flight.timing(),
              "offboard_programs": flight.programs,
              "radio": radio if radio is not None else radio_figures(flight)})
    return m


def write_link_flight(flight: LinkFlight, out: Path, meta: dict, *, params: VehicleParams,
                      has_estimate: bool, truth=None, cfg: LoopConfig | None = None,
                      log_context: str = "unlabelled", fans=None, bounds=None,
                      title: str = "", lab: Lab | None = None) -> dict:
    """Write the flight into `out` and return its metrics.

    Args:
        flight: from `fly_over_link`. meta: what the run was (written into metrics.json and
            both Parquet files' metadata).
        params: the vehicle (the log's mass and inertia).
        has_estimate: the method estimates the disturbance (its force error is reported
            where the truth is known).
        truth: the simulated Crazyflie's `truth()`, or None on a real vehicle.
        cfg: the loop configuration (the radio's latencies in metrics.json).
        log_context: the log's context label (the training context the fans were set to).
        fans, bounds, title, lab: for the pictures, as `experiments.write_flight`.
    """
    out = Path(out)
    record = link_record(flight, truth)
    metrics = link_metrics_of(flight, record, has_estimate=has_estimate,
                              truth=truth is not None, cfg=cfg,
                              radio=radio_figures(flight, truth))
    metrics = write_flight(FlightResult(record, metrics), out, meta, fans=fans, bounds=bounds,
                           title=title, lab=lab)
    notes = {k: str(v) for k, v in meta.items()}
    write_log(link_log(flight, params, log_context, source=f"cnmhe hw fly {meta.get('uri', '')}",
                       notes=notes), out / "log.parquet")
    return metrics
