"""Validation: every class of problem is found, with the file, column, row and fix named."""

import dataclasses
import warnings

import numpy as np
import pandas as pd
import pytest

from cnmhe.io import (
    LogValidationError,
    LogValidationWarning,
    ThrustMap,
    ValidationConfig,
    check_columns,
    read_log,
    validate_columns,
    write_log,
)
from test_io_synthetic import meta, synthetic_log


@pytest.fixture(scope="module")
def cols():
    return synthetic_log(n=200).columns()


def issues(cols, m=None, **cfg):
    found = check_columns(cols, meta() if m is None else m, "flight.csv",
                          ValidationConfig(**cfg) if cfg else None)
    return [i for i in found if i.severity == "error"], [i for i in found if i.severity != "error"]


def edit(cols, column, rows, value):
    out = dict(cols)
    x = np.array(out[column], dtype=float if column != "context" else object)
    x[rows] = value
    out[column] = x
    return out


def test_clean_log_has_no_issues(cols):
    assert issues(cols) == ([], [])


def test_missing_columns_are_all_reported(cols):
    c = {k: v for k, v in cols.items() if k not in ("v_y", "q_z", "thrust")}
    with pytest.raises(LogValidationError) as err:
        validate_columns(c, meta(), "flight.csv")
    text = str(err.value)
    assert "3 problem(s)" in text
    assert "flight.csv: column 'v_y': missing (required)" in text
    assert "column 'q_z': missing (attitude)" in text and "r_00 .. r_22" in text
    assert "column 'thrust': missing" in text and "motor_1 .. motor_4" in text
    # Motors without a thrust map in the metadata.
    c = {k: v for k, v in cols.items() if k != "thrust"}
    c.update({f"motor_{i}": np.full(len(c["t"]), 3e4) for i in range(1, 5)})
    errors, _ = issues(c)
    assert [e.kind for e in errors] == ["missing_metadata"]
    assert "thrust_map" in errors[0].message


@pytest.mark.parametrize("kind,row,msg", [
    ("backwards", 50, r"column 't', row 50 \(t = .*\): time goes backwards.*Fix: sort"),
    ("duplicate", 70, r"column 't', row 70 \(t = 0\.69 s\): duplicated timestamp.*Fix: drop"),
])
def test_time_order_and_duplicates(cols, kind, row, msg):
    t = np.array(cols["t"])
    t[row] = t[row - 2] if kind == "backwards" else t[row - 1]
    errors, _ = issues({**cols, "t": t})
    assert len(errors) == 1 and errors[0].row == row
    with pytest.raises(LogValidationError, match=msg):
        validate_columns({**cols, "t": t}, meta(), "flight.csv")


def test_gaps_warn_when_short_and_fail_when_long(cols):
    t = np.array(cols["t"])
    t[120:] += 0.08  # 0.09 s step after row 119: 9 x the median
    errors, warns = issues({**cols, "t": t})
    assert errors == [] and len(warns) == 1
    assert warns[0].kind == "gap" and warns[0].row == 120
    assert "column 't', row 120" in warns[0].message and "resample_log" in warns[0].message
    with pytest.warns(LogValidationWarning, match="gap of 0.09 s"):
        validate_columns({**cols, "t": t}, meta(), "flight.csv")
    t[150:] += 2.0
    errors, warns = issues({**cols, "t": t})
    assert [e.row for e in errors] == [150] and "split the flight" in errors[0].message
    assert len(warns) == 1  # the short gap is still reported, as a warning


def test_time_unit(cols):
    errors, _ = issues({**cols, "t": cols["t"] * 1000.0})  # milliseconds read as seconds
    assert [e.kind for e in errors] == ["units_time"] and "scale 0.001" in errors[0].message


@pytest.mark.parametrize("value,word", [(np.nan, "NaN"), (np.inf, "infinite")])
def test_non_finite_values(cols, value, word):
    errors, _ = issues(edit(edit(cols, "v_z", [33, 40], value), "acc_x", 7, value))
    assert {(e.column, e.row) for e in errors} == {("v_z", 33), ("acc_x", 7)}
    assert f"column 'v_z', row 33 (t = 0.33 s): {word} value (2 bad row(s))" in str(errors)
    # Rows marked invalid may hold NaN.
    valid = np.ones(len(cols["t"]), bool)
    valid[[7, 33, 40]] = False
    errors, _ = issues({**edit(edit(cols, "v_z", [33, 40], np.nan), "acc_x", 7, np.nan),
                        "valid": valid})
    assert errors == []


def test_quaternion_norm_and_rotation_matrix(cols):
    errors, _ = issues(edit(cols, "q_w", 88, 2.0))
    assert [(e.kind, e.column, e.row) for e in errors] == [("quat_norm", "q_w", 88)]
    assert "far from 1" in errors[0].message
    R = synthetic_log(n=200).columns("matrix")
    errors, _ = issues(edit(R, "r_01", 5, 0.9))
    assert [(e.kind, e.row) for e in errors] == [("rotation", 5)]
    mirrored = {**R, **{f"r_{i}0": -R[f"r_{i}0"] for i in range(3)}}  # det = -1
    assert issues(mirrored)[0][0].kind == "rotation"
    # finite entries whose norm overflows (found by test_io_fuzz): refused, not waved through
    errors, _ = issues(edit(cols, "q_w", 9, 1e308))
    assert [(e.kind, e.row) for e in errors if e.kind == "quat_norm"] == [("quat_norm", 9)]
    errors, _ = issues(edit(R, "r_00", 4, 1e308))
    assert [(e.kind, e.row) for e in errors if e.kind == "rotation"] == [("rotation", 4)]


def test_implausible_units(cols):
    errors, _ = issues(edit(cols, "p_y", slice(60, None), 1000.0 * cols["p_y"][60:] + 500))
    assert [(e.kind, e.column, e.row) for e in errors] == [("units_position", "p_y", 60)]
    assert "millimetres" in errors[0].message and "scale 0.001" in errors[0].message
    errors, _ = issues(edit(cols, "omega_x", 12, 40.0))
    assert [(e.kind, e.column, e.row) for e in errors] == [("units_rate", "omega_x", 12)]
    assert "deg/s" in errors[0].message and "pi/180" in errors[0].message


def test_motor_commands_outside_the_thrust_map_range(cols):
    tm = ThrustMap.crazyflie_forster()
    c = {k: v for k, v in cols.items() if k != "thrust"}
    c.update({f"motor_{i}": np.full(len(c["t"]), 33000.0) for i in range(1, 5)})
    assert issues(c, dataclasses.replace(meta(), thrust_map=tm)) == ([], [])
    errors, _ = issues(edit(c, "motor_3", 9, 70000.0), dataclasses.replace(meta(), thrust_map=tm))
    assert [(e.kind, e.column, e.row) for e in errors] == [("units_motor", "motor_3", 9)]


def test_thrust_inconsistent_with_mass(cols):
    errors, _ = issues({**cols, "thrust": cols["thrust"] * 1000 / 9.81})  # grams-force
    assert [(e.kind, e.column, e.row) for e in errors] == [("thrust_mass", "thrust", 0)]
    assert "x m g" in errors[0].message and "newtons" in errors[0].message
    errors, _ = issues(cols, dataclasses.replace(meta(), mass=0.29))  # mass off by 10
    assert [e.kind for e in errors] == ["thrust_mass"]
    # On the ground (not airborne) the thrust is not compared with the weight.
    grounded = {**cols, "p_z": np.zeros(len(cols["t"])), "thrust": np.zeros(len(cols["t"]))}
    assert issues(grounded) == ([], [])


def test_context_must_be_constant_and_match(cols):
    errors, _ = issues(edit(cols, "context", slice(150, None), "headwind_low"))
    assert [(e.kind, e.row) for e in errors] == [("context", 150)]
    errors, _ = issues(cols, dataclasses.replace(meta(), context="updraft_high"))
    assert [e.kind for e in errors] == ["context"] and "differs" in errors[0].message


def test_all_problems_reported_at_once_from_a_file(tmp_path):
    log = synthetic_log(n=200)
    path = write_log(log, tmp_path / "flight.csv")
    frame = pd.read_csv(path)
    frame.loc[17, "p_x"] = np.nan
    frame.loc[42, "omega_z"] = 90.0
    frame.loc[99, "t"] = frame.loc[98, "t"]
    frame["q_y"] = frame["q_y"].astype(object)
    frame.loc[5, "q_y"] = "oops"
    frame["extra"] = 1
    frame.to_csv(path, index=False)
    with pytest.raises(LogValidationError) as err, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        read_log(path)
    by_column = {(i.column, i.row): i for i in err.value.errors}
    assert set(by_column) == {("p_x", 17), ("omega_z", 42), ("t", 99), ("q_y", 5)}
    assert all(str(path) in i.message and "Fix:" in i.message for i in err.value.errors)
    assert "value 'oops' is not a number" in by_column["q_y", 5].message
    assert any(i.kind == "unknown_column" and i.column == "extra" for i in err.value.issues)


def test_config_is_checked():
    with pytest.raises(ValueError, match="ValidationConfig.gap_factor must be a positive"):
        ValidationConfig(gap_factor=-1)
    with pytest.raises(ValueError, match="thrust_ratio"):
        ValidationConfig(thrust_ratio=(1.5, 2.0))
