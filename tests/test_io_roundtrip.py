"""Writing and reading logs: exact round trips through CSV and Parquet, atomic writes."""

import dataclasses
import json
import os

import numpy as np
import pandas as pd
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from cnmhe.io import (
    FlightLog,
    LogMeta,
    LogValidationError,
    ThrustMap,
    atomic_write_text,
    read_log,
    sidecar_path,
    write_log,
)
from test_io_synthetic import meta, synthetic_log

FIELDS = ("t", "p_w", "v_w", "q_wb", "omega_b", "thrust", "motors", "M_b", "F_res_w", "acc_b",
          "context_value", "valid")


@pytest.fixture(scope="module")
def log():
    return synthetic_log(n=120)


def assert_same(a: FlightLog, b: FlightLog):
    for name in FIELDS:
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            np.testing.assert_array_equal(x, y, err_msg=name)  # bit for bit, NaN == NaN
    assert a.meta == b.meta
    if a.context is not None:
        assert list(a.context) == list(b.context)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_is_exact(tmp_path, log, suffix):
    path = write_log(log, tmp_path / f"flight{suffix}")
    assert_same(log, read_log(path))
    assert sidecar_path(path).exists() == (suffix == ".csv")


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_round_trip_with_invalid_rows_motors_and_matrix(tmp_path, log, suffix):
    # Motors + thrust map instead of thrust, NaN in rows marked invalid, attitude as r_ij.
    tm = ThrustMap.crazyflie_forster()
    motors = np.full((len(log), 4), 30000.0) + np.arange(len(log))[:, None]
    valid = np.ones(len(log), bool)
    valid[10:13] = False
    p = np.array(log.p_w)
    p[10:13] = np.nan
    m = dataclasses.replace(meta(), thrust_map=tm, notes={"k": [1, 2]})
    other = log.replace(thrust=None, motors=motors, valid=valid, p_w=p, meta=m, context=None)
    path = write_log(other, tmp_path / f"m{suffix}", attitude="matrix")
    back = read_log(path)
    assert back.meta == m and back.thrust is None
    np.testing.assert_array_equal(back.motors, motors)
    np.testing.assert_array_equal(back.valid, valid)
    np.testing.assert_array_equal(back.p_w, p)
    # q -> R -> q loses only rounding (and may flip the sign of q, the same rotation).
    dots = np.abs(np.sum(back.q_wb * log.q_wb, -1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-14)
    np.testing.assert_allclose(back.collective_thrust(), tm(motors).sum(-1), rtol=1e-15)


def test_csv_file_is_plain_and_sidecar_is_documented_json(tmp_path, log):
    path = write_log(log, tmp_path / "f.csv")
    frame = pd.read_csv(path)
    assert list(frame.columns[:4]) == ["t", "p_x", "p_y", "p_z"]
    assert {"q_w", "omega_z", "thrust", "F_res_x", "acc_z", "context", "valid"} <= set(frame)
    d = json.loads(sidecar_path(path).read_text())
    assert d["mass"] == 0.029 and d["context"] == "left_crosswind_low"
    assert d["frames"] == {"world": "enu", "body": "flu", "quaternion": "wxyz_body_to_world"}
    # Parquet keeps the same JSON in its key-value metadata.
    write_log(log, tmp_path / "f.parquet")
    kv = pq.read_schema(tmp_path / "f.parquet").metadata[b"cnmhe.meta"]
    assert json.loads(kv)["inertia"] == d["inertia"]


class _Boom(RuntimeError):
    pass


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_failed_write_leaves_nothing_half_written(tmp_path, log, suffix, monkeypatch):
    target = tmp_path / f"flight{suffix}"
    write_log(log, target)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}

    def partial_then_fail(table, where, *a, **k):
        with open(where, "w") as f:  # write a fragment, as a crash mid-write would
            f.write("t,p_x\n0.0,")
        raise _Boom("disk full")

    monkeypatch.setattr(pacsv if suffix == ".csv" else pq,
                        "write_csv" if suffix == ".csv" else "write_table", partial_then_fail)
    changed = log.replace(thrust=np.array(log.thrust) * 1.01)
    with pytest.raises(_Boom):
        write_log(changed, target)
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after == before  # old file intact, no temporary files left
    monkeypatch.undo()
    with pytest.raises(_Boom):
        monkeypatch.setattr(pacsv, "write_csv", partial_then_fail)
        write_log(log, tmp_path / "new.csv")
    assert not (tmp_path / "new.csv").exists() and not sidecar_path(tmp_path / "new.csv").exists()


def test_invalid_log_is_not_written(tmp_path, log):
    bad = log.replace(p_w=np.array(log.p_w) * 1000.0)  # millimetres
    with pytest.raises(LogValidationError, match=r"column 'p_x', row \d+"):
        write_log(bad, tmp_path / "bad.csv")
    assert list(tmp_path.iterdir()) == []


def test_atomic_write_text_replaces_whole_file(tmp_path):
    p = tmp_path / "a.txt"
    atomic_write_text(p, "old")
    atomic_write_text(p, "new content")
    assert p.read_text() == "new content" and os.listdir(tmp_path) == ["a.txt"]
    with pytest.raises(FileNotFoundError, match="does not exist"):
        atomic_write_text(tmp_path / "missing" / "a.txt", "x")


def test_read_errors_name_the_file_and_fix(tmp_path, log):
    path = write_log(log, tmp_path / "f.csv")
    side = sidecar_path(path)
    d = json.loads(side.read_text())
    side.unlink()
    with pytest.raises(LogValidationError, match=r"f\.csv: metadata: .*f\.csv\.meta\.json"):
        read_log(path)
    d["frames"]["world"] = "ned"
    atomic_write_text(side, json.dumps(d))
    with pytest.raises(LogValidationError, match=r"frames .*'world': 'ned'.*import_csv"):
        read_log(path)
    del d["frames"], d["mass"]
    atomic_write_text(side, json.dumps(d))
    with pytest.raises(LogValidationError, match=r"missing \['mass'\]"):
        read_log(path)
    with pytest.raises(ValueError, match=r"unknown log format '\.txt'"):
        write_log(log, tmp_path / "f.txt")
    with pytest.raises(FileNotFoundError):
        read_log(tmp_path / "nope.csv")


def test_meta_and_log_fields_are_checked():
    with pytest.raises(ValueError, match=r"LogMeta\.mass = 290\.0 kg must lie in \(0, 100\]"):
        LogMeta(mass=290.0, inertia=[1, 1, 1], context="x")
    with pytest.raises(ValueError, match="LogMeta.inertia must be symmetric positive"):
        LogMeta(mass=1.0, inertia=[[1, 0, 0], [0, -1, 0], [0, 0, 1]], context="x")
    with pytest.raises(ValueError, match="LogMeta.context must be a non-empty label"):
        LogMeta(mass=1.0, inertia=[1, 1, 1], context="")
    m = LogMeta(mass=1.0, inertia=[1, 2, 3], context="x")
    np.testing.assert_array_equal(m.inertia, np.diag([1.0, 2.0, 3.0]))
    with pytest.raises(ValueError, match=r"FlightLog\.p_w must have shape \(3, 3\)"):
        FlightLog(t=[0, 1, 2], p_w=np.zeros((3, 2)), v_w=np.zeros((3, 3)),
                  q_wb=np.tile([1.0, 0, 0, 0], (3, 1)), omega_b=np.zeros((3, 3)), meta=m,
                  thrust=np.ones(3))
    with pytest.raises(ValueError, match="thrust_map is required"):
        FlightLog(t=[0, 1, 2], p_w=np.zeros((3, 3)), v_w=np.zeros((3, 3)),
                  q_wb=np.tile([1.0, 0, 0, 0], (3, 1)), omega_b=np.zeros((3, 3)), meta=m,
                  motors=np.ones((3, 4)))
    with pytest.raises(ValueError, match="ThrustMap.a must be finite"):
        ThrustMap(a=float("nan"), b=1.0, c0=0.0)
