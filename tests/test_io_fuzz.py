"""Property-based fuzzing of the flight-log reader and validator.

Every generated file (a valid synthetic flight, mutated: columns dropped, added, duplicated or
retyped, NaN / inf / huge values, time out of order, valid flags, context labels, broken
metadata; written as Parquet or CSV; then maybe truncated, overwritten with random bytes, or
replaced by garbage) must either be

- read correctly: every schema column equals what an independent parser finds in the file
  (Python's csv module and float(), or pyarrow's table), and the log obeys the documented
  checks (docs/flight_logs.md, "Validation"); or
- refused with a ValueError whose message names the file;

and reading it writes nothing (the folder is unchanged). Tables are read in chunks of 3, 16
or the default number of rows, so that chunked reading is checked too. The number of generated
cases is counted in CASES (pytest -s prints it).
"""

from __future__ import annotations

import csv
import functools
import json
import math
import os
import tempfile
import warnings
from pathlib import Path
from unittest import mock

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from cnmhe.io import _limits as limits
from cnmhe.io import read_log, sidecar_path
from test_io_synthetic import synthetic_log

CASES = {"tables": 0, "bytes": 0, "garbage": 0, "read": 0, "refused": 0}
SCHEMA_NUMERIC = ("t", "p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "q_w", "q_x", "q_y", "q_z",
                  "omega_x", "omega_y", "omega_z", "thrust", "M_x", "M_y", "M_z", "F_res_x",
                  "F_res_y", "F_res_z", "acc_x", "acc_y", "acc_z", "context_value")
ODD_VALUES = (np.nan, np.inf, -np.inf, 1e308, -1.7976931348623157e308, 5e-324, 1e19, -0.0)
FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=list(HealthCheck))


@functools.cache
def base(n: int, attitude: str):
    log = synthetic_log(n=n)
    return log.columns(attitude), log.meta.as_dict()


# --- generating a table -------------------------------------------------------------------

def mutate(draw, cols: list[tuple[str, np.ndarray]]):
    kind = draw(st.sampled_from(["drop", "extra", "odd", "dtype", "time", "scale", "valid",
                                 "context", "rows", "dup"]))
    n = len(cols[0][1]) if cols else 0
    pick = lambda: draw(st.integers(0, len(cols) - 1))  # noqa: E731
    rows = lambda: draw(st.lists(st.integers(0, max(n - 1, 0)), min_size=1, max_size=4))  # noqa
    if kind == "drop" and cols:
        cols.pop(pick())
    elif kind == "extra":
        name = draw(st.sampled_from(["extra", "", " p_x", "T", "p_x.1", "ünï", "valid "]))
        cols.append((name, np.asarray(draw(st.lists(st.floats(), min_size=n, max_size=n)))))
    elif kind == "odd" and cols and n:
        i = pick()
        name, v = cols[i]
        if v.dtype.kind == "f":
            v = v.copy()
            v[rows()] = draw(st.sampled_from(ODD_VALUES))
            cols[i] = (name, v)
    elif kind == "dtype" and cols:
        i = pick()
        name, v = cols[i]
        to = draw(st.sampled_from(["int", "float32", "str", "bool", "none", "text"]))
        if to == "int" and v.dtype.kind == "f" and np.all(np.isfinite(v)) and \
                np.all(np.abs(v) < 9e18):
            v = np.round(v).astype(np.int64)
        elif to == "float32" and v.dtype.kind == "f":
            v = v.astype(np.float32)
        elif to == "str":
            v = np.array([str(x) for x in v], object)
        elif to == "bool" and v.dtype.kind in "fi":
            v = v != 0
        elif to == "none":
            v = np.array([None] * n, object)
        elif to == "text" and n:
            v = np.array([str(x) for x in v], object)
            v[rows()] = draw(st.sampled_from(["abc", "1,5", "0x10", "1e", " ", "inf", "--1"]))
        cols[i] = (name, v)
    elif kind == "time" and cols and cols[0][0] == "t" and n >= 2 and cols[0][1].dtype.kind in "fi":
        t = cols[0][1].astype(float).copy()
        how = draw(st.sampled_from(["swap", "dup", "reverse", "ms", "jump"]))
        i, j = draw(st.integers(0, n - 1)), draw(st.integers(0, n - 1))
        if how == "swap":
            t[[i, j]] = t[[j, i]]
        elif how == "dup":
            t[i] = t[j]
        elif how == "reverse":
            t = t[::-1].copy()
        elif how == "ms":
            t = t * 1000
        else:
            t[i:] += draw(st.sampled_from([0.5, 2.0, 1e6]))
        cols[0] = ("t", t)
    elif kind == "scale" and cols:
        i = pick()
        name, v = cols[i]
        if v.dtype.kind == "f":
            cols[i] = (name, v * draw(st.sampled_from([1000.0, 1e-3, -1.0, 0.0])))
    elif kind == "valid":
        bits = np.asarray(draw(st.lists(st.booleans(), min_size=n, max_size=n)), bool)
        form = draw(st.sampled_from(["int8", "bool", "words", "float"]))
        v = {"int8": bits.astype(np.int8), "bool": bits, "float": bits.astype(float),
             "words": np.array(["true" if b else "false" for b in bits], object)}[form]
        cols[:] = [c for c in cols if c[0] != "valid"] + [("valid", v)]
        if draw(st.booleans()):  # NaN where invalid, as the schema allows
            cols[:] = [(c, np.where(bits, v, np.nan)) if c in ("p_x", "v_y") and v.dtype.kind
                       == "f" else (c, v) for c, v in cols]
    elif kind == "context":
        labels = draw(st.lists(st.sampled_from(["left_crosswind_low", "no_wind", "", "None"]),
                               min_size=n, max_size=n))
        cols[:] = [c for c in cols if c[0] != "context"] + [("context", np.array(labels, object))]
    elif kind == "rows":
        k = draw(st.integers(0, n))
        cols[:] = [(c, v[:k]) for c, v in cols]
    elif kind == "dup" and cols:
        cols.append(cols[pick()])


def mutate_meta(draw, meta: dict):
    """Edit the metadata: a field removed, out of range, of the wrong type, unknown."""
    what = draw(st.sampled_from(["del", "mass", "inertia", "unknown", "frames", "version",
                                 "types"]))
    if what == "del":
        meta.pop(draw(st.sampled_from(sorted(meta))), None)
    elif what == "mass":
        meta["mass"] = draw(st.sampled_from([-1, 0, 1e9, "heavy", None, float("nan")]))
    elif what == "inertia":
        meta["inertia"] = draw(st.sampled_from([[1, 2], [[1, 0, 0], [0, 1, 0], [0, 0, -1]],
                                                "diag", [1e-5] * 3]))
    elif what == "unknown":
        meta["colour"] = "red"
    elif what == "types":
        key = draw(st.sampled_from(["notes", "thrust_map", "context_value", "context",
                                    "vehicle", "inertia"]))
        meta[key] = draw(st.sampled_from([[1, 2], 5, "abc", {"a": 1}, [None], True]))
    elif what == "frames":
        meta["frames"] = {"world": "ned"}
    else:
        meta["schema_version"] = 99


@st.composite
def tables(draw):
    n = draw(st.integers(2, 40))
    attitude = draw(st.sampled_from(["quaternion", "matrix"]))
    cols0, meta0 = base(n, attitude)
    cols = [(c, np.asarray(v)) for c, v in cols0.items()]
    meta = json.loads(json.dumps(meta0))
    for _ in range(draw(st.integers(0, 3))):
        mutate(draw, cols)
    if draw(st.booleans()):
        mutate_meta(draw, meta)
    fmt = draw(st.sampled_from(["parquet", "csv"]))
    meta_form = draw(st.sampled_from(["ok"] * 5 + ["missing", "not json", "list"]))
    return cols, meta, fmt, meta_form


def arrow_table(cols) -> pa.Table:
    arrays = []
    for _, v in cols:
        if v.dtype == object:
            arrays.append(pa.array(list(v)))
        else:
            arrays.append(pa.array(v))
    return pa.Table.from_arrays(arrays, names=[c for c, _ in cols])


def write(folder: Path, cols, meta, fmt, meta_form) -> Path:
    path = folder / f"fuzz flight.{fmt}"
    table = arrow_table(cols)
    text = {"ok": json.dumps(meta), "missing": None, "not json": "{mass: 0.03",
            "list": json.dumps([meta])}[meta_form]
    if fmt == "parquet":
        if text is not None:
            table = table.replace_schema_metadata({b"cnmhe.meta": text.encode()})
        pq.write_table(table, path)
    else:
        pacsv.write_csv(table, path, pacsv.WriteOptions(quoting_style="needed"))
        if text is not None:
            sidecar_path(path).write_text(text, encoding="utf-8")
    return path


# --- the oracle ---------------------------------------------------------------------------

def as_number(x) -> float:
    """One cell as the schema reads it, by plain Python; ValueError for text."""
    if x is None:
        return math.nan
    if isinstance(x, bool):
        raise ValueError(f"{x} is not a number")
    if isinstance(x, str):
        s = x.strip()
        if s.lower() in ("", "nan"):
            return math.nan
        if s.lower() in ("true", "false"):
            raise ValueError(s)
        return float(s)
    return float(x)


def cells(path: Path) -> tuple[list[str], dict[str, list]]:
    """Column names and cells of the file, by a parser independent of the reader."""
    if path.suffix == ".csv":
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
        names = rows[0]
        return names, {c: [r[k] for r in rows[1:]] for k, c in reversed(list(enumerate(names)))}
    table = pq.read_table(path)
    return table.column_names, {c: table.column(c).to_pylist()
                                for c in reversed(table.column_names)}


def check_read_correctly(path: Path, log) -> None:
    names, data = cells(path)
    schema = [c for c in names if c in SCHEMA_NUMERIC or c in ("valid", "context")]
    assert len(schema) == len(set(schema)), f"duplicate columns accepted: {names}"
    got = log.columns()
    for c, v in got.items():
        if c == "valid" and c not in data:
            assert np.all(v)
            continue
        if c in ("q_w", "q_x", "q_y", "q_z") and "q_w" not in data:
            continue  # attitude converted from r_ij
        assert c in data, f"{c} read but not in the file"
        if c == "context":
            assert [str(x) for x in data[c]] == list(v)
        elif c == "valid":
            words = {"true": 1.0, "false": 0.0}
            want = [float(x) if isinstance(x, bool) else words[x.strip().lower()]
                    if isinstance(x, str) and x.strip().lower() in words else as_number(x)
                    for x in data[c]]
            np.testing.assert_array_equal(np.asarray(want, float), v.astype(float), err_msg=c)
        else:
            want = np.array([as_number(x) for x in data[c]], float)
            np.testing.assert_array_equal(want, np.asarray(v, float), err_msg=c)
    # What the documented checks promise of an accepted log.
    t, ok = log.t, log.valid
    assert len(t) >= 2 and np.all(np.isfinite(t)) and np.all(np.diff(t) > 0)
    assert ok.sum() >= 2
    for name in ("p_w", "v_w", "q_wb", "omega_b"):
        assert np.all(np.isfinite(getattr(log, name)[ok])), name
    assert np.all(np.abs(np.linalg.norm(log.q_wb[ok], axis=-1) - 1) <= 1e-2)
    assert np.all(np.abs(log.p_w[ok]) <= 100) and np.all(np.abs(log.omega_b[ok]) <= 35)
    assert np.all(np.isfinite(log.collective_thrust()[ok]))


def listing(folder: Path) -> dict:
    return {p.name: (p.stat().st_size, p.stat().st_mtime_ns) for p in folder.iterdir()}


def read_or_refuse(path: Path) -> None:
    before = listing(path.parent)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            log = read_log(path)
    except ValueError as exc:
        CASES["refused"] += 1
        assert str(path) in str(exc), f"the message does not name the file: {exc}"
    else:
        CASES["read"] += 1
        check_read_correctly(path, log)
    assert listing(path.parent) == before, "reading wrote to the folder"


# --- the properties -----------------------------------------------------------------------

@pytest.mark.slow
@FUZZ
@given(tables(), st.sampled_from([3, 16, limits.CHUNK_ROWS]))
def test_any_generated_table_is_read_correctly_or_refused(case, chunk_rows):
    CASES["tables"] += 1
    with tempfile.TemporaryDirectory() as d, mock.patch.object(limits, "CHUNK_ROWS", chunk_rows):
        read_or_refuse(write(Path(d), *case))


@FUZZ
@given(tables(), st.sampled_from(["truncate", "flip", "zero_tail"]), st.floats(0, 1),
       st.binary(min_size=1, max_size=8))
def test_damaged_bytes_are_read_correctly_or_refused(case, how, where, junk):
    CASES["bytes"] += 1
    with tempfile.TemporaryDirectory() as d:
        path = write(Path(d), *case)
        data = bytearray(path.read_bytes())
        k = min(int(where * len(data)), len(data) - 1)
        if how == "truncate":
            data = data[:k]
        elif how == "flip":
            data[k:k + len(junk)] = junk
        else:
            data[k:] = bytes(len(data) - k)
        path.write_bytes(bytes(data))
        os.utime(path)
        read_or_refuse(path)


@settings(max_examples=80, deadline=None, suppress_health_check=list(HealthCheck))
@given(st.binary(max_size=600), st.sampled_from([".csv", ".parquet"]),
       st.sampled_from([b"", b"PAR1", b"t,p_x\n"]))
def test_garbage_files_are_refused(junk, suffix, prefix):
    CASES["garbage"] += 1
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / f"junk{suffix}"
        path.write_bytes(prefix + junk + (prefix if suffix == ".parquet" else b""))
        read_or_refuse(path)


@pytest.fixture(scope="module", autouse=True)
def report_cases():
    yield
    print(f"\nfuzz cases generated: {CASES}")
