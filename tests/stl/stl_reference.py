"""Hypothesis strategies for STL formulas and traces, and a naive reference monitor."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

from payloadstl.stl import (
    Always,
    And,
    BinOp,
    Call,
    Const,
    Eventually,
    Implies,
    Neg,
    Not,
    Or,
    Predicate,
    Until,
    Var,
)

SIGNALS = ("x", "y")


def expressions(rtamt_safe: bool = True) -> st.SearchStrategy:
    """Arithmetic over x, y that is defined everywhere (no sqrt of negatives, no /0)."""
    leaf = st.one_of(
        st.sampled_from(SIGNALS).map(Var),
        st.integers(-5, 5).map(Const),
        st.sampled_from([0.5, -1.5, 2.25, 1e-1]).map(Const),
    )

    def extend(inner: st.SearchStrategy) -> st.SearchStrategy:
        options = [
            st.tuples(st.sampled_from("+-*"), inner, inner).map(lambda a: BinOp(*a)),
            inner.map(Neg),
            inner.map(lambda e: Call("abs", (e,))),
            inner.map(lambda e: Call("sqrt", (BinOp("+", BinOp("*", e, e), Const(1)),))),
            st.tuples(inner, inner).map(
                lambda a: BinOp("/", a[0], BinOp("+", Call("abs", (a[1],)), Const(1)))
            ),
            st.tuples(inner, inner).map(lambda a: Call("dist", (a[0], a[1], Const(1), Const(-2)))),
        ]
        if not rtamt_safe:
            options += [
                st.tuples(inner, inner).map(lambda a: Call("min", a)),
                st.tuples(inner, inner, inner).map(lambda a: Call("max", a)),
                st.tuples(inner, inner).map(lambda a: Call("norminf", a)),
            ]
        return st.one_of(options)

    return st.recursive(leaf, extend, max_leaves=3)


def intervals(step: float = 1.0, top: int = 5, unbounded: bool = True) -> st.SearchStrategy:
    bounded = st.tuples(st.integers(0, top), st.integers(0, top)).map(
        lambda ab: (min(ab) * step, max(ab) * step)
    )
    if not unbounded:
        return bounded
    return st.one_of(bounded, bounded, bounded, st.just((0.0, math.inf)))


def formulas(rtamt_safe: bool = True, step: float = 1.0) -> st.SearchStrategy:
    """Random STL formulas with nested temporal operators, until, implies."""
    cmp_ops = st.sampled_from(["<=", "<", ">=", ">"] if rtamt_safe else ["<=", "<", ">=", ">", "==", "!="])
    expr = expressions(rtamt_safe)
    simple = st.tuples(st.sampled_from(SIGNALS).map(Var), cmp_ops, st.integers(-6, 6).map(Const)).map(
        lambda a: Predicate(a[0], a[1], a[2])
    )
    arithmetic = st.tuples(expr, cmp_ops, expr).map(lambda a: Predicate(a[0], a[1], a[2]))
    pred = st.one_of(simple, simple, arithmetic)

    def extend(inner: st.SearchStrategy) -> st.SearchStrategy:
        iv = intervals(step)
        temporal = [
            st.tuples(inner, iv).map(lambda a: Always(a[0], *a[1])),
            st.tuples(inner, iv).map(lambda a: Eventually(a[0], *a[1])),
            st.tuples(inner, inner, iv).map(lambda a: Until(a[0], a[1], *a[2])),
        ]
        return st.one_of(
            *temporal,
            *temporal,
            inner.map(Not),
            st.lists(inner, min_size=2, max_size=3).map(lambda a: And(tuple(a))),
            st.lists(inner, min_size=2, max_size=3).map(lambda a: Or(tuple(a))),
            st.tuples(inner, inner).map(lambda a: Implies(*a)),
            st.tuples(inner, iv).map(lambda a: Always(a[0], *a[1])),
            st.tuples(inner, iv).map(lambda a: Eventually(a[0], *a[1])),
            st.tuples(inner, inner, iv).map(lambda a: Until(a[0], a[1], *a[2])),
        )

    return st.recursive(pred, extend, max_leaves=8)


def flat_formulas(rtamt_safe: bool = False, step: float = 1.0) -> st.SearchStrategy:
    """Random flat formulas: Boolean combinations of state formulas and of windows over them."""
    cmp_ops = st.sampled_from(["<=", "<", ">=", ">"] if rtamt_safe else ["<=", "<", ">=", ">", "==", "!="])
    simple = st.tuples(st.sampled_from(SIGNALS).map(Var), cmp_ops, st.integers(-6, 6).map(Const)).map(
        lambda a: Predicate(a[0], a[1], a[2])
    )
    expr = expressions(rtamt_safe)
    arithmetic = st.tuples(expr, cmp_ops, expr).map(lambda a: Predicate(a[0], a[1], a[2]))

    def boolean(inner: st.SearchStrategy) -> st.SearchStrategy:
        return st.one_of(
            inner.map(Not),
            st.lists(inner, min_size=2, max_size=3).map(lambda a: And(tuple(a))),
            st.lists(inner, min_size=2, max_size=3).map(lambda a: Or(tuple(a))),
            st.tuples(inner, inner).map(lambda a: Implies(*a)),
        )

    state = st.recursive(st.one_of(simple, simple, arithmetic), boolean, max_leaves=3)
    iv = intervals(step)
    window = st.one_of(
        state,
        st.tuples(state, iv).map(lambda a: Always(a[0], *a[1])),
        st.tuples(state, iv).map(lambda a: Eventually(a[0], *a[1])),
        st.tuples(state, state, iv).map(lambda a: Until(a[0], a[1], *a[2])),
    )
    return st.recursive(window, boolean, max_leaves=5)


def uniform_traces(step: float = 1.0, max_len: int = 14, min_len: int = 1) -> st.SearchStrategy:
    def build(n: int) -> st.SearchStrategy:
        vals = st.lists(
            st.floats(-10, 10, allow_nan=False).map(lambda v: round(v, 2)), min_size=n, max_size=n
        )
        return st.tuples(vals, vals).map(
            lambda xy: {"t": np.arange(n) * step, "x": np.array(xy[0]), "y": np.array(xy[1])}
        )

    return st.integers(min_len, max_len).flatmap(build)


def nonuniform_traces(max_len: int = 14) -> st.SearchStrategy:
    def build(n: int) -> st.SearchStrategy:
        vals = st.lists(st.floats(-10, 10, allow_nan=False), min_size=n, max_size=n)
        steps = st.lists(st.sampled_from([0.25, 0.5, 1.0, 1.5, 2.0, 0.75]), min_size=n, max_size=n)
        return st.tuples(steps, vals, vals).map(
            lambda a: {
                "t": np.cumsum(a[0]) - a[0][0],
                "x": np.array(a[1]),
                "y": np.array(a[2]),
            }
        )

    return st.integers(1, max_len).flatmap(build)


# --------------------------------------------------------------------- naive reference


def ref_expr(e, trace, k):
    if isinstance(e, Var):
        return float(trace[e.name][k])
    if isinstance(e, Const):
        return e.value
    if isinstance(e, Neg):
        return -ref_expr(e.arg, trace, k)
    if isinstance(e, BinOp):
        a, b = ref_expr(e.left, trace, k), ref_expr(e.right, trace, k)
        return {"+": a + b, "-": a - b, "*": a * b, "/": a / b if b else math.inf}[e.op]
    args = [ref_expr(a, trace, k) for a in e.args]
    if e.name == "abs":
        return abs(args[0])
    if e.name == "sqrt":
        return math.sqrt(args[0])
    if e.name == "min":
        return min(args)
    if e.name == "max":
        return max(args)
    if e.name == "norminf":
        return max(abs(a) for a in args)
    h = len(args) // 2
    return math.sqrt(sum((p - c) ** 2 for p, c in zip(args[:h], args[h:], strict=True)))


def ref_rho(f, trace, k):
    """Robustness at sample k straight from the definitions (time-based windows)."""
    t = trace["t"]
    n = len(t)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(t))))
    if isinstance(f, Predicate):
        lhs, rhs = ref_expr(f.lhs, trace, k), ref_expr(f.rhs, trace, k)
        if f.op in ("<=", "<"):
            return rhs - lhs
        if f.op in (">=", ">"):
            return lhs - rhs
        return -abs(lhs - rhs) if f.op == "==" else abs(lhs - rhs)
    if isinstance(f, Not):
        return -ref_rho(f.arg, trace, k)
    if isinstance(f, And):
        return min(ref_rho(a, trace, k) for a in f.args)
    if isinstance(f, Or):
        return max(ref_rho(a, trace, k) for a in f.args)
    if isinstance(f, Implies):
        return max(-ref_rho(f.left, trace, k), ref_rho(f.right, trace, k))
    window = [j for j in range(n) if t[k] + f.a - tol <= t[j] <= t[k] + f.b + tol]
    if isinstance(f, Always):
        return min((ref_rho(f.arg, trace, j) for j in window), default=math.inf)
    if isinstance(f, Eventually):
        return max((ref_rho(f.arg, trace, j) for j in window), default=-math.inf)
    best = -math.inf
    for j in window:
        hold = min((ref_rho(f.left, trace, i) for i in range(k, j)), default=math.inf)
        best = max(best, min(ref_rho(f.right, trace, j), hold))
    return best


def ref_sat(f, trace, k):
    """Boolean semantics at sample k straight from the definitions."""
    t = trace["t"]
    n = len(t)
    tol = 1e-9 * max(1.0, float(np.max(np.abs(t))))
    if isinstance(f, Predicate):
        lhs, rhs = ref_expr(f.lhs, trace, k), ref_expr(f.rhs, trace, k)
        return {
            "<=": lhs <= rhs,
            "<": lhs < rhs,
            ">=": lhs >= rhs,
            ">": lhs > rhs,
            "==": lhs == rhs,
            "!=": lhs != rhs,
        }[f.op]
    if isinstance(f, Not):
        return not ref_sat(f.arg, trace, k)
    if isinstance(f, And):
        return all(ref_sat(a, trace, k) for a in f.args)
    if isinstance(f, Or):
        return any(ref_sat(a, trace, k) for a in f.args)
    if isinstance(f, Implies):
        return (not ref_sat(f.left, trace, k)) or ref_sat(f.right, trace, k)
    window = [j for j in range(n) if t[k] + f.a - tol <= t[j] <= t[k] + f.b + tol]
    if isinstance(f, Always):
        return all(ref_sat(f.arg, trace, j) for j in window)
    if isinstance(f, Eventually):
        return any(ref_sat(f.arg, trace, j) for j in window)
    return any(
        ref_sat(f.right, trace, j) and all(ref_sat(f.left, trace, i) for i in range(k, j)) for j in window
    )
