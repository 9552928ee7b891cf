"""The functions allowed in STL predicates: one entry per function.

Each :class:`Function` gives its arity (check and description), its numpy evaluation on
sample arrays and its translation to RTAMT text (which has only ``abs`` and ``sqrt``),
so a new function is one entry in :data:`FUNCTIONS`; the parser, the syntax tree, the
monitor and the RTAMT bridge all read this table.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

Values = np.ndarray | float


@dataclass(frozen=True)
class Function:
    """One predicate function.

    Attributes
    ----------
    arity : str
        Human description of the allowed argument count ("one argument", ...).
    arity_ok : callable
        ``n -> bool``.
    evaluate : callable
        Sample arrays (or scalars) of the arguments -> values (numpy broadcasting).
    rtamt : callable
        RTAMT text of the arguments -> RTAMT text of the call.
    may_be_undefined : bool
        True when the result can be NaN/inf for finite arguments (sqrt of a negative);
        the monitor then reports the sample.
    scalar : callable, optional
        The same values on plain floats (the online monitor, one sample at a time, where
        numpy on a float is slow); None: ``evaluate`` is used.
    """

    arity: str
    arity_ok: Callable[[int], bool]
    evaluate: Callable[[Sequence[Values]], Values]
    rtamt: Callable[[Sequence[str]], str]
    may_be_undefined: bool = False
    scalar: Callable[[Sequence[float]], float] | None = None


def _dist(args: Sequence[Values]) -> Values:
    half = len(args) // 2
    total: Values = 0.0
    for p, c in zip(args[:half], args[half:], strict=True):
        d = p - c
        total = total + d * d
    return np.sqrt(total)


def _dist_scalar(v: Sequence[float]) -> float:
    half = len(v) // 2
    total = 0.0
    for p, c in zip(v[:half], v[half:], strict=True):
        d = p - c
        total = total + d * d
    return math.sqrt(total)


def _rtamt_dist(args: Sequence[str]) -> str:
    half = len(args) // 2
    terms = " + ".join(f"(({p} - {c}) * ({p} - {c}))" for p, c in zip(args[:half], args[half:], strict=True))
    return f"sqrt({terms})"


def _rtamt_fold(args: Sequence[str], sign: str) -> str:
    acc = args[0]
    for nxt in args[1:]:  # min(a, b) = (a + b - |a - b|) / 2, max with +
        acc = f"((({acc}) + ({nxt}) {sign} abs(({acc}) - ({nxt}))) / 2)"
    return acc


#: Every function a predicate may call, by name.
FUNCTIONS: dict[str, Function] = {
    "abs": Function(
        "one argument",
        lambda n: n == 1,
        lambda a: np.abs(a[0]),
        lambda a: f"abs({a[0]})",
        scalar=lambda v: abs(v[0]),
    ),
    "sqrt": Function(
        "one argument",
        lambda n: n == 1,
        lambda a: np.sqrt(a[0]),
        lambda a: f"sqrt({a[0]})",
        True,
        scalar=lambda v: math.sqrt(v[0]) if v[0] >= 0.0 else math.nan,
    ),
    "min": Function(
        "two or more arguments",
        lambda n: n >= 2,
        lambda a: functools.reduce(np.minimum, a),
        lambda a: _rtamt_fold(a, "-"),
        scalar=min,
    ),
    "max": Function(
        "two or more arguments",
        lambda n: n >= 2,
        lambda a: functools.reduce(np.maximum, a),
        lambda a: _rtamt_fold(a, "+"),
        scalar=max,
    ),
    "dist": Function(
        "an even number of arguments (point coordinates, then the centre)",
        lambda n: n >= 2 and n % 2 == 0,
        _dist,
        _rtamt_dist,
        scalar=_dist_scalar,
    ),
    "norminf": Function(
        "one or more arguments",
        lambda n: n >= 1,
        lambda a: functools.reduce(np.maximum, [np.abs(x) for x in a]),
        lambda a: _rtamt_fold([f"abs({x})" for x in a], "+"),
        scalar=lambda v: max(abs(x) for x in v),
    ),
}
