"""Write a flight over a link as `cnmhe fly` writes one: metrics.json, flight.parquet and the
two pictures, plus log.parquet in the flight-log schema (for `cnmhe replay` and
`cnmhe train --logs`)."""

from __future__ import annotations

from pathlib import Path

from cnmhe.dynamics import VehicleParams
from cnmhe.experiments import FlightResult, flight_metrics, link_metrics, write_flight
from cnmhe.hardware._loop import LinkFlight
from cnmhe.hardware._records import link_log, link_record
from cnmhe.io import write_log
from cnmhe.sim import LoopConfig
from cnmhe.world import CONTEXT_NAMES, Lab


def link_metrics_of(flight: LinkFlight, record, *, has_estimate: bool, truth: bool,
                    cfg: LoopConfig | None) -> dict:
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
              "offboard_programs": flight.programs})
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
                              truth=truth is not None, cfg=cfg)
    metrics = write_flight(FlightResult(record, metrics), out, meta, fans=fans, bounds=bounds,
                           title=title, lab=lab)
    notes = {k: str(v) for k, v in meta.items()}
    write_log(link_log(flight, params, log_context, source=f"cnmhe hw fly {meta.get('uri', '')}",
                       notes=notes), out / "log.parquet")
    return metrics
