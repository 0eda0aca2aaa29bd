"""Position from a motion-capture system, fed to the Crazyflie's own estimator.

The `motioncapture` package (libmotioncapture's Python binding: Vicon, OptiTrack, Qualisys,
NOKOV, VRPN, ...) is part of the optional ``[hardware]`` extra and imported here only, inside
`_import_motioncapture`, when the cflib adapter is given a motion-capture source. Its surface
used here: `motioncapture.connect(type, {"hostname": host})`, the connection's
`waitForNextFrame()` (blocks until the next frame, releasing the GIL) and `rigidBodies` (name ->
body with `position` (3,) m and `rotation`, a quaternion with `x, y, z, w`).

A `MocapSource` thread waits for each frame and sends the named body's pose to the vehicle
(cflib's `cf.extpos.send_extpose(x, y, z, qx, qy, qz, qw)`), at most `max_rate_hz` (the radio
also carries the log blocks and the setpoints). A frame without the body (occluded, out of the
volume) or with a non-finite pose sends nothing; once the body has been unseen for
`lost_after_s`, `tracking()` is False and the adapter withholds its state packets, so the loop
treats a lost body as a lost state (hold, then land). The mocap's world frame must be the
flight space's (z up, metres) and the body's frame the Crazyflie's (x forward, z up).
"""

from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

# The systems libmotioncapture's connect() knows (its factory's type names).
MOCAP_SYSTEMS = ("vicon", "optitrack", "optitrack_closed_source", "qualisys", "nokov", "vrpn",
                 "motionanalysis", "fzmotion")
DEFAULT_BODY = "cf"


@dataclass(frozen=True)
class MocapSpec:
    """Which motion-capture system, where, and which rigid body is the vehicle.

    Attributes:
        system: one of MOCAP_SYSTEMS. host: its host name or address (with ":PORT" where the
            system takes one). body: the rigid body's name in the system.
    """

    system: str
    host: str
    body: str = DEFAULT_BODY

    def __post_init__(self):
        if self.system not in MOCAP_SYSTEMS:
            raise ValueError(f"--mocap {self.system!r}: the system is one of "
                             f"{', '.join(MOCAP_SYSTEMS)}")
        if not self.host or not self.body:
            raise ValueError(f"--mocap {self.as_option()!r}: give TYPE:HOST[:BODY], e.g. "
                             "vicon:192.168.1.10:cf1")

    @classmethod
    def parse(cls, text: str) -> MocapSpec:
        """From the option's TYPE:HOST[:BODY] (TYPE:HOST:PORT:BODY with a port; the body is
        then required, since a lone number after the host reads as a port)."""
        system, sep, rest = text.partition(":")
        if not sep or not rest:
            raise ValueError(f"--mocap {text!r}: give TYPE:HOST[:BODY], e.g. "
                             f"vicon:192.168.1.10:cf1 (TYPE one of {', '.join(MOCAP_SYSTEMS)})")
        host, body = rest.rsplit(":", 1) if ":" in rest else (rest, DEFAULT_BODY)
        if body.isdigit():
            raise ValueError(f"--mocap {text!r}: {body!r} reads as a port; name the rigid "
                             f"body after it: TYPE:HOST:{body}:BODY")
        return cls(system.lower(), host, body)

    def as_option(self) -> str:
        return f"{self.system}:{self.host}:{self.body}"


def _import_motioncapture():
    try:
        # here, not at the top: motioncapture is the optional extra (absent for the type check)
        import motioncapture  # pyright: ignore[reportMissingImports]
    except ImportError as exc:
        raise ImportError("--mocap needs the motioncapture package (the optional extra): "
                          "pip install 'contextual-neuromhe[hardware]'") from exc
    return motioncapture


class MocapSource:
    """Streams a rigid body's pose from a motion-capture system to the vehicle.

    Args:
        spec: the system, host and body.
        send_pose: called with (x, y, z, qx, qy, qz, qw) (cflib's `extpos.send_extpose`).
        max_rate_hz: at most this many poses a second are sent (default 100 Hz).
        lost_after_s: the body unseen this long: `tracking()` is False.
        motioncapture: the package to connect with (tests pass a fake; default: import it).
        clock: the wall clock (tests pass a fake).
    """

    def __init__(self, spec: MocapSpec, send_pose, *, max_rate_hz: float = 100.0,
                 lost_after_s: float = 0.1, motioncapture: Any = None, clock=time.monotonic):
        for name, v in (("max_rate_hz", max_rate_hz), ("lost_after_s", lost_after_s)):
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"MocapSource.{name} = {v!r}; give a number > 0")
        self.spec, self._send = spec, send_pose
        self.min_period_s = 1.0 / max_rate_hz
        self.lost_after_s = float(lost_after_s)
        self._lib, self._clock = motioncapture, clock
        self._mc = None
        self._lock = threading.Lock()
        self._last_seen: float | None = None
        self._last_sent: float | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.frames = self.sent = 0
        self.bodies_seen: tuple[str, ...] = ()
        self.error: str | None = None

    def open(self, threaded: bool = True) -> None:
        """Connect to the system (ConnectionError when it cannot) and, `threaded`, start the
        thread that streams the poses (else call `step()` once per frame yourself)."""
        lib = self._lib = self._lib or _import_motioncapture()
        s = self.spec
        try:
            self._mc = lib.connect(s.system, {"hostname": s.host})
        except Exception as exc:  # the binding raises RuntimeError for any failure
            raise ConnectionError(f"--mocap {s.as_option()}: cannot connect to the {s.system} "
                                  f"system at {s.host} ({exc})") from exc
        if threaded:
            self._thread = threading.Thread(target=self._run, name="cnmhe-mocap", daemon=True)
            self._thread.start()

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)  # a frame at most: waitForNextFrame returns
            self._thread = None

    def step(self) -> bool:
        """Wait for the next frame and send the body's pose if due; True when it was seen."""
        if self._mc is None:
            raise ConnectionError(f"--mocap {self.spec.as_option()}: not connected")
        self._mc.waitForNextFrame()
        bodies = self._mc.rigidBodies
        now = self._clock()
        body = bodies.get(self.spec.body)
        pose = None
        if body is not None:
            q = body.rotation
            pose = [float(v) for v in (*np.asarray(body.position, float)[:3], q.x, q.y, q.z,
                                       q.w)]
            if not all(math.isfinite(v) for v in pose):
                pose = None
        with self._lock:
            self.frames += 1
            self.bodies_seen = tuple(bodies)
            if pose is None:
                return False
            self._last_seen = now
            due = self._last_sent is None or now - self._last_sent >= self.min_period_s - 1e-9
            if due:
                self._last_sent = now
                self.sent += 1
        if due:
            self._send(*pose)
        return True

    def tracking(self) -> bool:
        """The body was seen within `lost_after_s` (and the stream has not failed)."""
        with self._lock:
            seen = self._last_seen
        return (self.error is None and seen is not None
                and self._clock() - seen <= self.lost_after_s)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.step()
            except Exception as exc:  # a dropped network: the body counts as lost
                self.error = f"{type(exc).__name__}: {exc}"
                return
