"""Syntax tree of Signal Temporal Logic formulas and of the arithmetic in their predicates.

All nodes are frozen dataclasses: immutable, hashable and compared by structure.
``str(node)`` prints text that :func:`payloadstl.stl.parse` reads back to an equal node.

Formulas are built either by parsing text or with Python operators::

    near = Predicate(dist(Var("x"), Var("y"), Var("z"), 10, 10, 5), "<=", Const(1.0))
    phi = near.eventually(0, 18) & near.always(17, 30)
    psi = ~phi | phi.implies(near)

Time bounds are in seconds (the unit of the trace's ``t`` column); ``b = inf`` is an
unbounded window.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, fields, replace
from typing import ClassVar, TypeVar

from payloadstl.stl.functions import FUNCTIONS


def _cached_hash(self: object) -> int:
    """Structural hash, computed once per node (trees are immutable)."""
    cached = self.__dict__.get("_hash")
    if cached is None:
        values = tuple(getattr(self, f.name) for f in fields(self) if f.compare)  # type: ignore[arg-type]
        cached = hash((type(self).__name__, values))
        object.__setattr__(self, "_hash", cached)
    return cached


# --------------------------------------------------------------------------- numbers


def format_number(value: float) -> str:
    """Shortest text that reads back to exactly ``value`` (``17`` for 17.0, ``inf``)."""
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if value == int(value) and abs(value) < 1e16:
        return str(int(value))
    return repr(float(value))


# --------------------------------------------------------------------------- expressions

N = TypeVar("N", "Formula", "Expr")
R = TypeVar("R")


def _map_fields(node: N, kind: type, fn: Callable[[N], N]) -> N:
    changes: dict[str, object] = {}
    for f in fields(node):  # type: ignore[arg-type]
        v = getattr(node, f.name)
        if isinstance(v, kind):
            changes[f.name] = fn(v)  # type: ignore[arg-type]
        elif isinstance(v, tuple) and v and all(isinstance(x, kind) for x in v):
            changes[f.name] = tuple(fn(x) for x in v)
    return replace(node, **changes) if changes else node  # type: ignore[type-var]


def fold(node: N, fn: Callable[[N, list[R]], R]) -> R:
    """Bottom-up fold: ``fn(node, [fold(c, fn) for c in node.children()])``.

    Works for formulas (over subformulas) and expressions (over subexpressions), e.g.
    the depth of a formula is ``fold(f, lambda n, ds: 1 + max(ds, default=0))``.
    """
    return fn(node, [fold(c, fn) for c in node.children()])


def _arity_ok(name: str, n: int) -> bool:
    return FUNCTIONS[name].arity_ok(n)


class Expr:
    """Base class of arithmetic expressions over trace signals."""

    def children(self) -> tuple[Expr, ...]:
        """Direct subexpressions."""
        out: list[Expr] = []
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            if isinstance(v, Expr):
                out.append(v)
            elif isinstance(v, tuple):
                out.extend(x for x in v if isinstance(x, Expr))
        return tuple(out)

    def map_children(self, fn: Callable[[Expr], Expr]) -> Expr:
        """A copy with every direct subexpression ``c`` replaced by ``fn(c)``."""
        return _map_fields(self, Expr, fn)

    precedence: ClassVar[int] = 4

    def _child(self, child: Expr, min_prec: int) -> str:
        text = str(child)
        return f"({text})" if child.precedence < min_prec else text


@dataclass(frozen=True)
class Var(Expr):
    """A trace column, by name.

    Parameters
    ----------
    name : str
        Column name in the trace.
    pos : tuple of int, optional
        ``(line, column)`` in the source text, for error messages; not compared.
    """

    __hash__ = _cached_hash

    name: str
    pos: tuple[int, int] | None = field(default=None, compare=False, repr=False)

    def __str__(self) -> str:
        return self.name


@dataclass(frozen=True)
class Const(Expr):
    """A finite numeric constant."""

    __hash__ = _cached_hash

    value: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "value", float(self.value))
        if not math.isfinite(self.value):
            raise ValueError(f"constant must be finite, got {self.value!r}")

    def __str__(self) -> str:
        return format_number(self.value)


@dataclass(frozen=True)
class Neg(Expr):
    """Unary minus."""

    __hash__ = _cached_hash

    arg: Expr
    precedence: ClassVar[int] = 3

    def __str__(self) -> str:
        # A constant operand is parenthesised so that ``-(1.5)`` stays Neg(Const(1.5))
        # while the text ``-1.5`` is the constant Const(-1.5).
        if isinstance(self.arg, Const):
            return f"-({self.arg})"
        return "-" + self._child(self.arg, 3)


@dataclass(frozen=True)
class BinOp(Expr):
    """Binary arithmetic ``left op right`` with ``op`` in ``+ - * /``."""

    __hash__ = _cached_hash

    op: str
    left: Expr
    right: Expr

    def __post_init__(self) -> None:
        if self.op not in ("+", "-", "*", "/"):
            raise ValueError(f"unknown arithmetic operator {self.op!r}")

    @property
    def precedence(self) -> int:  # type: ignore[override]
        return 1 if self.op in ("+", "-") else 2

    def __str__(self) -> str:
        p = self.precedence
        return f"{self._child(self.left, p)} {self.op} {self._child(self.right, p + 1)}"


@dataclass(frozen=True)
class Call(Expr):
    """A function call: ``abs``, ``sqrt``, ``min``, ``max``, ``dist``, ``norminf``.

    ``dist(x, y, z, 10, 10, 5)`` is the Euclidean distance between the point given by the
    first half of the arguments and the one given by the second half;
    ``norminf(a, b, ...)`` is ``max(|a|, |b|, ...)``.
    """

    __hash__ = _cached_hash

    name: str
    args: tuple[Expr, ...]

    def __post_init__(self) -> None:
        if self.name not in FUNCTIONS:
            raise ValueError(f"unknown function {self.name!r}")
        if not _arity_ok(self.name, len(self.args)):
            raise ValueError(f"{self.name} takes {FUNCTIONS[self.name].arity}, got {len(self.args)}")

    def __str__(self) -> str:
        return f"{self.name}({', '.join(str(a) for a in self.args)})"


def as_expr(value: Expr | float | str) -> Expr:
    """Coerce a number to :class:`Const` and a string to :class:`Var`."""
    if isinstance(value, Expr):
        return value
    if isinstance(value, str):
        return Var(value)
    return Const(float(value))


def dist(*args: Expr | float | str) -> Call:
    """Euclidean distance ``dist(x, y, z, cx, cy, cz)`` (first half point, second half centre)."""
    return Call("dist", tuple(as_expr(a) for a in args))


def norminf(*args: Expr | float | str) -> Call:
    """Infinity norm ``max(|a|, |b|, ...)``."""
    return Call("norminf", tuple(as_expr(a) for a in args))


# --------------------------------------------------------------------------- formulas

COMPARISONS = ("<=", "<", ">=", ">", "==", "!=")


class Formula:
    """Base class of STL formulas, with builder operators.

    ``a & b`` is conjunction, ``a | b`` disjunction, ``~a`` negation;
    ``a.always(lo, hi)``, ``a.eventually(lo, hi)``, ``a.until(b, lo, hi)`` and
    ``a.implies(b)`` build the temporal and implication operators.
    """

    precedence: ClassVar[int] = 6

    def __and__(self, other: Formula) -> And:
        left = self.args if isinstance(self, And) else (self,)
        return And((*left, _as_formula(other)))

    def __or__(self, other: Formula) -> Or:
        left = self.args if isinstance(self, Or) else (self,)
        return Or((*left, _as_formula(other)))

    def __invert__(self) -> Not:
        return Not(self)

    def implies(self, other: Formula) -> Implies:
        """``self implies other``."""
        return Implies(self, _as_formula(other))

    def always(self, a: float = 0.0, b: float = math.inf) -> Always:
        """``always[a:b] self`` (seconds)."""
        return Always(self, a, b)

    def eventually(self, a: float = 0.0, b: float = math.inf) -> Eventually:
        """``eventually[a:b] self`` (seconds)."""
        return Eventually(self, a, b)

    def until(self, other: Formula, a: float = 0.0, b: float = math.inf) -> Until:
        """``self until[a:b] other`` (seconds)."""
        return Until(self, _as_formula(other), a, b)

    def children(self) -> tuple[Formula, ...]:
        """Direct subformulas."""
        return ()

    def map_children(self, fn: Callable[[Formula], Formula]) -> Formula:
        """A copy with every direct subformula ``c`` replaced by ``fn(c)``."""
        return _map_fields(self, Formula, fn)

    def _child(self, child: Formula, min_prec: int) -> str:
        text = str(child)
        return f"({text})" if child.precedence < min_prec else text


def _as_formula(value: object) -> Formula:
    if not isinstance(value, Formula):
        raise TypeError(f"expected an STL formula, got {type(value).__name__}")
    return value


def _check_interval(a: float, b: float) -> tuple[float, float]:
    a, b = float(a), float(b)
    if math.isnan(a) or math.isnan(b) or math.isinf(a) or a < 0 or b < a:
        raise ValueError(f"time interval [{a}:{b}] must satisfy 0 <= a <= b (b may be inf)")
    return a, b


def _interval_text(a: float, b: float) -> str:
    return f"[{format_number(a)}:{format_number(b)}]"


@dataclass(frozen=True)
class Predicate(Formula):
    """Atomic predicate ``lhs op rhs``; robustness of ``lhs <= rhs`` is ``rhs - lhs``."""

    __hash__ = _cached_hash

    lhs: Expr
    op: str
    rhs: Expr

    def __post_init__(self) -> None:
        if self.op not in COMPARISONS:
            raise ValueError(f"unknown comparison {self.op!r}")
        object.__setattr__(self, "lhs", as_expr(self.lhs))
        object.__setattr__(self, "rhs", as_expr(self.rhs))

    def __str__(self) -> str:
        return f"{self.lhs} {self.op} {self.rhs}"


@dataclass(frozen=True)
class Not(Formula):
    """Negation."""

    __hash__ = _cached_hash

    arg: Formula
    precedence: ClassVar[int] = 5

    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)

    def __str__(self) -> str:
        return "not " + self._child(self.arg, 5)


@dataclass(frozen=True)
class And(Formula):
    """Conjunction of two or more formulas."""

    __hash__ = _cached_hash

    args: tuple[Formula, ...]
    precedence: ClassVar[int] = 3

    def __post_init__(self) -> None:
        object.__setattr__(self, "args", tuple(self.args))
        if len(self.args) < 2:
            raise ValueError("And needs at least two operands")

    def children(self) -> tuple[Formula, ...]:
        return self.args

    def __str__(self) -> str:
        return " and ".join(self._child(a, 4) for a in self.args)


@dataclass(frozen=True)
class Or(Formula):
    """Disjunction of two or more formulas."""

    __hash__ = _cached_hash

    args: tuple[Formula, ...]
    precedence: ClassVar[int] = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "args", tuple(self.args))
        if len(self.args) < 2:
            raise ValueError("Or needs at least two operands")

    def children(self) -> tuple[Formula, ...]:
        return self.args

    def __str__(self) -> str:
        return " or ".join(self._child(a, 3) for a in self.args)


@dataclass(frozen=True)
class Implies(Formula):
    """Implication ``left implies right`` (right-associative), robustness max(-l, r)."""

    __hash__ = _cached_hash

    left: Formula
    right: Formula
    precedence: ClassVar[int] = 1

    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    def __str__(self) -> str:
        return f"{self._child(self.left, 2)} implies {self._child(self.right, 1)}"


@dataclass(frozen=True)
class Always(Formula):
    """``always[a:b] arg``: min over the samples with time in [t+a, t+b]."""

    __hash__ = _cached_hash

    arg: Formula
    a: float = 0.0
    b: float = math.inf
    precedence: ClassVar[int] = 5

    def __post_init__(self) -> None:
        a, b = _check_interval(self.a, self.b)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)

    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)

    def __str__(self) -> str:
        return f"always{_interval_text(self.a, self.b)} {self._child(self.arg, 5)}"


@dataclass(frozen=True)
class Eventually(Formula):
    """``eventually[a:b] arg``: max over the samples with time in [t+a, t+b]."""

    __hash__ = _cached_hash

    arg: Formula
    a: float = 0.0
    b: float = math.inf
    precedence: ClassVar[int] = 5

    def __post_init__(self) -> None:
        a, b = _check_interval(self.a, self.b)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)

    def children(self) -> tuple[Formula, ...]:
        return (self.arg,)

    def __str__(self) -> str:
        return f"eventually{_interval_text(self.a, self.b)} {self._child(self.arg, 5)}"


@dataclass(frozen=True)
class Until(Formula):
    """``left until[a:b] right`` with RTAMT's convention.

    Robustness at t is the max over t' in [t+a, t+b] of
    ``min(rho_right(t'), min of rho_left over [t, t'))``: the left side need not hold at
    t' itself.
    """

    __hash__ = _cached_hash

    left: Formula
    right: Formula
    a: float = 0.0
    b: float = math.inf
    precedence: ClassVar[int] = 4

    def __post_init__(self) -> None:
        a, b = _check_interval(self.a, self.b)
        object.__setattr__(self, "a", a)
        object.__setattr__(self, "b", b)

    def children(self) -> tuple[Formula, ...]:
        return (self.left, self.right)

    def __str__(self) -> str:
        return (
            f"{self._child(self.left, 5)} until{_interval_text(self.a, self.b)} {self._child(self.right, 5)}"
        )


TEMPORAL = (Always, Eventually, Until)


def conjuncts(formula: Formula) -> tuple[Formula, ...]:
    """Top-level conjuncts of ``formula`` (the formula itself when it is not an And)."""
    return formula.args if isinstance(formula, And) else (formula,)


def signals(formula: Formula) -> frozenset[str]:
    """Names of all trace columns that ``formula`` reads."""
    return frozenset(v.name for v in variables(formula))


def variables(formula: Formula) -> list[Var]:
    """Every column reference in ``formula``, in the order written (with its position)."""
    names: list[Var] = []

    def expr(e: Expr) -> None:
        if isinstance(e, Var):
            names.append(e)
        elif isinstance(e, Neg):
            expr(e.arg)
        elif isinstance(e, BinOp):
            expr(e.left)
            expr(e.right)
        elif isinstance(e, Call):
            for arg in e.args:
                expr(arg)

    def walk(f: Formula) -> None:
        if isinstance(f, Predicate):
            expr(f.lhs)
            expr(f.rhs)
        for child in f.children():
            walk(child)

    walk(formula)
    return names
