"""Trace construction and CSV reading with precise error messages."""

from __future__ import annotations

import numpy as np
import pytest

from payloadstl.errors import TraceError
from payloadstl.stl import Trace


def write(tmp_path, text, name="trace.csv"):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_read_csv_round_trip(tmp_path):
    tr = Trace({"t": [0.0, 0.1, 0.2], "x": [1.0, 2.5, -1e-3]})
    path = tmp_path / "a.csv"
    tr.to_csv(path)
    back = Trace.from_csv(path)
    assert list(back) == ["t", "x"]
    assert np.array_equal(back["x"], tr["x"]) and np.array_equal(back.t, tr.t)


def test_blank_lines_and_spaces_are_tolerated(tmp_path):
    tr = Trace.from_csv(write(tmp_path, "t, x\n0, 1\n\n1 , 2\n"))
    assert tr.n_samples == 2 and tr["x"][1] == 2.0


@pytest.mark.parametrize(
    "text,pattern",
    [
        ("", r"empty file"),
        ("t,x\n", r"no data rows"),
        ("x,y\n1,2\n", r"trace.csv:1: no time column 't' \(columns: x, y\)"),
        ("t,x\n0,1\n1\n", r"trace.csv:3: row has 1 cells, the header has 2 \(missing columns\)"),
        ("t,x\n0,1,2\n", r"trace.csv:2: row has 3 cells.*extra"),
        ("t,x\n0,1\n1,abc\n", r"trace.csv:3: column 'x': 'abc' is not a number"),
        ("t,x\n0,1\n1,nan\n", r"trace.csv:3: column 'x': value is 'nan'"),
        ("t,x\n0,1\n1,inf\n", r"trace.csv:3: column 'x': value is 'inf'"),
        ("t,x\n0,1\n1,2\n1,3\n", r"trace.csv:4: column 't': time does not increase"),
        ("t,x\n0,1\n2,2\n1,3\n", r"trace.csv:4: column 't': time does not increase"),
        ("t,x,x\n0,1,2\n", r"column 'x' appears twice"),
        ("t,,x\n0,1,2\n", r"column 2 of the header is empty"),
    ],
)
def test_csv_errors_name_file_row_column(tmp_path, text, pattern):
    with pytest.raises(TraceError, match=pattern):
        Trace.from_csv(write(tmp_path, text))


def test_missing_file(tmp_path):
    with pytest.raises(TraceError, match="cannot read trace"):
        Trace.from_csv(tmp_path / "nope.csv")


@pytest.mark.parametrize(
    "columns,pattern",
    [
        ({"x": [1.0]}, "no time column"),
        ({"t": []}, "no samples"),
        ({"t": [0, 1], "x": [1.0]}, "has 1 samples, expected 2"),
        ({"t": [0, 1], "x": [1.0, np.nan]}, "non-finite value"),
        ({"t": [1, 0]}, "time does not increase at sample 1"),
        ({"t": [[0, 1]]}, "must be 1-D"),
        ({"t": [0, 1], "x": ["a", "b"]}, "not numeric"),
    ],
)
def test_mapping_errors(columns, pattern):
    with pytest.raises(TraceError, match=pattern):
        Trace(columns)


def test_columns_are_read_only():
    tr = Trace({"t": [0.0, 1.0]})
    with pytest.raises(ValueError):
        tr["t"][0] = 5.0
