"""Files the reader must refuse with a message naming the file: the cases the fuzz test
(test_io_fuzz.py) found crashing or wrongly accepted, kept as plain examples."""

import json
import warnings

import numpy as np
import pyarrow as pa
import pyarrow.csv as pacsv
import pyarrow.parquet as pq
import pytest

from cnmhe.io import LogValidationError, read_log, sidecar_path, write_log
from test_io_synthetic import synthetic_log


def _write(table: pa.Table, path, log) -> None:
    """A table written as the log file `path` (CSV with its sidecar, or Parquet), with log's
    metadata: for columns that write_log would never produce."""
    meta = json.dumps(log.meta.as_dict())
    if path.suffix == ".csv":
        pacsv.write_csv(table, path)
        sidecar_path(path).write_text(meta)
    else:
        pq.write_table(table.replace_schema_metadata({b"cnmhe.meta": meta}), path)

@pytest.fixture(scope="module")
def log():
    return synthetic_log(n=60)


def refusal(path) -> str:
    with pytest.raises(LogValidationError) as err, warnings.catch_warnings():
        warnings.simplefilter("ignore")
        read_log(path)
    return " ".join(str(err.value).split())


def test_a_csv_that_is_not_utf8_is_refused_naming_it(tmp_path, log):
    path = write_log(log, tmp_path / "flight.csv")
    path.write_bytes(path.read_bytes()[:40] + b"\x80\x81" + path.read_bytes()[40:])
    assert f"{path}: not a readable CSV table (" in refusal(path)


def test_an_unclosed_quote_and_an_empty_csv_are_refused_naming_them(tmp_path, log):
    path = write_log(log, tmp_path / "flight.csv")
    body, last = path.read_text().rstrip("\n").rsplit(",", 1)
    path.write_text(f'{body},"{last}\n')  # the last cell opens a quote that never closes
    assert f"{path}: not a readable CSV table (" in refusal(path)
    path.write_bytes(b"")
    assert (f"{path}: not a readable CSV table (No columns to parse from file). Fix: save it "
            "as comma-separated UTF-8 text with one header row") in refusal(path)


def test_a_csv_cut_short_inside_its_last_row_is_refused(tmp_path, log):
    # pandas fills the missing cells of a short last row with NaN; where that column is one
    # the reader ignores, the cut-short file was read as if complete.
    path = write_log(log, tmp_path / "flight.csv")
    lines = path.read_text().splitlines()
    lines = [lines[0] + ",extra"] + [line + ",1" for line in lines[1:]]
    lines[-1] = lines[-1][: -len(",1")]  # the last row lost its last field
    path.write_text("\n".join(lines))
    fields = lines[0].count(",") + 1
    assert (f"{path}: row 59: {fields - 1} of the header's {fields} fields: the file looks cut "
            "short. Fix: copy it again, or drop the incomplete last row") in refusal(path)


@pytest.mark.parametrize("cut", [0.5, 0.999])
def test_a_cut_short_parquet_file_is_refused_naming_it(tmp_path, log, cut):
    path = write_log(log, tmp_path / "flight.parquet")
    data = path.read_bytes()
    path.write_bytes(data[: int(cut * len(data))])
    assert (f"{path}: not a Parquet file (it does not end with the Parquet marker 'PAR1': "
            "truncated, or another format). Fix: write it again, or copy it again if it was "
            "cut short") in refusal(path)


def test_a_damaged_parquet_footer_is_refused_naming_it(tmp_path, log):
    path = write_log(log, tmp_path / "flight.parquet")
    data = bytearray(path.read_bytes())
    footer = int.from_bytes(data[-8:-4], "little")
    start = len(data) - 8 - footer
    data[start:start + 64] = b"\xff" * 64  # the footer's first bytes: thrift garbage
    path.write_bytes(bytes(data))
    assert f"{path}: not a readable Parquet file (" in refusal(path)


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_column_given_twice_is_refused(tmp_path, log, suffix):
    cols = log.columns()
    names = [*cols, "t"]
    table = pa.Table.from_arrays([pa.array(np.asarray(cols[c]).astype(str)) if c == "context"
                                  else pa.array(cols[c]) for c in names], names=names)
    path = tmp_path / f"flight{suffix}"
    _write(table, path, log)
    assert (f"{path}: column 't': appears 2 times. Fix: keep one column of each name"
            in refusal(path))


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_true_false_in_a_numeric_column_is_not_a_number(tmp_path, log, suffix):
    cols = dict(log.columns())
    cols["t"] = np.arange(len(log)) % 2 == 1  # 'false', 'true', ...: once read as 0 s, 1 s
    path = tmp_path / f"flight{suffix}"
    table = pa.table({c: pa.array(np.asarray(v).astype(str)) if c == "context" else pa.array(v)
                      for c, v in cols.items()})
    _write(table, path, log)
    assert f"{path}: column 't', row 0: value False is not a number" in refusal(path)


@pytest.mark.parametrize("key,value,message", [
    ("notes", [1, 2], "metadata notes must be an object {..}, got [1, 2]"),
    ("thrust_map", 5, "metadata thrust_map must be an object {'a', 'b', 'c0', 'command_max'}, "
                      "got 5"),
    ("context_value", "fast", "metadata context_value must be a list of numbers (for example "
                              "[2.0] for a wind of 2 m/s), got 'fast'"),
    ("inertia", {"xx": 1}, "LogMeta.inertia must be 3 principal moments or a 3x3 matrix in "
                           "kg m^2, got {'xx': 1}"),
    ("mass", True, "LogMeta.mass must be a number, got True"),
    ("vehicle", 21, "metadata vehicle must be a name, got 21"),
])
def test_metadata_of_the_wrong_type_is_refused_naming_the_field(tmp_path, log, key, value,
                                                                message):
    path = write_log(log, tmp_path / "flight.csv")
    d = json.loads(sidecar_path(path).read_text())
    d[key] = value
    sidecar_path(path).write_text(json.dumps(d))
    assert f"{path}: metadata: {message}" in refusal(path)
