"""Size limits on flight logs (rows, bytes, metadata), checked before a log is read whole;
progress while reading; a log with no valid row is refused."""

import json
import warnings

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from cnmhe.io import (
    LogValidationError,
    ValidationConfig,
    check_columns,
    import_crazyflie,
    import_csv,
    import_ulog,
    read_log,
    sidecar_path,
    write_log,
)
from test_io_synthetic import meta, synthetic_log

N = 120
MAPPING = {"columns": {c: c for c in ("t", "p_x", "p_y", "p_z", "v_x", "v_y", "v_z", "omega_x",
                                      "omega_y", "omega_z", "thrust")},
           "quaternion": ["q_w", "q_x", "q_y", "q_z"]}


@pytest.fixture(scope="module")
def log():
    return synthetic_log(n=N)


@pytest.fixture
def no_whole_read(monkeypatch):
    """Make every way of reading a table whole fail: a refusal must come before it."""
    def forbidden(*a, **k):
        raise AssertionError("the table was read although the file is over a limit")

    import pandas as pd
    monkeypatch.setattr(pq, "read_table", forbidden)
    monkeypatch.setattr(pq.ParquetFile, "iter_batches", forbidden)
    monkeypatch.setattr(pq.ParquetFile, "read", forbidden)
    monkeypatch.setattr(pd, "read_csv", forbidden)


def refusal(path, **cfg) -> str:
    with pytest.raises(LogValidationError) as err:
        read_log(path, ValidationConfig(**cfg))
    return " ".join(str(err.value).split())


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_more_rows_than_the_limit_are_refused_before_reading(tmp_path, log, suffix,
                                                             no_whole_read):
    path = write_log(log, tmp_path / f"flight{suffix}")
    msg = refusal(path, max_rows=100)
    assert (f"{path}: {N} rows, more than the limit of 100 rows. Fix: split the flight into "
            "shorter logs, or raise the limit (--max-log-rows on the command line, "
            "ValidationConfig(max_rows=...) in Python)") in msg


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_a_raised_row_limit_reads_the_log(tmp_path, log, suffix):
    path = write_log(log, tmp_path / f"flight{suffix}")
    assert len(read_log(path, ValidationConfig(max_rows=N))) == N


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_a_file_larger_than_the_byte_limit_is_refused_before_reading(tmp_path, log, suffix,
                                                                     no_whole_read):
    path = write_log(log, tmp_path / f"flight{suffix}")
    size_mb = path.stat().st_size / 1e6
    msg = refusal(path, max_mb=0.01)
    assert (f"{path}: {size_mb:.3g} MB, larger than the limit of 0.01 MB. Fix: split the flight "
            "into shorter logs, or raise the limit (--max-log-mb on the command line, "
            "ValidationConfig(max_mb=...) in Python)") in msg


def test_importers_check_the_file_size_first(tmp_path):
    # Not a real log: the size check must refuse it before any parser looks at the bytes.
    big = tmp_path / "big.bin"
    big.write_bytes(b"x" * 20_000)
    cfg = ValidationConfig(max_mb=0.01)
    for name, call in [("flight.ulg", lambda p: import_ulog(p, meta(), config=cfg)),
                       ("cf.csv", lambda p: import_crazyflie(p, config=cfg)),
                       ("any.csv", lambda p: import_csv(p, MAPPING, meta(), config=cfg))]:
        path = tmp_path / name
        path.write_bytes(big.read_bytes())
        with pytest.raises(LogValidationError, match=rf"{name}: 0.02 MB, larger than the limit "
                                                     r"of 0.01 MB.*--max-log-mb"):
            call(path)


def test_a_sidecar_over_the_metadata_limit_is_refused(tmp_path, log):
    path = write_log(log, tmp_path / "flight.csv")
    side = sidecar_path(path)
    d = json.loads(side.read_text())
    d["notes"] = {"padding": "x" * 2_000_000}
    side.write_text(json.dumps(d))
    msg = refusal(path, max_meta_mb=1.0)
    assert (f"{path}: metadata (the sidecar 'flight.csv.meta.json') is 2 MB, larger than the "
            "limit of 1 MB; a log's metadata is normally a few kB. Fix: shorten its notes, or "
            "raise ValidationConfig(max_meta_mb=...)") in msg
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert len(read_log(path, ValidationConfig(max_meta_mb=3.0))) == N


def test_a_parquet_footer_over_the_metadata_limit_is_refused(tmp_path, log, no_whole_read):
    path = tmp_path / "flight.parquet"
    table = pa.table({"t": log.t}).replace_schema_metadata({b"pad": b"x" * 2_000_000})
    pq.write_table(table, path)
    # Arrow stores the key-value metadata twice (as itself and inside its schema blob): the
    # footer, whose length is the little-endian uint32 before the closing b"PAR1", holds both.
    tail = path.read_bytes()[-8:]
    assert tail[4:] == b"PAR1"
    footer_mb = int.from_bytes(tail[:4], "little") / 1e6
    assert footer_mb > 2
    msg = refusal(path, max_meta_mb=1.0)
    assert (f"{path}: metadata (the Parquet footer) is {footer_mb:.3g} MB, larger than the "
            "limit of 1 MB") in msg


def test_limits_are_checked():
    with pytest.raises(ValueError, match=r"ValidationConfig.max_rows must be a positive "
                                         r"integer, got 0"):
        ValidationConfig(max_rows=0)
    with pytest.raises(ValueError, match=r"ValidationConfig.max_mb must be a positive number"):
        ValidationConfig(max_mb=float("nan"))


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_progress_reports_rows_read(tmp_path, log, suffix, monkeypatch):
    import cnmhe.io._limits as limits
    monkeypatch.setattr(limits, "CHUNK_ROWS", 50)
    path = write_log(log, tmp_path / f"flight{suffix}")
    calls = []
    out = read_log(path, progress=lambda m, d, n: calls.append((m, d, n)))
    assert [(d, n) for _, d, n in calls] == [(0, N), (50, N), (100, N), (120, N)]
    assert all(m == f"reading {path.name}" for m, _, _ in calls)
    # Reading in chunks changes nothing.
    ref = read_log(path)
    for name in ("t", "p_w", "v_w", "q_wb", "omega_b", "thrust", "valid"):
        np.testing.assert_array_equal(getattr(out, name), getattr(ref, name))


# --- a log with no valid row -------------------------------------------------------------

def _write_with_valid(tmp_path, log, valid, suffix):
    cols = dict(log.columns())
    cols["valid"] = np.asarray(valid, bool)
    cols["p_x"] = np.where(cols["valid"], cols["p_x"], np.nan)
    path = tmp_path / f"flight{suffix}"
    table = pa.table({c: pa.array(v.astype(str) if c == "context" else
                                  v.astype(np.int8) if c == "valid" else v)
                      for c, v in cols.items()})
    if suffix == ".parquet":
        meta_json = json.dumps(log.meta.as_dict())
        pq.write_table(table.replace_schema_metadata({b"cnmhe.meta": meta_json}), path)
    else:
        import pyarrow.csv as pacsv
        pacsv.write_csv(table, path)
        sidecar_path(path).write_text(json.dumps(log.meta.as_dict()))
    return path


@pytest.mark.parametrize("suffix", [".parquet", ".csv"])
def test_a_log_with_no_valid_row_is_refused(tmp_path, log, suffix):
    path = _write_with_valid(tmp_path, log, np.zeros(N, bool), suffix)
    msg = refusal(path)
    assert (f"{path}: column 'valid': no valid row: every row has valid = 0. Fix: set "
            "valid = 1 on the rows that hold data, or leave this file out") in msg


def test_a_log_with_one_valid_row_is_refused(tmp_path, log):
    valid = np.zeros(N, bool)
    valid[7] = True
    path = _write_with_valid(tmp_path, log, valid, ".parquet")
    assert (f"{path}: column 'valid': only 1 valid row; a log needs at least 2. Fix: set "
            "valid = 1 on the rows that hold data, or leave this file out") in refusal(path)


def test_two_valid_rows_pass_the_valid_check(log):
    cols = dict(log.columns())
    cols["valid"] = np.zeros(N, bool)
    cols["valid"][[3, 9]] = True
    assert [i for i in check_columns(cols, log.meta) if i.column == "valid"] == []


# --- the command line --------------------------------------------------------------------

def _log_folder(tmp_path, log, valid=None):
    folder = tmp_path / "logs"
    folder.mkdir()
    write_log(log, folder / "a.parquet")
    if valid is None:
        write_log(log, folder / "b.parquet")
    else:
        _write_with_valid(folder, log, valid, ".parquet").rename(folder / "b.parquet")
    return folder


def _run(args):
    from typer.testing import CliRunner

    from cnmhe.cli import app
    r = CliRunner().invoke(app, args)
    return r.exit_code, " ".join(r.output.split())


@pytest.mark.parametrize("command", ["replay", "train", "select"])
def test_the_commands_that_read_logs_take_the_limits(tmp_path, log, command):
    folder = _log_folder(tmp_path, log)
    out = tmp_path / "out"
    head = {"replay": ["replay", str(folder / "a.parquet"), str(folder / "b.parquet")],
            "train": ["train", "--logs", str(folder), "--context", "left_crosswind_low"],
            "select": ["select", "--logs", str(folder), "--budget", "1"]}[command]
    code, text = _run([*head, "--out", str(out), "--max-log-rows", "100"])
    assert code == 2
    for name in ("a.parquet", "b.parquet"):
        assert (f"{name}: {N} rows, more than the limit of 100 rows. Fix: split the flight into "
                "shorter logs, or raise the limit (--max-log-rows") in text
    code, text = _run([*head, "--out", str(out), "--max-log-mb", "0.001"])
    assert code == 2 and "a.parquet: " in text and "larger than the limit of 0.001 MB" in text
    code, text = _run([*head, "--out", str(out), "--max-log-rows", "0"])
    assert code == 2 and "--max-log-rows 0: give a positive number of rows" in text
    assert not out.exists() or not any(out.rglob("*.*"))


def test_train_refuses_a_log_with_no_valid_row_naming_it(tmp_path, log):
    folder = _log_folder(tmp_path, log, valid=np.zeros(N, bool))
    code, text = _run(["train", "--logs", str(folder), "--context", "left_crosswind_low",
                       "--out", str(tmp_path / "out")])
    assert code == 2
    assert "b.parquet: column 'valid': no valid row: every row has valid = 0" in text
