"""Signal Temporal Logic: syntax tree, parser and discrete-time robustness.

>>> from payloadstl.stl import parse, robustness
>>> phi = parse("eventually[0:2](x >= 1) and always[0:3](abs(x) <= 5)")
>>> robustness(phi, {"t": [0, 1, 2, 3], "x": [0.0, 0.5, 2.0, 1.0]})
1.0
"""

from __future__ import annotations

from payloadstl.errors import SpecError, TraceError
from payloadstl.stl.check import CheckResult, ConjunctResult, check
from payloadstl.stl.parse import parse, parse_file
from payloadstl.stl.robustness import (
    robustness,
    robustness_signal,
    robustness_signals,
    satisfaction_signal,
    satisfied,
    window_reduce,
)
from payloadstl.stl.syntax import (
    Always,
    And,
    BinOp,
    Call,
    Const,
    Eventually,
    Expr,
    Formula,
    Implies,
    Neg,
    Not,
    Or,
    Predicate,
    Until,
    Var,
    conjuncts,
    dist,
    norminf,
    signals,
)
from payloadstl.stl.trace import Trace

__all__ = [
    "Always",
    "And",
    "BinOp",
    "Call",
    "CheckResult",
    "ConjunctResult",
    "Const",
    "Eventually",
    "Expr",
    "Formula",
    "Implies",
    "Neg",
    "Not",
    "Or",
    "Predicate",
    "SpecError",
    "Trace",
    "TraceError",
    "Until",
    "Var",
    "check",
    "conjuncts",
    "dist",
    "norminf",
    "parse",
    "parse_file",
    "robustness",
    "robustness_signal",
    "robustness_signals",
    "satisfaction_signal",
    "satisfied",
    "signals",
    "window_reduce",
]
