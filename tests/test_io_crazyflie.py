"""Crazyflie CSV import: degrees, milliseconds, g, PWM motors and the inverted logged pitch."""

import numpy as np
import pandas as pd
import pytest

from cnmhe.dynamics import GRAVITY, RotorGeometry, crazyflie21
from cnmhe.io import (
    LogValidationError,
    ThrustMap,
    euler_zyx_to_quat,
    import_crazyflie,
    quat_to_euler_zyx,
)
from test_io_synthetic import synthetic_columns

N = 150
T_S = np.arange(N) / 100.0  # 100 Hz, the usual cflib log period of 10 ms
FORSTER = ThrustMap.crazyflie_forster()


def pwm_for(thrust):
    """Invert F = a c^2 + b c + c0 for the command c."""
    a, b, c0 = FORSTER.a, FORSTER.b, FORSTER.c0
    return (-b + np.sqrt(b * b - 4 * a * (c0 - thrust))) / (2 * a)


@pytest.fixture(scope="module")
def source():
    c = synthetic_columns(T_S)
    geom = RotorGeometry.from_params(crazyflie21())
    per_motor = np.asarray(geom.allocation_inv) @ np.concatenate(
        [c["thrust"][:, None], c["M_b"]], -1).T
    c["pwm"] = np.round(pwm_for(per_motor.T))  # the firmware logs integers
    c["cmd_thrust"] = np.round(pwm_for(c["thrust"] / 4))
    return c


def crazyflie_frame(c):
    roll, pitch, yaw = quat_to_euler_zyx(c["q_wb"])
    d = {"timestamp": np.round(1000 + 1000 * T_S).astype(np.int64)}
    for k, ax in enumerate("xyz"):
        d[f"stateEstimate.{ax}"] = c["p_w"][:, k]
        d[f"stateEstimate.v{ax}"] = c["v_w"][:, k]
    for k, ax in enumerate("wxyz"):
        d[f"stateEstimate.q{ax}"] = c["q_wb"][:, k]
    d["stabilizer.roll"] = np.rad2deg(roll)
    d["stabilizer.pitch"] = -np.rad2deg(pitch)  # the legacy CF2 convention: pitch inverted
    d["stabilizer.yaw"] = np.rad2deg(yaw)
    for k, ax in enumerate("xyz"):
        d[f"gyro.{ax}"] = np.rad2deg(c["omega_b"][:, k])
        d[f"acc.{ax}"] = c["acc_b"][:, k] / GRAVITY
    for k in range(4):
        d[f"motor.m{k + 1}"] = c["pwm"][:, k].astype(np.int64)
    d["controller.cmd_thrust"] = c["cmd_thrust"]
    return pd.DataFrame(d)


@pytest.fixture(scope="module")
def csv_path(source, tmp_path_factory):
    path = tmp_path_factory.mktemp("cf") / "cf_log.csv"
    crazyflie_frame(source).to_csv(path, index=False)
    return path


def same_rotation(q, q_ref, atol):
    np.testing.assert_allclose(np.abs(np.sum(q * q_ref, -1)), 1.0, atol=atol)


@pytest.mark.parametrize("attitude", ["quaternion", "euler"])
def test_import_matches_source(source, csv_path, attitude):
    log = import_crazyflie(csv_path, context="no_wind", attitude=attitude)
    np.testing.assert_allclose(log.t, 1.0 + T_S, atol=1e-12)
    np.testing.assert_array_equal(log.p_w, source["p_w"])
    np.testing.assert_array_equal(log.v_w, source["v_w"])
    same_rotation(log.q_wb, source["q_wb"], 1e-13)
    np.testing.assert_allclose(log.omega_b, source["omega_b"], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(log.acc_b, source["acc_b"], rtol=1e-13)
    np.testing.assert_array_equal(log.motors, source["pwm"])
    np.testing.assert_allclose(log.collective_thrust(), FORSTER(source["pwm"]).sum(-1),
                               rtol=1e-14)
    # Rounding to integer PWM costs at most 4 x 0.5 x dF/dc (2.4e-6 N per unit), 4.9e-6 N.
    np.testing.assert_allclose(log.collective_thrust(), source["thrust"], atol=5e-6)
    np.testing.assert_allclose(log.reference_force(), source["F_res_w"], atol=5e-6)
    assert log.meta.mass == crazyflie21().mass and log.meta.thrust_map == FORSTER
    assert log.meta.context == "no_wind" and log.meta.notes["pitch_inverted"] is True


def test_pitch_sign_convention(source, csv_path):
    # Reading the logged pitch as a true pitch tilts the vehicle the wrong way.
    wrong = import_crazyflie(csv_path, attitude="euler", pitch_inverted=False)
    roll, pitch, yaw = quat_to_euler_zyx(source["q_wb"])
    expected = euler_zyx_to_quat(roll, -pitch, yaw)
    same_rotation(wrong.q_wb, expected, 1e-13)
    assert np.max(np.abs(pitch)) > 0.01  # the flight does pitch, so the test can fail


def test_cmd_thrust_and_units(source, csv_path, tmp_path):
    log = import_crazyflie(csv_path, thrust_source="cmd_thrust")
    assert log.motors is None
    np.testing.assert_allclose(log.thrust, 4 * FORSTER(source["cmd_thrust"]), rtol=1e-14)
    np.testing.assert_allclose(log.thrust, source["thrust"], atol=6e-6)  # 4 x half a unit
    # Seconds and rad/s, m/s^2 declared explicitly.
    f = crazyflie_frame(source)
    f["timestamp"] = f["timestamp"] / 1000.0
    for ax in "xyz":
        f[f"gyro.{ax}"] = np.deg2rad(f[f"gyro.{ax}"])
        f[f"acc.{ax}"] = f[f"acc.{ax}"] * GRAVITY
    f.to_csv(tmp_path / "si.csv", index=False)
    si = import_crazyflie(tmp_path / "si.csv", time_unit="s", gyro_unit="rad/s",
                          acc_unit="m/s^2")
    np.testing.assert_allclose(si.omega_b, source["omega_b"], rtol=1e-13, atol=1e-15)
    np.testing.assert_allclose(si.acc_b, source["acc_b"], rtol=1e-13)
    # The logged deg/s read as rad/s: rates 57 x too large are caught (|omega_x| reaches
    # 0.97 rad/s = 56 deg/s in this flight).
    with pytest.raises(LogValidationError, match=r"cf_log\.csv: column 'omega_x', row \d+.*"
                                                 r"deg/s"):
        import_crazyflie(csv_path, gyro_unit="rad/s")


def test_log_blocks_in_separate_files_are_merged(source, tmp_path):
    f = crazyflie_frame(source)
    pose = ["timestamp"] + [c for c in f if c.startswith("stateEstimate")]
    rest = ["timestamp"] + [c for c in f if c.split(".")[0] in ("gyro", "acc", "motor")]
    f[pose].to_csv(tmp_path / "pose.csv", index=False)
    f[rest].iloc[20:].to_csv(tmp_path / "imu.csv", index=False)  # this block started later
    log = import_crazyflie([tmp_path / "pose.csv", tmp_path / "imu.csv"])
    assert len(log) == N - 20 and log.meta.notes["rows_dropped"] == 20
    np.testing.assert_array_equal(log.p_w, source["p_w"][20:])
    np.testing.assert_allclose(log.omega_b, source["omega_b"][20:], rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(log.motors, source["pwm"][20:])


def test_missing_variables_are_named(source, tmp_path):
    f = crazyflie_frame(source).drop(columns=["gyro.z", "motor.m3"])
    f.to_csv(tmp_path / "short.csv", index=False)
    with pytest.raises(LogValidationError) as err:
        import_crazyflie(tmp_path / "short.csv")
    assert {i.column for i in err.value.errors} == {"gyro.z", "motor.m3"}
    assert "short.csv: column 'gyro.z': missing" in str(err.value)
    with pytest.raises(ValueError, match=r"gyro_unit = 'rpm'; allowed: \('deg/s', 'rad/s'\)"):
        import_crazyflie(tmp_path / "short.csv", gyro_unit="rpm")
