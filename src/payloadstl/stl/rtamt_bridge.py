"""Run a payloadstl formula through RTAMT's discrete-time offline monitor (reference only).

RTAMT is an optional dependency (``pip install rtamt``, in the ``test`` and ``bench``
extras). Its discrete-time monitor works in samples: the trace must be uniformly sampled
and every interval bound a multiple of the sampling period.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from payloadstl.errors import BackendUnavailable, SpecError
from payloadstl.stl.functions import FUNCTIONS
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
    signals,
)


def _num(value: float) -> str:
    return repr(float(value))


def rtamt_expr(e: Expr) -> str:
    """Fully parenthesised RTAMT text of an expression (min/max/dist/norminf expanded)."""
    if isinstance(e, Var):
        return e.name
    if isinstance(e, Const):
        return f"({_num(e.value)})"
    if isinstance(e, Neg):
        return f"(0 - {rtamt_expr(e.arg)})"
    if isinstance(e, BinOp):
        return f"({rtamt_expr(e.left)} {e.op} {rtamt_expr(e.right)})"
    if isinstance(e, Call):
        return FUNCTIONS[e.name].rtamt([rtamt_expr(a) for a in e.args])
    raise TypeError(f"not an expression: {e!r}")


def rtamt_text(f: Formula) -> str:
    """Fully parenthesised RTAMT text of a formula."""
    if isinstance(f, Predicate):
        return f"({rtamt_expr(f.lhs)} {f.op} {rtamt_expr(f.rhs)})"
    if isinstance(f, Not):
        return f"(not {rtamt_text(f.arg)})"
    if isinstance(f, And | Or):
        word = " and " if isinstance(f, And) else " or "
        return "(" + word.join(rtamt_text(a) for a in f.args) + ")"
    if isinstance(f, Implies):
        return f"({rtamt_text(f.left)} implies {rtamt_text(f.right)})"
    if isinstance(f, Always | Eventually):
        word = "always" if isinstance(f, Always) else "eventually"
        return f"({word}{_interval(f.a, f.b)} {rtamt_text(f.arg)})"
    if isinstance(f, Until):
        return f"({rtamt_text(f.left)} until{_interval(f.a, f.b)} {rtamt_text(f.right)})"
    raise TypeError(f"not an STL formula: {f!r}")


def _interval(a: float, b: float) -> str:
    if math.isinf(b):
        if a != 0:
            raise SpecError("RTAMT has no unbounded interval with a non-zero start")
        return ""
    return f"[{_num(a)}:{_num(b)}]"


def rtamt_robustness_signal(formula: Formula, trace: Mapping[str, object]) -> np.ndarray:
    """Robustness signal of ``formula`` computed by RTAMT, shape (n,).

    Raises
    ------
    BackendUnavailable
        When rtamt is not installed.
    """
    try:
        import rtamt
    except ImportError:
        raise BackendUnavailable(
            "RTAMT is not installed: pip install rtamt (or pip install 'payloadstl[bench]')"
        ) from None
    t = np.asarray(trace["t"], dtype=float)
    dt = float(t[1] - t[0]) if t.size > 1 else 1.0
    spec = rtamt.StlDiscreteTimeOfflineSpecification()
    for name in sorted(signals(formula)):
        spec.declare_var(name, "float")
    spec.spec = rtamt_text(formula)
    period_ns = round(dt * 1e9)
    if period_ns != 10**9:
        spec.set_sampling_period(period_ns, "ns", 0.1)
    spec.parse()
    data = {"time": t.tolist()}
    for name in signals(formula):
        data[name] = np.asarray(trace[name], dtype=float).tolist()
    out = spec.evaluate(data)
    return np.array([v for _, v in out], dtype=float)
