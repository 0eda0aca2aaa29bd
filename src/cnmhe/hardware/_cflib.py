"""A real Crazyflie over cflib, behind the link protocol.

cflib (Bitcraze's Python library) is GPL-2.0; this project is MIT. cflib is therefore the
optional ``[hardware]`` extra and this is the only module that imports it, inside
`_import_cflib`, when a cflib URI is opened; nothing else in the project needs it.

State: three log blocks at 100 Hz with the firmware's variable names, each within a log
packet's 26-byte payload (`LOG_BLOCKS`): position and velocity of the on-board estimator
(Kalman, with a Flow or Lighthouse deck or motion capture), its attitude quaternion and the
gyro (as FP16), and the four motor commands with the battery voltage. The motor commands
(16-bit PWM) give the collective thrust and moment through the Crazyflie's thrust map and the
rotor geometry (the estimator's f and M_b). Link quality is the fraction of the log packets
expected over the last second that arrived.

Position: the on-board estimator's, from a Flow or Lighthouse deck, or from a motion-capture
system (`mocap=`, `cnmhe.hardware._mocap`): its body's pose streamed to the estimator with
`cf.extpos.send_extpose`; while the body is lost the adapter withholds the state packets, so
the loop treats it as a lost state.

Commands: full-state setpoints at the loop's 50 Hz whose acceleration feed-forward carries the
disturbance estimate, a = a_ref - F_hat / m (on the "camera" path the uplink already holds
-F_hat / m in its acceleration), so the on-board controller becomes disturbance-aware; or, on
the attitude path, the legacy setpoint `commander.send_setpoint(roll, pitch, yawrate, thrust)`
of this project's Lee controller (`cnmhe.hardware._attitude`), preceded once by the zero-thrust
setpoint that unlocks the firmware's thrust. The high-level commander takes off and lands; a
stop setpoint stops the motors. The firmware's own setpoint timeout (it levels, then stops the
motors when setpoints stop arriving) stays in force.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from types import SimpleNamespace
from typing import Any, NamedTuple

import numpy as np

from cnmhe.dynamics import RotorGeometry, VehicleParams, crazyflie21
from cnmhe.hardware._attitude import AttitudeSetpoint, as_rpyt
from cnmhe.hardware._link import StatePacket
from cnmhe.hardware._mocap import MocapSource, MocapSpec
from cnmhe.io import ThrustMap
from cnmhe.sim import Uplink

# Bytes of each log variable type (cflib's type names; crazyflie-firmware log.h).
TYPE_BYTES = {"uint8_t": 1, "int8_t": 1, "uint16_t": 2, "int16_t": 2, "uint32_t": 4,
              "int32_t": 4, "float": 4, "FP16": 2}
LOG_PAYLOAD_BYTES = 26  # a log packet's data after its block id and timestamp
LOG_PERIOD_MS = 10  # 100 Hz


class LogBlock(NamedTuple):
    """name, period (ms) and (variable, fetch type) of one log block."""

    name: str
    period_ms: int
    variables: tuple[tuple[str, str], ...]

    @property
    def n_bytes(self) -> int:
        return sum(TYPE_BYTES[t] for _, t in self.variables)


POS = ("stateEstimate.x", "stateEstimate.y", "stateEstimate.z")
VEL = ("stateEstimate.vx", "stateEstimate.vy", "stateEstimate.vz")
QUAT = ("stateEstimate.qw", "stateEstimate.qx", "stateEstimate.qy", "stateEstimate.qz")
GYRO = ("gyro.x", "gyro.y", "gyro.z")  # deg/s
MOTORS = ("motor.m1", "motor.m2", "motor.m3", "motor.m4")  # PWM 0..65535
VBAT = "pm.vbat"  # V

LOG_BLOCKS = (
    LogBlock("cnmhe_posvel", LOG_PERIOD_MS, tuple((v, "float") for v in POS + VEL)),
    LogBlock("cnmhe_att", LOG_PERIOD_MS,
             tuple((v, "float") for v in QUAT) + tuple((v, "FP16") for v in GYRO)),
    LogBlock("cnmhe_motors", LOG_PERIOD_MS,
             tuple((v, "uint16_t") for v in MOTORS) + ((VBAT, "float"),)),
)
DECKS = ("deck.bcFlow2", "deck.bcLighthouse4")  # position sources the on-board EKF can fuse


def _check_blocks(blocks=LOG_BLOCKS) -> None:
    for b in blocks:
        if b.n_bytes > LOG_PAYLOAD_BYTES:
            raise ValueError(f"log block {b.name!r} holds {b.n_bytes} bytes, more than a log "
                             f"packet's {LOG_PAYLOAD_BYTES}")


_check_blocks()


def _import_cflib() -> SimpleNamespace:
    """cflib's parts this adapter uses (the only import of cflib in the project)."""
    try:
        # here, not at the top: cflib is the optional extra (not installed for the type check)
        import cflib.crtp  # pyright: ignore[reportMissingImports]
        from cflib.crazyflie import Crazyflie  # pyright: ignore[reportMissingImports]
        from cflib.crazyflie.log import LogConfig  # pyright: ignore[reportMissingImports]
        from cflib.crazyflie.syncCrazyflie import (  # pyright: ignore[reportMissingImports]
            SyncCrazyflie,
        )
    except ImportError as exc:
        raise ImportError("a radio:// or usb:// URI needs cflib (GPL-2.0, the optional extra): "
                          "pip install 'contextual-neuromhe[hardware]'; or fly the simulated "
                          "Crazyflie with --uri sim://") from exc
    return SimpleNamespace(crtp=cflib.crtp, Crazyflie=Crazyflie, LogConfig=LogConfig,
                           SyncCrazyflie=SyncCrazyflie)


def yaw_quaternion_xyzw(yaw: float) -> list[float]:
    """The setpoint's attitude: yaw only, as cflib wants it, [qx, qy, qz, qw]."""
    return [0.0, 0.0, float(np.sin(yaw / 2)), float(np.cos(yaw / 2))]


class CflibLink:
    """A Crazyflie behind cflib (`VehicleLink`).

    Args:
        uri: a cflib URI (radio://0/80/2M/E7E7E7E7E7, usb://0, ...).
        params: the vehicle (mass for a = a_ref - F/m, the rotor geometry for f and M_b).
        frame_dt: the loop's frame, s (50 Hz).
        thrust_map: PWM -> thrust per motor (default Förster's Crazyflie fit).
        cflib: the cflib parts to use (tests pass a fake; default: import cflib).
        clock, sleep: the wall clock and its sleep (tests pass fakes).
        toc_cache: a folder where cflib keeps the firmware's tables of contents between
            connections (None: read them at every connection, a few seconds).
        mocap: a motion-capture source of position (None: the decks'); its options
            `mocap_rate_hz` (most poses sent a second) and `mocap_lost_s` (the body unseen this
            long counts as lost).
        motioncapture: the motioncapture package to use (tests pass a fake; default: import).
        mocap_threaded: stream the poses on a thread (tests step the source themselves).
    """

    def __init__(self, uri: str, params: VehicleParams | None = None, *,
                 frame_dt: float = 0.02, thrust_map: ThrustMap | None = None,
                 cflib: Any = None, clock=time.monotonic, sleep=time.sleep,
                 toc_cache: str | None = None, mocap: MocapSpec | None = None,
                 mocap_rate_hz: float = 100.0, mocap_lost_s: float = 0.1,
                 motioncapture: Any = None, mocap_threaded: bool = True):
        self._mocap_spec, self._mocap_lib = mocap, motioncapture
        self._mocap_rate, self._mocap_lost = float(mocap_rate_hz), float(mocap_lost_s)
        self._mocap_threaded = mocap_threaded
        self.mocap: MocapSource | None = None
        self._unlocked = False  # the legacy setpoint's thrust lock
        self._toc_cache = toc_cache
        self.uri, self.frame_dt = uri, float(frame_dt)
        self.params = params or crazyflie21()
        self._alloc = np.asarray(RotorGeometry.from_params(self.params).allocation)
        self._map = thrust_map or ThrustMap.crazyflie_forster()
        self._cflib = cflib
        self._clock, self._sleep = clock, sleep
        self._lock = threading.Lock()
        self._latest: dict[str, tuple[int, dict]] = {}
        self._taken_ts = -1
        self._arrivals: deque[float] = deque()
        self._deadline: float | None = None
        self._scf = None
        self._configs: list = []

    # -- connection ------------------------------------------------------------------------
    def connect(self) -> None:
        lib = self._cflib = self._cflib or _import_cflib()
        lib.crtp.init_drivers()
        self._scf = lib.SyncCrazyflie(self.uri, cf=lib.Crazyflie(rw_cache=self._toc_cache))
        try:
            self._scf.open_link()
        except Exception as exc:  # cflib raises bare Exceptions on a failed link
            raise ConnectionError(f"{self.uri}: cannot connect ({exc}); check the radio "
                                  "address, that the Crazyflie is on, and the Crazyradio "
                                  "permissions") from exc
        cf = self._scf.cf
        missing = self.missing_variables()
        if missing:
            self.close()
            raise ConnectionError(f"{self.uri}: the firmware logs no {', '.join(missing)}; "
                                  "update it to a recent release (docs/hardware.md)")
        cf.param.set_value("commander.enHighLevel", "1")
        for block in LOG_BLOCKS:
            conf = lib.LogConfig(name=block.name, period_in_ms=block.period_ms)
            for name, fetch in block.variables:
                conf.add_variable(name, fetch)
            cf.log.add_config(conf)
            conf.data_received_cb.add_callback(self._on_log)
            conf.start()
            self._configs.append(conf)
        if self._mocap_spec is not None:
            self.mocap = MocapSource(self._mocap_spec, cf.extpos.send_extpose,
                                     max_rate_hz=self._mocap_rate, lost_after_s=self._mocap_lost,
                                     motioncapture=self._mocap_lib, clock=self._clock)
            try:
                self.mocap.open(threaded=self._mocap_threaded)
            except (ImportError, ConnectionError):
                self.close()
                raise

    def close(self) -> None:
        if self.mocap is not None:
            self.mocap.close()
            self.mocap = None
        for conf in self._configs:
            conf.stop()
        self._configs = []
        if self._scf is not None:
            self._scf.close_link()
            self._scf = None

    def missing_variables(self) -> list[str]:
        """The log variables this adapter needs that the firmware's table of contents lacks."""
        toc = self._cf().log.toc.toc  # {group: {name: element}}
        need = [n for b in LOG_BLOCKS for n, _ in b.variables]
        return [n for n in need if n.split(".", 1)[1] not in toc.get(n.split(".", 1)[0], {})]

    def check(self) -> list[tuple[str, bool, str]]:
        """(item, ok, detail) for `cnmhe hw check`: log variables, decks, estimator, battery."""
        cf = self._cf()
        out = []
        missing = self.missing_variables()
        out.append(("log variables", not missing, "all present" if not missing
                    else "missing: " + ", ".join(missing)))
        decks = [d for d in DECKS if str(cf.param.get_value(d)) == "1"]
        mc = self.mocap
        out.append(("positioning deck", bool(decks) or mc is not None, ", ".join(decks) if decks
                    else "none (motion capture instead)" if mc is not None else
                    "none of " + ", ".join(DECKS) + " (or motion capture: --mocap)"))
        if mc is not None:
            s = mc.spec
            seen = mc.tracking()
            out.append(("motion capture", seen, f"{s.system} at {s.host}: body {s.body!r} "
                        + ("tracked" if seen else "not seen (" + (mc.error or "bodies seen: "
                           + (", ".join(mc.bodies_seen) or "none")) + ")")))
        est = str(cf.param.get_value("stabilizer.estimator"))
        out.append(("estimator", est == "2", f"stabilizer.estimator = {est} (2: Kalman)"))
        vbat = self.battery_v()
        out.append(("battery", bool(np.isfinite(vbat)), f"{vbat:.2f} V"))
        return out

    # -- state -----------------------------------------------------------------------------
    def _on_log(self, timestamp, data, logconf) -> None:
        # runs on cflib's thread: store, nothing more
        with self._lock:
            self._latest[logconf.name] = (int(timestamp), dict(data))
            self._arrivals.append(self._clock())

    def latest_state(self) -> StatePacket | None:
        with self._lock:
            if any(b.name not in self._latest for b in LOG_BLOCKS):
                return None
            ts, pv = self._latest[LOG_BLOCKS[0].name]
            if ts == self._taken_ts:
                return None
            self._taken_ts = ts
            att = self._latest[LOG_BLOCKS[1].name][1]
            mot = self._latest[LOG_BLOCKS[2].name][1]
        if self.mocap is not None and not self.mocap.tracking():
            return None  # the estimator dead-reckons without its position: a lost state
        pwm = np.array([mot[n] for n in MOTORS], float)
        wrench = self._alloc @ self._map(pwm)  # [f, Mx, My, Mz]
        q = np.array([att[n] for n in QUAT], float)
        return StatePacket(ts * 1e-3, np.array([pv[n] for n in POS], float),
                           np.array([pv[n] for n in VEL], float), q / np.linalg.norm(q),
                           np.radians([att[n] for n in GYRO]), float(wrench[0]), wrench[1:])

    def battery_v(self) -> float:
        with self._lock:
            got = self._latest.get(LOG_BLOCKS[2].name)
        return float(got[1][VBAT]) if got else float("nan")

    def link_quality(self) -> float:
        now = self._clock()
        with self._lock:
            while self._arrivals and self._arrivals[0] < now - 1.0:
                self._arrivals.popleft()
            n = len(self._arrivals)
        expected = sum(1000.0 / b.period_ms for b in LOG_BLOCKS)
        return float(min(1.0, n / expected))

    # -- commands --------------------------------------------------------------------------
    def send_setpoint(self, up: Uplink) -> None:
        sp = up.sp
        m = float(self.params.mass)
        acc = np.asarray(sp.a, float) - np.asarray(up.F_dist_w, float) / m  # a_ref - F_hat/m
        self._cf().commander.send_full_state_setpoint(
            np.asarray(sp.p, float).tolist(), np.asarray(sp.v, float).tolist(), acc.tolist(),
            yaw_quaternion_xyzw(float(sp.yaw)), 0.0, 0.0, float(np.degrees(sp.yaw_rate)))

    def send_attitude(self, att: AttitudeSetpoint) -> None:
        commander = self._cf().commander
        if not self._unlocked:  # the firmware ignores thrust until one zero-thrust setpoint
            commander.send_setpoint(0.0, 0.0, 0.0, 0)
            self._unlocked = True
        commander.send_setpoint(*as_rpyt(att, self._map))

    def take_off(self, height_m: float, duration_s: float) -> None:
        cf = self._cf()
        cf.commander.send_notify_setpoint_stop()  # hand over to the high-level commander
        self._unlocked = False  # the hand-over locks the legacy setpoint's thrust again
        cf.high_level_commander.takeoff(float(height_m), float(duration_s))

    def land(self, floor_z: float, duration_s: float) -> None:
        cf = self._cf()
        cf.commander.send_notify_setpoint_stop()
        self._unlocked = False
        cf.high_level_commander.land(float(floor_z), float(duration_s))

    def stop(self) -> None:
        self._unlocked = False
        self._cf().commander.send_stop_setpoint()

    def wait_frame(self) -> None:
        now = self._clock()
        last = self._deadline
        # the first frame, or more than a frame late: the frame clock starts again from now
        start = now if last is None or now - last > self.frame_dt else last
        self._deadline = deadline = start + self.frame_dt
        delay = deadline - self._clock()
        if delay > 0:
            self._sleep(delay)

    def _cf(self):
        if self._scf is None:
            raise ConnectionError(f"{self.uri}: not connected; call connect() first")
        return self._scf.cf
