"""The off-board loop over any link: pre-flight checks, the flight, its landing, its record.

One frame (50 Hz): take the newest state packet (or hold the last one, marked not valid), run
the compiled off-board step (estimator + setpoint: a full-state one, or on the attitude path
the Lee controller's roll, pitch, yaw rate and thrust), send it, check the safety limits, wait
for the next frame. The reference (its rise is the take-off, its last segment the landing)
is the one `cnmhe fly` flies, sampled on the same frame grid, so over the simulated Crazyflie
the same seed flies the same flight.

Safety (each a `SafetyEvent` in the result, tested on the simulated Crazyflie):
battery below the limit -> refused before anything flies; a state outside the geofence ->
land; no state for `state_timeout_s` -> hold the last setpoint `hold_s`, then land; a tilt
beyond the limit -> stop the motors; KeyboardInterrupt (Ctrl-C) -> land (a second one during
the landing stops the motors); a landing key (l, space or Enter, `TerminalKeys`) -> land, as
Ctrl-C. Landings are the vehicle's own (`link.land`), so they do not depend on the off-board
side; the firmware's own setpoint timeout stays in force on hardware.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from cnmhe.control import Setpoint
from cnmhe.hardware._keys import KeySource
from cnmhe.hardware._link import SetpointKind, StatePacket, VehicleLink, tilt_deg
from cnmhe.hardware._offboard import OffboardStep, as_meas, frame_info
from cnmhe.hardware._safety import FlightRefused, Safety
from cnmhe.sim import LoopConfig, Scenario, command

_AIRBORNE_M = 0.1  # m above the floor: a flight that ends higher lands before its motors stop


class SafetyEvent(NamedTuple):
    """t (s, vehicle clock), kind ("geofence", "state_lost", "tilt", "interrupt", "key"), what
    was done ("land", "stop") and a sentence for a person."""

    t: float
    kind: str
    action: str
    detail: str


class FrameStatus(NamedTuple):
    """What the progress line shows: t (s), phase ("fly", "hold", "land"), position error (m,
    NaN without state), battery (V), link quality (0..1), and why it holds, lands or stopped
    (the safety event's kind; "" while it flies and when the reference itself ends)."""

    t: float
    phase: str
    error_m: float
    battery_v: float
    link: float
    reason: str = ""


@dataclass
class LinkFlight:
    """The result of `fly_over_link`: per-frame arrays (leading axis frames) and the summary.

    Attributes:
        t: (T,) s. packets: the state held each frame (fields stacked). valid: (T,) a new
        packet arrived. p_ref: (T, 3) the setpoint in force. F_est_w, tau_est_b: (T, 3) the
        estimate (zero while landing). est_tag: (T,). sent: (T,) a setpoint was sent.
        phase: (T,) "fly" / "hold" / "land" / "stopped". compute_ms: off-board step time of
        every flown frame, ms. events: safety events. outcome: "completed", "landed: KIND" or
        "stopped: KIND". programs: compiled programs of the off-board step after the flight.
    """

    t: np.ndarray
    packets: StatePacket
    valid: np.ndarray
    p_ref: np.ndarray
    F_est_w: np.ndarray
    tau_est_b: np.ndarray
    est_tag: np.ndarray
    sent: np.ndarray
    phase: np.ndarray
    compute_ms: np.ndarray
    events: list[SafetyEvent] = field(default_factory=list)
    outcome: str = "completed"
    programs: int = 0

    def timing(self) -> dict:
        """p50, p99 and max of the off-board step per frame, ms (and the frame count)."""
        c = self.compute_ms
        if c.size == 0:
            return {"frames": 0, "p50_ms": None, "p99_ms": None, "max_ms": None}
        return {"frames": int(c.size), "p50_ms": float(np.percentile(c, 50)),
                "p99_ms": float(np.percentile(c, 99)), "max_ms": float(c.max())}


def _f(x) -> Any:
    # NumPy where the Setpoint's fields say JAX: the compiled step takes either, and NumPy
    # reaches it without a dispatch per field
    return np.asarray(x, dtype=float)


def reference_setpoint(sc: Scenario, i: int) -> Setpoint:
    """Row i of the scenario's reference (held at its last row past the end), NumPy."""
    i = min(i, int(sc.ref_p.shape[0]) - 1)
    return Setpoint(_f(sc.ref_p[i]), _f(sc.ref_v[i]), _f(sc.ref_a[i]), _f(sc.ref_j[i]),
                    _f(sc.ref_yaw[i]), _f(sc.ref_yaw_rate[i]))


def _hold_setpoint(p, yaw) -> Setpoint:
    z = _f(np.zeros(3))
    return Setpoint(_f(p), z, z, z, _f(yaw), _f(0.0))


def _outside(p, lo, hi, margin) -> bool:
    """Outside the fence: the flight space grown by `margin`, except below: the floor is no
    fence (a vehicle on it reads a few mm below it, and there is nowhere to land beneath)."""
    p, lo, hi = (np.asarray(x, float) for x in (p, lo, hi))
    return bool(np.any(p[:2] < lo[:2] - margin) or np.any(p > hi + margin))


def wait_first_state(link: VehicleLink, timeout_s: float = 2.0) -> StatePacket:
    """The first state packet the vehicle streams (FlightRefused when none in `timeout_s`)."""
    deadline = time.monotonic() + timeout_s
    while True:
        pkt = link.latest_state()
        if pkt is not None:
            return pkt
        if time.monotonic() > deadline:
            raise FlightRefused(f"{link.uri}: no state packet in {timeout_s:.1f} s; check that "
                                "the estimator runs and a positioning deck is fitted "
                                "(`cnmhe hw check --uri URI`)")
        time.sleep(0.005)


def fly_over_link(link: VehicleLink, cfg: LoopConfig, estimator, sc: Scenario, *,
                  safety: Safety | None = None, n_frames: int | None = None,
                  progress: Callable[[FrameStatus], None] | None = None,
                  setpoint: SetpointKind = "full_state",
                  keys: KeySource | None = None) -> LinkFlight:
    """Fly the scenario's reference over a connected link with `estimator`, then land.

    Args:
        link: a connected `VehicleLink` (the vehicle on the floor at the reference's start).
        cfg: the loop configuration (the uplink's contents follow `cfg.path`).
        estimator: the method's disturbance estimator (compiled here, before take-off).
        sc: the flight: its reference rows (one per frame) and flight space (the geofence).
        safety: the limits (default `Safety()`).
        n_frames: frames of the reference to fly (default all its rows); a flight cut short
            in the air lands before its motors stop.
        progress: called every frame with a FrameStatus (it may raise KeyboardInterrupt).
        setpoint: "full_state" (the on-board controller flies the reference, its acceleration
            carrying the estimate) or "attitude" (this project's Lee controller runs here and
            sends roll, pitch, yaw rate and thrust). The hold after a state loss is a
            full-state setpoint either way: without state, only the vehicle can hold itself.
        keys: polled once per frame while the reference flies; a landing key lands the vehicle
            as Ctrl-C does (`TerminalKeys` of the terminal; `ScriptedKeys` in tests). Entered
            at take-off (a terminal goes into cbreak mode), left on every way out (its mode
            restored). None: no keys.
    Returns:
        LinkFlight. Raises FlightRefused (nothing flown) on a low battery or no state.
    """
    safety = safety or Safety()
    ref = jax.tree.map(np.asarray, sc)  # the reference, read row by row: on the host, once
    dt = float(cfg.frame_dt)
    n = int(n_frames or sc.ref_p.shape[0])
    lo, hi = np.asarray(sc.bounds_lo, float), np.asarray(sc.bounds_hi, float)
    floor_z = float(lo[2])
    safety.check_battery(link.battery_v())
    last: StatePacket = wait_first_state(link)
    step = OffboardStep(cfg, estimator, setpoint)
    est = step.init(last)
    sp0 = reference_setpoint(ref, 0)
    step.compile(est, as_meas(last, False), frame_info(0.0, last, sp0), sp0)

    rows: list[tuple] = []
    compute: list[float] = []
    events: list[SafetyEvent] = []
    zero3 = np.zeros(3)

    def record(k, valid, p_ref, F, tau, tag, sent, phase):
        rows.append((k * dt, last, valid, np.asarray(p_ref, float), np.asarray(F, float),
                     np.asarray(tau, float), int(tag), sent, phase))
        if progress is not None:
            err = float(np.linalg.norm(np.asarray(last.p_w) - np.asarray(p_ref)))
            progress(FrameStatus(k * dt, phase, err, link.battery_v(), link.link_quality(),
                                 why))

    k, since_state, outcome, why = 0, 0.0, "completed", ""
    F = tau = zero3
    tag = -1
    p_cmd, yaw_cmd = np.asarray(sc.ref_p[0], float), float(sc.ref_yaw[0])

    def landing(kind: str, k: int) -> int:
        """Frames of the vehicle's own landing from where it is, then the motors stop."""
        nonlocal last, outcome, why
        why = kind
        z = float(last.p_w[2])
        duration = safety.land_duration_s(z - floor_z)
        link.land(floor_z, duration)
        outcome = f"landed: {kind}" if kind else outcome
        goal = np.array([last.p_w[0], last.p_w[1], floor_z])
        for _ in range(math.ceil((duration + safety.settle_s) / dt)):
            try:
                pkt = link.latest_state()
                if pkt is not None:
                    last = pkt
                record(k, pkt is not None, goal, zero3, zero3, -1, False, "land")
                if tilt_deg(last.q_wb) > safety.max_tilt_deg:
                    return stop("tilt", k)
                link.wait_frame()
            except KeyboardInterrupt:
                events.append(SafetyEvent(k * dt, "interrupt", "stop",
                                          "second Ctrl-C while landing: motors stopped"))
                return stop("interrupt", k)
            k += 1
        link.stop()
        return k

    def stop(kind: str, k: int) -> int:
        nonlocal outcome, why
        why = kind
        link.stop()
        outcome = f"stopped: {kind}"
        if kind == "tilt":
            events.append(SafetyEvent(k * dt, "tilt", "stop", f"tilt "
                                      f"{tilt_deg(last.q_wb):.0f} deg beyond "
                                      f"{safety.max_tilt_deg:.0f} deg: motors stopped"))
        return k

    if keys is not None:  # at take-off: a terminal goes into cbreak mode (left in `finally`)
        keys.__enter__()
    try:
        while k < n:
            pkt = link.latest_state()
            valid = pkt is not None
            if pkt is not None:
                last, since_state = pkt, 0.0
            else:
                since_state += dt
            if tilt_deg(last.q_wb) > safety.max_tilt_deg:
                record(k, valid, p_cmd, F, tau, tag, False, "stopped")
                k = stop("tilt", k) + 1
                break
            if _outside(last.p_w, lo, hi, safety.fence_margin_m):
                events.append(SafetyEvent(k * dt, "geofence", "land", "state at "
                                          f"{np.round(last.p_w, 2).tolist()} m is outside the "
                                          f"flight space + {safety.fence_margin_m} m"))
                k = landing("geofence", k)
                break
            key = keys.poll(k) if keys is not None else None
            if key is not None:  # as Ctrl-C, but seen before this frame's setpoint: land now
                name = {" ": "space", "\r": "Enter", "\n": "Enter"}.get(key, key)
                events.append(SafetyEvent(k * dt, "key", "land", f"key {name} pressed: landing"))
                k = landing("key", k)
                break
            if since_state >= safety.state_timeout_s - 1e-9:
                events.append(SafetyEvent(k * dt, "state_lost", "land", f"no state for "
                                          f"{since_state * 1e3:.0f} ms: hold {safety.hold_s} s, "
                                          "then land"))
                why = "state_lost"
                hold = command(cfg, _hold_setpoint(p_cmd, yaw_cmd), jnp.zeros(3), jnp.zeros(3))
                for _ in range(round(safety.hold_s / dt)):
                    pkt = link.latest_state()
                    if pkt is not None:
                        last = pkt
                    link.send_setpoint(hold)
                    record(k, pkt is not None, p_cmd, zero3, zero3, -1, True, "hold")
                    link.wait_frame()
                    k += 1
                k = landing("state_lost", k)
                break
            sp = reference_setpoint(ref, k)
            t0 = time.perf_counter()
            est, out, F_j, tau_j, tag_j = step(est, as_meas(last, valid),
                                               frame_info(k * dt, last, sp), sp)
            out = jax.tree.map(np.asarray, out)  # waits for the result: what the radio sends
            compute.append(1e3 * (time.perf_counter() - t0))
            F, tau, tag = np.asarray(F_j), np.asarray(tau_j), int(tag_j)
            if setpoint == "attitude":
                link.send_attitude(out)
            else:
                link.send_setpoint(out)
            p_cmd, yaw_cmd = np.asarray(sp.p), float(sp.yaw)
            record(k, valid, sp.p, F, tau, tag, True, "fly")
            link.wait_frame()
            k += 1
        else:
            if float(last.p_w[2]) > floor_z + _AIRBORNE_M:  # cut short (n_frames) in the air
                k = landing("", k)
            else:
                link.stop()  # the reference ended on the floor: motors off
    except KeyboardInterrupt:
        events.append(SafetyEvent(k * dt, "interrupt", "land", "Ctrl-C: landing"))
        if len(rows) == k:  # frame k's record was not written: write it now
            rows.append((k * dt, last, False, p_cmd, F, tau, tag, False, "fly"))
        link.wait_frame()  # frame k recorded, the vehicle not yet past it
        k = landing("interrupt", k + 1)
    finally:
        if keys is not None:  # the terminal's own mode back, however the flight ended
            keys.__exit__(None, None, None)

    t, packets, valid, p_ref, Fs, taus, tags, sent, phase = zip(*rows, strict=True)
    stacked = StatePacket(*(np.stack([np.asarray(x, float) for x in col])
                            for col in zip(*packets, strict=True)))
    return LinkFlight(np.asarray(t), stacked, np.asarray(valid), np.stack(p_ref), np.stack(Fs),
                      np.stack(taus), np.asarray(tags, np.int32), np.asarray(sent),
                      np.asarray(phase), np.asarray(compute), events, outcome, step.programs())
