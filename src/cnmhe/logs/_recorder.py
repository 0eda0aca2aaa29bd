"""Simulated flights as flight logs: what the off-board side received, in the log schema.

A log from a real vehicle holds what the vehicle measured and sent (its EKF's state, its gyro,
its commands), not the truth; so does the log of a simulated flight made here. Row k of the log
is the packet the off-board estimator received in frame k (t = k * frame_dt), so replaying the
log feeds an estimator exactly the packets the live one got.

The FlightRecord holds the on-board EKF's position and velocity and the frame-mean commands,
but the true attitude and body rate, not the EKF's. For an exact export, fly with a
`PacketRecorder` around the estimator: it stores every packet it passes on (in its state, which
`simulate(..., return_carry=True)` returns), and `record_to_log(..., packets=...)` writes those.
Without it the attitude and rate columns are the true ones of the packet's time (a close
approximation: the EKF's attitude error and the gyro noise are missing), recorded in the notes.
"""

from __future__ import annotations

from typing import NamedTuple

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from cnmhe.estimation import DisturbanceEstimator, DownlinkMeas
from cnmhe.io import FlightLog, LogMeta


class RecorderState(NamedTuple):
    """The wrapped estimator's state and the packets received so far (rows k < count)."""

    inner: object
    count: jnp.ndarray
    meas: DownlinkMeas  # leaves (n_frames, ...)
    p_meas: jnp.ndarray  # (n_frames, 3) position sent with each packet


class PacketRecorder(eqx.Module):
    """Protocol wrapper that records each packet (and its measured position) for export.

    Attributes:
        inner: the estimator whose estimates it returns unchanged.
        n_frames: rows to keep (static); packets beyond it are not recorded.
    """

    inner: DisturbanceEstimator
    n_frames: int = eqx.field(static=True)

    def __check_init__(self):
        if not isinstance(self.n_frames, int) or self.n_frames < 1:
            raise ValueError(f"PacketRecorder.n_frames = {self.n_frames!r}: must be an integer "
                             ">= 1 (the flight's frame count)")

    def init(self, x0: DownlinkMeas) -> RecorderState:
        n = self.n_frames
        empty = DownlinkMeas(jnp.zeros((n, 3)), jnp.zeros((n, 3)), jnp.zeros((n, 4)),
                             jnp.zeros(n), jnp.zeros((n, 3)), jnp.zeros(n, bool))
        return RecorderState(self.inner.init(x0), jnp.zeros((), jnp.int32), empty,
                             jnp.zeros((n, 3)))

    def update(self, state: RecorderState, meas: DownlinkMeas, info):
        k = state.count  # past n_frames the write is dropped (scatter mode "drop")
        rows = DownlinkMeas(*(jnp.asarray(buf).at[k].set(jnp.asarray(x, buf.dtype), mode="drop")
                              for buf, x in zip(state.meas, meas, strict=True)))
        p = state.p_meas.at[k].set(info.p_meas, mode="drop")
        inner, F, tau = self.inner.update(state.inner, meas, info)
        return RecorderState(inner, state.count + 1, rows, p), F, tau

    def tag(self, state: RecorderState):
        tag = getattr(self.inner, "tag", None)  # optional in the protocol
        if tag is not None:
            return tag(state.inner)
        return jnp.asarray(-1)


class Packets(NamedTuple):
    """The packets of one flight, NumPy: meas (T, ...) and the position sent with them (T, 3)."""

    meas: DownlinkMeas
    p_meas: np.ndarray


def recorded_packets(state: RecorderState, n_frames: int | None = None) -> Packets:
    """The packets a `PacketRecorder` saw (its final state, e.g. `carry.est` of `simulate`)."""
    kept = state.p_meas.shape[0]
    n = min(int(state.count), kept) if n_frames is None else int(n_frames)
    if n > kept:
        raise ValueError(f"recorded_packets: n_frames = {n} but the recorder kept {kept} rows")
    meas = DownlinkMeas(*(np.asarray(x)[:n] for x in state.meas))
    return Packets(meas, np.asarray(state.p_meas)[:n])


def _shift(a: np.ndarray, lag: int, first) -> np.ndarray:
    """Row k -> a[k - lag]; rows before the start take `first`."""
    a = np.asarray(a, float)
    out = np.empty_like(a)
    out[lag:] = a[:len(a) - lag] if lag else a
    out[:lag] = first
    return out


def record_to_log(record, params, context: str, *, packets: Packets | None = None,
                  latency_frames: int = 1, measured_force: bool = True,
                  notes: dict | None = None) -> FlightLog:
    """Export one simulated flight (FlightRecord without a batch axis) as a FlightLog.

    Args:
        record: the flight's FlightRecord (NumPy).
        params: the VehicleParams it flew with (mass, inertia, name).
        context: the context label of the log (for example a training context's name).
        packets: what a PacketRecorder saw (exact export); None: rebuilt from the record.
        latency_frames: the downlink latency L in frames (`cfg.downlink.latency_frames`): the
            packet of frame k carries the state of frame k - L and the commands of frame
            k - 1 - L.
        measured_force: write F_res = the simulator's true aerodynamic force, aligned with the
            packet (the mean over frame k - 1 - L, the interval the packet's transition spans).
        notes: extra facts for meta.notes.
    Returns:
        The log (rows = frames; valid = the packet arrived; rows before the first packet holds
        the vehicle at rest).
    """
    L = int(latency_frames)
    if L < 0:
        raise ValueError(f"record_to_log: latency_frames = {latency_frames!r}; must be >= 0")
    t = np.asarray(record.t, float)
    T = len(t)
    state = lambda a: _shift(a, L, np.asarray(a)[0])  # the held initial packet before arrival
    cmd = lambda a: _shift(a, L + 1, 0.0)  # commands of frame k - 1 - L; none before frame 0
    if packets is None:
        v, omega, q = state(record.v_est), state(record.omega_b), state(record.q_wb)
        f, M = cmd(record.f_cmd), cmd(record.M_cmd)
        p = state(record.p_est)
        valid = np.asarray(record.downlink_ok, bool)
        mode = "record (true attitude and rate in place of the EKF's)"
    else:
        m = packets.meas
        if len(m.valid) != T:
            raise ValueError(f"record_to_log: {len(m.valid)} packets for {T} frames; record "
                             "every frame (PacketRecorder(n_frames=T))")
        v, omega, q, f, M = (np.asarray(x, float) for x in (m.v_w, m.omega_b, m.q_wb, m.f,
                                                             m.M_b))
        p, valid = np.asarray(packets.p_meas, float), np.asarray(m.valid, bool)
        mode = "packets (exactly what the off-board estimator received)"
    F_res = None
    if measured_force:
        F_res = _shift(record.F_true_w, L + 1, np.asarray(record.F_true_w)[0])
    meta = LogMeta.from_vehicle(params, context, source="cnmhe simulator", notes={
        "rows": "packets received off board, one per 50 Hz frame", "export": mode,
        "downlink_latency_frames": L,
        "F_res": "true aerodynamic force, mean over the frame the packet's transition spans "
                 "(the record's F_res_w also has the motors' lag; at take-off that dominates)"
        if measured_force else None, **(notes or {})})
    return FlightLog(t=t, p_w=p, v_w=v, q_wb=q, omega_b=omega, meta=meta, thrust=f, M_b=M,
                     F_res_w=F_res, context=np.full(T, context, object), valid=valid)
