"""PX4 ULog import: a ULog binary written here by hand, read back through pyulog.

The writer follows the documented ULog format: a 16-byte file header (magic, version, start
time), then messages of (uint16 size, uint8 type, payload): 'B' flag bits first, 'F' formats,
'I' info and 'P' parameters in the definitions section, then 'A' (add logged message, binding a
msg_id to a topic) and 'D' (data: msg_id + the packed fields) in the data section. Little endian.
"""

import struct

import numpy as np
import pytest

from cnmhe.dynamics import GRAVITY
from cnmhe.io import (
    LogValidationError,
    ThrustMap,
    euler_zyx_to_quat,
    frd_to_flu,
    import_ulog,
    ned_to_enu,
    quat_ned_frd_to_enu_flu,
)
from cnmhe.io._frames import rot_to_quat
from test_io_synthetic import meta, synthetic_columns

N = 120
T_S = np.arange(N) / 100.0
T0_US = 2_000_000
HOVER = 0.42
MOTOR_MAP = ThrustMap(a=0.1, b=0.05, c0=0.0, command_max=1.0)  # per motor, N of normalised c

# PX4 frames written out by hand (not through the importer's constants).
A_ENU_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
B_FRD_FLU = np.diag([1.0, -1.0, -1.0])
FORMATS = {
    "vehicle_local_position": "uint64_t timestamp;float x;float y;float z;float vx;float vy;"
                              "float vz;uint8_t[4] _padding0;",
    "vehicle_attitude": "uint64_t timestamp;float[4] q;",
    "vehicle_angular_velocity": "uint64_t timestamp;float[3] xyz;",
    "vehicle_thrust_setpoint": "uint64_t timestamp;float[3] xyz;",
    "hover_thrust_estimate": "uint64_t timestamp;float hover_thrust;bool valid;",
    "sensor_combined": "uint64_t timestamp;float[3] gyro_rad;float[3] accelerometer_m_s2;",
    "actuator_motors": "uint64_t timestamp;float[12] control;",
}
# A trailing _padding field is declared in the format but, as the ULog spec says, not written.
PACK = {"vehicle_local_position": "<Q6f", "vehicle_attitude": "<Q4f",
        "vehicle_angular_velocity": "<Q3f", "vehicle_thrust_setpoint": "<Q3f",
        "hover_thrust_estimate": "<Qf?", "sensor_combined": "<Q6f", "actuator_motors": "<Q12f"}


def message(kind: str, payload: bytes) -> bytes:
    return struct.pack("<HB", len(payload), ord(kind)) + payload


def write_ulog(path, streams, params=None):
    """streams: topic -> list of (timestamp_us, field values); written in time order."""
    out = bytearray(b"ULog\x01\x12\x35" + struct.pack("<BQ", 1, T0_US))
    out += message("B", bytes(16) + struct.pack("<3Q", 0, 0, 0))  # no flags, no appendix
    key = b"char[3] sys_name"
    out += message("I", bytes([len(key)]) + key + b"PX4")
    for name in streams:
        out += message("F", f"{name}:{FORMATS[name]}".encode())
    for name, value in (params or {}).items():
        k = f"float {name}".encode()
        out += message("P", bytes([len(k)]) + k + struct.pack("<f", value))
    for msg_id, name in enumerate(streams):
        out += message("A", struct.pack("<BH", 0, msg_id) + name.encode())
    rows = sorted((ts, msg_id, values) for msg_id, name in enumerate(streams)
                  for ts, values in streams[name])
    for ts, msg_id, values in rows:
        name = list(streams)[msg_id]
        out += message("D", struct.pack("<H", msg_id) + struct.pack(PACK[name], ts, *values))
    path.write_bytes(bytes(out))
    return path


@pytest.fixture(scope="module")
def source():
    c = synthetic_columns(T_S)
    c["R_ned_frd"] = A_ENU_NED.T @ c["R_wb"] @ B_FRD_FLU
    c["q_ned_frd"] = rot_to_quat(c["R_ned_frd"])
    c["motor_c"] = (-MOTOR_MAP.b + np.sqrt(MOTOR_MAP.b**2 + 4 * MOTOR_MAP.a
                                           * c["thrust"] / 4)) / (2 * MOTOR_MAP.a)
    return c


def px4_streams(c, with_hover=True):
    ts = T0_US + np.arange(N) * 10_000
    flip = np.array([1.0, -1.0, -1.0])  # FLU <-> FRD for body vectors
    swap = lambda v: np.stack([v[:, 1], v[:, 0], -v[:, 2]], -1)  # ENU <-> NED
    p, v = swap(c["p_w"]), swap(c["v_w"])
    s = {
        "vehicle_local_position": [(t, (*p[k], *v[k])) for k, t in enumerate(ts)],
        "vehicle_attitude": [(t, tuple(c["q_ned_frd"][k])) for k, t in enumerate(ts)],
        # Twice the rate of the base topic: the importer must pick the matching samples.
        "vehicle_angular_velocity": [(t, tuple(c["omega_b"][k] * flip)) for k, t in enumerate(ts)]
        + [(t + 5000, tuple(c["omega_b"][k] * flip)) for k, t in enumerate(ts[:-1])],
        "vehicle_thrust_setpoint": [(t, (0.0, 0.0, -HOVER * c["thrust"][k] / (0.029 * GRAVITY)))
                                    for k, t in enumerate(ts)],
        "sensor_combined": [(t, (0.0, 0.0, 0.0, *(c["acc_b"][k] * flip)))
                            for k, t in enumerate(ts)],
        "actuator_motors": [(t, (*[c["motor_c"][k]] * 4, *[np.nan] * 8))
                            for k, t in enumerate(ts)],
    }
    if with_hover:
        s["hover_thrust_estimate"] = [(ts[0], (0.1, False)), (ts[5], (HOVER, True)),
                                      (ts[50], (HOVER, True))]
    return s


@pytest.fixture(scope="module")
def ulog_path(source, tmp_path_factory):
    return write_ulog(tmp_path_factory.mktemp("ulog") / "flight.ulg", px4_streams(source))


def f32(x):
    return np.asarray(x, np.float32).astype(float)


def test_import_matches_the_enu_flu_source(source, ulog_path):
    log = import_ulog(ulog_path, meta(), thrust="thrust_setpoint")
    np.testing.assert_allclose(log.t, T0_US * 1e-6 + T_S, atol=1e-9)
    # ULog stores float32: the conversion must be exact up to that rounding.
    np.testing.assert_allclose(log.p_w, source["p_w"], rtol=1e-7, atol=1e-7)
    np.testing.assert_allclose(log.v_w, source["v_w"], rtol=1e-7, atol=1e-7)
    dots = np.abs(np.sum(log.q_wb * source["q_wb"], -1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-12)
    np.testing.assert_allclose(log.omega_b, source["omega_b"], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(log.acc_b, source["acc_b"], rtol=1e-6)
    # Hover from the valid hover_thrust_estimate samples only (the invalid 0.1 is ignored).
    assert log.meta.notes["hover_thrust"] == pytest.approx(HOVER, rel=1e-7)
    np.testing.assert_allclose(log.thrust, source["thrust"], rtol=1e-6)
    np.testing.assert_allclose(log.reference_force(), source["F_res_w"], atol=2e-6)


def test_actuator_motors_with_a_thrust_map(source, ulog_path):
    log = import_ulog(ulog_path, meta(), thrust_map=MOTOR_MAP)  # auto picks actuator_motors
    assert log.meta.notes["thrust"] == "actuator_motors" and log.thrust is None
    np.testing.assert_allclose(log.motors, np.repeat(f32(source["motor_c"])[:, None], 4, 1))
    np.testing.assert_allclose(log.collective_thrust(), source["thrust"], rtol=1e-6)


def test_hover_from_parameter_and_missing_topics(source, tmp_path):
    streams = px4_streams(source, with_hover=False)
    path = write_ulog(tmp_path / "p.ulg", streams, params={"MPC_THR_HOVER": HOVER})
    log = import_ulog(path, meta(), thrust="thrust_setpoint")
    np.testing.assert_allclose(log.thrust, source["thrust"], rtol=1e-6)
    del streams["vehicle_attitude"], streams["actuator_motors"]
    path = write_ulog(tmp_path / "q.ulg", streams)
    with pytest.raises(LogValidationError) as err:
        import_ulog(path, meta(), thrust="actuator_motors")
    text = str(err.value)
    assert "q.ulg: topic 'vehicle_attitude' is not in the log" in text
    assert "topic 'actuator_motors'" in text and "needs a thrust map" in text
    with pytest.raises(LogValidationError, match="hover_thrust="):
        import_ulog(path, meta(), thrust="thrust_setpoint")


def test_frame_conversion_hand_cases():
    deg = np.pi / 180
    # Facing north, level: body x is ENU y, so a +90 degree yaw in ENU.
    np.testing.assert_allclose(quat_ned_frd_to_enu_flu(np.array([1.0, 0, 0, 0])),
                               [np.cos(45 * deg), 0, 0, np.sin(45 * deg)], atol=1e-15)
    # Facing east (NED yaw +90): body x is ENU x, the identity.
    q_east = np.array([np.cos(45 * deg), 0, 0, np.sin(45 * deg)])
    np.testing.assert_allclose(quat_ned_frd_to_enu_flu(q_east), [1, 0, 0, 0], atol=1e-15)
    # Right wing down (FRD roll +30) is left wing up (FLU roll +30); nose up (FRD pitch +10)
    # is FLU pitch -10, since +pitch about the left axis lowers the nose.
    roll = np.array([np.cos(15 * deg), np.sin(15 * deg), 0, 0])
    pitch = np.array([np.cos(5 * deg), 0, np.sin(5 * deg), 0])
    np.testing.assert_allclose(quat_ned_frd_to_enu_flu(roll),
                               euler_zyx_to_quat(30 * deg, 0, 90 * deg), atol=1e-15)
    np.testing.assert_allclose(quat_ned_frd_to_enu_flu(pitch),
                               euler_zyx_to_quat(0, -10 * deg, 90 * deg), atol=1e-15)
    np.testing.assert_array_equal(ned_to_enu(np.array([1.0, 2.0, 3.0])), [2.0, 1.0, -3.0])
    np.testing.assert_array_equal(frd_to_flu(np.array([1.0, 2.0, 3.0])), [1.0, -2.0, -3.0])
    # An accelerometer at rest reads -g on FRD z, +g on FLU z.
    np.testing.assert_array_equal(frd_to_flu(np.array([0, 0, -GRAVITY])), [0, 0, GRAVITY])
