"""The column-mapping importer on renamed, rescaled, reordered and re-framed CSVs."""

import numpy as np
import pandas as pd
import pytest
from pydantic import ValidationError

from cnmhe.io import CsvMapping, LogValidationError, import_csv, quat_to_euler_zyx
from cnmhe.io._frames import rot_to_quat
from test_io_synthetic import meta, synthetic_columns

T_S = np.arange(100) / 50.0
A = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # ENU <-> NED
B = np.diag([1.0, -1.0, -1.0])  # FLU <-> FRD


@pytest.fixture(scope="module")
def source():
    return synthetic_columns(T_S)


def same_rotation(q, q_ref):
    np.testing.assert_allclose(np.abs(np.sum(q * q_ref, -1)), 1.0, atol=1e-13)


def test_ned_frd_mm_microseconds_xyzw(source, tmp_path):
    swap = lambda v: v @ A.T  # noqa: E731  (A is symmetric and its own inverse)
    q = rot_to_quat(A.T @ source["R_wb"] @ B)  # FRD body -> NED world
    f = pd.DataFrame({
        "time_us": np.round(T_S * 1e6).astype(np.int64),
        **{f"pos_{a}_mm": 1000 * swap(source["p_w"])[:, k] for k, a in enumerate("ned")},
        **{f"vel_{a}": swap(source["v_w"])[:, k] for k, a in enumerate("ned")},
        # Scalar last, as ROS and SciPy store quaternions.
        **{f"q{a}": q[:, k] for k, a in zip([1, 2, 3, 0], "xyzw", strict=True)},
        **{f"gyro_{a}_dps": np.rad2deg(source["omega_b"] @ B)[:, k] for k, a in enumerate("xyz")},
        **{f"fres_{a}": swap(source["F_res_w"])[:, k] for k, a in enumerate("ned")},
        "collective_N": source["thrust"],
        "label": "left_crosswind_low",
    })
    f.to_csv(tmp_path / "other.csv", index=False)
    mapping = {
        "columns": {
            "t": {"column": "time_us", "scale": 1e-6},
            **{f"p_{a}": {"column": f"pos_{b}_mm", "scale": 1e-3}
               for a, b in zip("xyz", "ned", strict=True)},
            **{f"v_{a}": f"vel_{b}" for a, b in zip("xyz", "ned", strict=True)},
            **{f"omega_{a}": f"gyro_{a}_dps" for a in "xyz"},
            **{f"F_res_{a}": f"fres_{b}" for a, b in zip("xyz", "ned", strict=True)},
            "thrust": "collective_N", "context": "label",
        },
        "quaternion": ["qx", "qy", "qz", "qw"], "quat_order": "xyzw", "frame": "ned_frd",
        "rate_unit": "deg/s",
    }
    log = import_csv(tmp_path / "other.csv", mapping, meta())
    np.testing.assert_allclose(log.t, T_S, atol=1e-12)
    np.testing.assert_allclose(log.p_w, source["p_w"], rtol=1e-14, atol=1e-15)
    np.testing.assert_array_equal(log.v_w, source["v_w"])
    same_rotation(log.q_wb, source["q_wb"])
    np.testing.assert_allclose(log.omega_b, source["omega_b"], rtol=1e-13, atol=1e-15)
    np.testing.assert_array_equal(log.F_res_w, source["F_res_w"])
    assert list(log.context[:2]) == ["left_crosswind_low"] * 2
    assert log.meta.notes["mapping"]["frame"] == "ned_frd"
    # Same file, wrong declared order: the wrong rotation, and no silent guess fixes it.
    wrong = import_csv(tmp_path / "other.csv", {**mapping, "quat_order": "wxyz"}, meta())
    assert np.min(np.abs(np.sum(wrong.q_wb * source["q_wb"], -1))) < 0.9


def test_euler_degrees_and_rotation_matrix(source, tmp_path):
    roll, pitch, yaw = quat_to_euler_zyx(source["q_wb"])
    R = source["R_wb"].reshape(-1, 9)
    base = {"T": T_S, **{f"P{k}": source["p_w"][:, k] for k in range(3)},
            **{f"V{k}": source["v_w"][:, k] for k in range(3)},
            **{f"W{k}": source["omega_b"][:, k] for k in range(3)}, "F": source["thrust"]}
    f = pd.DataFrame({**base, "ROLL": np.rad2deg(roll), "PITCH": np.rad2deg(pitch),
                      "YAW": np.rad2deg(yaw), **{f"R{k}": R[:, k] for k in range(9)}})
    f.to_csv(tmp_path / "e.csv", index=False)
    cols = {"t": "T", **{f"p_{a}": f"P{k}" for k, a in enumerate("xyz")},
            **{f"v_{a}": f"V{k}" for k, a in enumerate("xyz")},
            **{f"omega_{a}": f"W{k}" for k, a in enumerate("xyz")}, "thrust": "F"}
    log = import_csv(tmp_path / "e.csv", {"columns": cols, "euler": ["ROLL", "PITCH", "YAW"],
                                          "angle_unit": "deg"}, meta())
    same_rotation(log.q_wb, source["q_wb"])
    rcols = {**cols, **{f"r_{k // 3}{k % 3}": f"R{k}" for k in range(9)}}
    same_rotation(import_csv(tmp_path / "e.csv", CsvMapping(columns=rcols), meta()).q_wb,
                  source["q_wb"])
    # Degrees declared as radians: caught, naming their column.
    with pytest.raises(LogValidationError, match=r"e\.csv: column '(ROLL|PITCH|YAW)', row \d+"
                                                 r".*looks like degrees"):
        import_csv(tmp_path / "e.csv", {"columns": cols, "euler": ["ROLL", "PITCH", "YAW"]},
                   meta())
    with pytest.raises(LogValidationError, match=r"column 'W9': missing \(named in the mapping"):
        import_csv(tmp_path / "e.csv", {"columns": {**cols, "omega_z": "W9"},
                                        "euler": ["ROLL", "PITCH", "YAW"]}, meta())


def test_mapping_is_validated():
    cols = {"t": "T"}
    with pytest.raises(ValidationError, match="unknown target column"):
        CsvMapping(columns={"time": "T"}, quaternion=["a", "b", "c", "d"])
    with pytest.raises(ValidationError, match="exactly one attitude source"):
        CsvMapping(columns=cols, quaternion=["a", "b", "c", "d"], euler=["r", "p", "y"])
    with pytest.raises(ValidationError, match="exactly one attitude source"):
        CsvMapping(columns=cols)
    with pytest.raises(ValidationError, match="quat_order"):
        CsvMapping(columns=cols, quaternion=["a", "b", "c", "d"], quat_order="zyxw")
    with pytest.raises(ValidationError, match="scale must be a finite non-zero"):
        CsvMapping(columns={"t": {"column": "T", "scale": 0.0}}, euler=["r", "p", "y"])
    m = CsvMapping.model_validate_json('{"columns": {"t": "T"}, "euler": ["r", "p", "y"], '
                                       '"frame": "ned_frd"}')
    assert m.spec("t").scale == 1.0 and m.frame == "ned_frd"
