"""Named slots of a flat float64 array, declared once: the layouts compiled kernels read.

A compiled kernel (numba) reads its parameters, state and record from plain arrays; which
entry is which used to be written twice, as numbers in the kernel and as positions in the
Python that fills the array. A :class:`Record` declares the fields once (name, size, unit,
meaning); its :attr:`Record.at` is a named tuple of start indices that a kernel reads as
constants (``prm[P.eta]``: numba freezes a global named tuple of ints, no lookup at run
time), and :meth:`Record.pack` fills the array by name, refusing a missing or unknown field
by its name. Adding a field is one line in the declaration, then its use.
"""

from __future__ import annotations

from collections import namedtuple
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: namedtuple with names known only at run time (mypy checks only literal ones)
_NAMEDTUPLE: Any = namedtuple


@dataclass(frozen=True)
class Field:
    """One named entry (or ``size`` consecutive entries) of a :class:`Record`."""

    name: str
    unit: str = ""
    doc: str = ""
    size: int = 1


class Record:
    """Fields laid end to end in one float64 array (module docstring).

    Parameters
    ----------
    name : str
        What the array is (named in errors).
    fields : sequence of Field
    """

    def __init__(self, name: str, fields: Sequence[Field]) -> None:
        names = [f.name for f in fields]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"{name}: fields declared twice: {', '.join(dup)}")
        bad = [f.name for f in fields if f.size < 1]
        if bad:
            raise ValueError(f"{name}: fields of size < 1: {', '.join(bad)}")
        self.name = name
        self.fields = tuple(fields)
        starts, k = [], 0
        for f in self.fields:
            starts.append(k)
            k += f.size
        #: the number of floats
        self.size = k
        #: each field's first index, by name (a named tuple of ints: kernel constants)
        self.at: Any = _NAMEDTUPLE(name, names)(*starts)

    def pack(self, values: Mapping[str, float | Sequence[float]]) -> np.ndarray:
        """The array of ``values`` (every field, by name; a field of size > 1 takes a sequence).

        Raises
        ------
        ValueError
            Naming the fields missing from ``values``, those it has that are not declared, or a
            value of the wrong size.
        """
        names = {f.name for f in self.fields}
        missing = [f.name for f in self.fields if f.name not in values]
        unknown = sorted(set(values) - names)
        if missing or unknown:
            parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
                [f"not declared {', '.join(unknown)}"] if unknown else []
            )
            raise ValueError(f"{self.name}: {'; '.join(parts)}")
        out = np.zeros(self.size)
        for f, start in zip(self.fields, self.at, strict=True):
            v = np.asarray(values[f.name], dtype=float).reshape(-1)
            if v.size != f.size:
                raise ValueError(f"{self.name}.{f.name}: {v.size} values for a field of size {f.size}")
            out[start : start + f.size] = v
        return out

    def read(self, array: np.ndarray) -> dict[str, float | tuple[float, ...]]:
        """The fields of ``array`` by name (a field of size > 1 as a tuple)."""
        if array.shape != (self.size,):
            raise ValueError(f"{self.name}: shape {array.shape}, the record is {self.size} floats")
        a = array.tolist()
        return {
            f.name: a[s] if f.size == 1 else tuple(a[s : s + f.size])
            for f, s in zip(self.fields, self.at, strict=True)
        }

    def describe(self) -> str:
        """One line per field: its indices, name, unit and meaning (for docs and errors)."""
        rows = []
        for f, s in zip(self.fields, self.at, strict=True):
            where = f"{s}" if f.size == 1 else f"{s}-{s + f.size - 1}"
            unit = f" [{f.unit}]" if f.unit else ""
            rows.append(f"{where:>7}  {f.name}{unit}: {f.doc}")
        return "\n".join(rows)


class Slots:
    """The named arrays of an arena (``control.fused.Arena``), in their order: ``at`` is a named
    tuple of slot numbers (kernel constants), and an arena is filled by name, in this order."""

    def __init__(self, name: str, names: Sequence[str]) -> None:
        if len(set(names)) != len(names):
            raise ValueError(f"{name}: a slot declared twice")
        self.name = name
        self.names = tuple(names)
        self.at: Any = _NAMEDTUPLE(name, self.names)(*range(len(self.names)))
