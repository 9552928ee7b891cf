"""Sampled traces: named 1-D signals over a strictly increasing time column ``t``."""

from __future__ import annotations

import csv
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from payloadstl.errors import TraceError


@dataclass(frozen=True, eq=False)
class Trace(Mapping[str, np.ndarray]):
    """A sampled trace: a mapping from column name to a float array of equal length.

    Parameters
    ----------
    columns : Mapping[str, array_like]
        Must include ``"t"`` (seconds, strictly increasing, finite). All columns 1-D,
        the same length (at least one sample), finite.
    source : str, optional
        Where the trace came from (file name), for error messages.
    """

    columns: Mapping[str, np.ndarray]
    source: str = field(default="trace", compare=False)

    def __post_init__(self) -> None:
        cols: dict[str, np.ndarray] = {}
        where = self.source
        if "t" not in self.columns:
            raise TraceError(f"{where}: no time column 't' (columns: {_names(self.columns)})")
        length = None
        for name, values in self.columns.items():
            try:
                arr = np.asarray(values, dtype=float)
            except (TypeError, ValueError):
                raise TraceError(f"{where}: column {name!r} is not numeric") from None
            if arr.ndim != 1:
                raise TraceError(f"{where}: column {name!r} must be 1-D, has shape {arr.shape}")
            if length is None:
                length = arr.shape[0]
            elif arr.shape[0] != length:
                raise TraceError(f"{where}: column {name!r} has {arr.shape[0]} samples, expected {length}")
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise TraceError(
                    f"{where}: column {name!r} has a non-finite value ({arr[bad[0]]}) at sample {bad[0]}"
                )
            arr.setflags(write=False)
            cols[str(name)] = arr
        if not length:
            raise TraceError(f"{where}: the trace has no samples")
        t = cols["t"]
        steps = np.diff(t)
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            k = int(bad[0]) + 1
            raise TraceError(
                f"{where}: time does not increase at sample {k} (t = {t[k - 1]!r} then {t[k]!r})"
            )
        object.__setattr__(self, "columns", cols)

    # Mapping protocol
    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.columns)

    def __len__(self) -> int:
        return len(self.columns)

    @property
    def t(self) -> np.ndarray:
        """Time stamps, seconds, shape (n,)."""
        return self.columns["t"]

    @property
    def n_samples(self) -> int:
        """Number of samples n."""
        return int(self.columns["t"].shape[0])

    @classmethod
    def coerce(cls, trace: Mapping[str, object]) -> Trace:
        """Return ``trace`` as a :class:`Trace` (validating a plain mapping)."""
        return trace if isinstance(trace, Trace) else cls(dict(trace))  # type: ignore[arg-type]

    @classmethod
    def from_csv(cls, path: str | Path) -> Trace:
        """Read a CSV file with a header row; one column must be ``t``.

        Raises
        ------
        TraceError
            Naming the file, the row (line number in the file) and the column of the
            first problem: missing or extra cells, a non-numeric or NaN cell, time that
            does not increase, or no data rows.
        """
        path = Path(path)
        try:
            with path.open(newline="", encoding="utf-8-sig") as handle:  # a BOM is not a column name
                rows = list(csv.reader(handle))
        except OSError as exc:
            raise TraceError(f"cannot read trace {path}: {exc.strerror}") from None
        except UnicodeDecodeError as exc:
            raise TraceError(f"{path}: not UTF-8 text (byte {exc.start}: {exc.reason})") from None
        except csv.Error as exc:
            raise TraceError(f"{path}: not a readable CSV file ({exc})") from None
        # drop blank lines but remember file line numbers (1-based, header is line 1)
        numbered = [(i + 1, row) for i, row in enumerate(rows) if row and any(c.strip() for c in row)]
        if not numbered:
            raise TraceError(f"{path}: empty file (expected a header row with a 't' column)")
        header_line, header = numbered[0]
        names = [h.strip() for h in header]
        for k, name in enumerate(names):
            if not name:
                raise TraceError(f"{path}:{header_line}: column {k + 1} of the header is empty")
            if names.index(name) != k:
                raise TraceError(f"{path}:{header_line}: column {name!r} appears twice")
        if "t" not in names:
            raise TraceError(f"{path}:{header_line}: no time column 't' (columns: {', '.join(names)})")
        data = numbered[1:]
        if not data:
            raise TraceError(f"{path}: no data rows after the header")
        width = len(names)
        for line, row in data:
            if len(row) != width:
                raise TraceError(
                    f"{path}:{line}: row has {len(row)} cells, the header has {width} "
                    f"({'missing' if len(row) < width else 'extra'} columns)"
                )
        cols: dict[str, np.ndarray] = {}
        for k, name in enumerate(names):
            cells = [row[k] for _, row in data]
            try:
                arr = np.array(cells, dtype=float)
            except ValueError:
                arr = None
            if arr is not None and any("_" in c for c in cells):
                arr = None  # Python's float() reads 1_000 as 1000; a CSV number has no '_'
            if arr is None or not np.all(np.isfinite(arr)):
                for line, row in data:
                    cell = row[k].strip()
                    try:
                        if "_" in cell:
                            raise ValueError(cell)
                        value = float(cell)
                    except ValueError:
                        raise TraceError(
                            f"{path}:{line}: column {name!r}: {cell!r} is not a number"
                        ) from None
                    if not math.isfinite(value):
                        raise TraceError(f"{path}:{line}: column {name!r}: value is {cell!r}")
            if arr is None:  # pragma: no cover - a bad cell was reported above
                raise TraceError(f"{path}: column {name!r} is not numeric")
            cols[name] = arr
        t = cols["t"]
        steps = np.diff(t)
        bad = np.flatnonzero(steps <= 0)
        if bad.size:
            line = data[int(bad[0]) + 1][0]
            raise TraceError(
                f"{path}:{line}: column 't': time does not increase ({t[bad[0]]!r} then {t[bad[0] + 1]!r})"
            )
        return cls(cols, source=str(path))

    def to_csv(self, path: str | Path) -> None:
        """Write the trace as CSV with ``t`` first (full float precision)."""
        names = ["t", *[n for n in self.columns if n != "t"]]
        stacked = np.column_stack([self.columns[n] for n in names]).tolist()
        with Path(path).open("w", encoding="utf-8", newline="") as handle:
            handle.write(",".join(names) + "\n")
            handle.writelines(",".join(map(repr, row)) + "\n" for row in stacked)


def _names(columns: Mapping[str, object]) -> str:
    return ", ".join(str(c) for c in columns) or "none"
