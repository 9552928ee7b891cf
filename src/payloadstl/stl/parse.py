"""Text to STL formula.

Syntax (RTAMT's keywords plus aliases), lowest precedence first::

    formula    := or ('implies' | '->') formula           # right-associative
    or         := and (('or' | '|') and)*
    and        := until (('and' | '&') until)*
    until      := unary (('until' | 'U') interval? unary)*  # left-associative
    unary      := ('not' | '!') unary
                | ('always' | 'G') interval? unary
                | ('eventually' | 'F') interval? unary
                | '(' formula ')' | predicate
    interval   := '[' number (':' | ',') (number | 'inf') ']'
    predicate  := arith ('<=' | '<' | '>=' | '>' | '==' | '!=') arith
    arith      := term (('+' | '-') term)*
    term       := factor (('*' | '/') factor)*
    factor     := '-' factor | number | name | func '(' arith (',' arith)* ')' | '(' arith ')'

``G``, ``F`` and ``U`` are operators only when an interval follows (``G[0,5]``), so they
remain usable as signal names. A temporal operator without interval means ``[0:inf]``.
``#`` starts a comment that runs to the end of the line.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

from payloadstl.errors import SpecError
from payloadstl.stl.syntax import (
    COMPARISONS,
    FUNCTIONS,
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
)

KEYWORDS = frozenset({"always", "eventually", "until", "and", "or", "not", "implies"})

#: Deepest nesting accepted (operators inside operators, chains of + or until included);
#: every later stage (printing, hashing, monitoring, compiling) is safe below it.
MAX_DEPTH = 100

_TOKEN_RE = re.compile(
    r"""
    (?P<ws>[ \t\r\n]+|\#[^\n]*)
  | (?P<number>(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?)
  | (?P<name>[A-Za-z_][A-Za-z_0-9.]*)
  | (?P<op><=|>=|==|!=|->|[<>+\-*/()\[\],:&|!])
    """,
    re.VERBOSE,
)


@dataclass(frozen=True)
class Token:
    """One lexical token: ``kind`` in {number, name, op, end}, its text and position."""

    kind: str
    text: str
    offset: int
    line: int
    column: int

    def describe(self) -> str:
        return "end of input" if self.kind == "end" else repr(self.text)


def _error(source: str, origin: str, token: Token, message: str) -> SpecError:
    lines = source.split("\n")
    line_text = lines[token.line - 1] if token.line - 1 < len(lines) else ""
    where = (
        f"{origin}:{token.line}:{token.column}" if origin else (f"line {token.line}, column {token.column}")
    )
    caret = " " * (token.column - 1) + "^" * max(1, len(token.text))
    err = SpecError(f"{where}: {message}\n  {line_text}\n  {caret}")
    err.line = token.line  # type: ignore[attr-defined]
    err.column = token.column  # type: ignore[attr-defined]
    return err


def unknown_signal_error(source: str, origin: str, var: Var, known: Sequence[str]) -> SpecError:
    """The error of a spec that reads a column the trace it is judged on does not have: where
    (with the caret, from ``var.pos``), and the nearest known names."""
    import difflib

    near = difflib.get_close_matches(var.name, known, n=3, cutoff=0.5)
    hint = f"; did you mean {' or '.join(repr(n) for n in near)}?" if near else ""
    message = f"unknown signal {var.name!r}{hint} (a flight records {', '.join(known)})"
    if var.pos is None:
        return SpecError(f"{origin}: {message}" if origin else message)
    line, column = var.pos
    return _error(source, origin, Token("name", var.name, 0, line, column), message)


def tokenize(source: str, origin: str = "") -> list[Token]:
    """Split ``source`` into tokens; raises :class:`SpecError` on an unknown character."""
    tokens: list[Token] = []
    pos, line, line_start = 0, 1, 0
    n = len(source)
    while pos < n:
        m = _TOKEN_RE.match(source, pos)
        if m is None:
            bad = Token("op", source[pos], pos, line, pos - line_start + 1)
            raise _error(source, origin, bad, f"unexpected character {source[pos]!r}")
        kind = m.lastgroup or "ws"
        text = m.group()
        if kind != "ws":
            tokens.append(Token(kind, text, pos, line, pos - line_start + 1))
        newlines = text.count("\n")
        if newlines:
            line += newlines
            line_start = pos + text.rfind("\n") + 1
        pos = m.end()
    tokens.append(Token("end", "", n, line, n - line_start + 1))
    return tokens


class _Parser:
    def __init__(self, source: str, origin: str) -> None:
        self.source = source
        self.origin = origin
        self.tokens = tokenize(source, origin)
        self.i = 0
        self.furthest: SpecError | None = None
        self.furthest_index = -1
        self.depth = 0

    # -- helpers -----------------------------------------------------------------------
    @property
    def tok(self) -> Token:
        return self.tokens[self.i]

    def peek(self, k: int = 1) -> Token:
        return self.tokens[min(self.i + k, len(self.tokens) - 1)]

    def fail(self, expected: str, token: Token | None = None) -> SpecError:
        token = token or self.tok
        index = self.tokens.index(token) if token is not self.tok else self.i
        err = _error(self.source, self.origin, token, f"expected {expected}, found {token.describe()}")
        if index > self.furthest_index:
            self.furthest, self.furthest_index = err, index
        return err

    def enter(self) -> None:
        """One level deeper (unary operator, parenthesis, unary minus); refuses past MAX_DEPTH."""
        self.depth += 1
        if self.depth > MAX_DEPTH:
            message = f"formula nested too deeply (more than {MAX_DEPTH} levels)"
            raise _error(self.source, self.origin, self.tok, message)

    def number(self, token: Token, sign: float = 1.0) -> float:
        """The value of a number token; refuses one beyond the float range."""
        value = sign * float(token.text)
        if not math.isfinite(value):
            raise _error(
                self.source, self.origin, token, f"number {token.text} is out of range (at most 1.8e308)"
            )
        return value

    def at(self, *texts: str) -> bool:
        t = self.tok
        return t.kind in ("op", "name") and t.text in texts

    def at_temporal(self, keyword: str, alias: str) -> bool:
        t = self.tok
        if t.kind != "name":
            return False
        if t.text == keyword:
            return True
        return t.text == alias and self.peek().text == "["

    def expect(self, text: str, what: str | None = None) -> Token:
        if self.tok.text != text or self.tok.kind not in ("op", "name"):
            raise self.fail(what or repr(text))
        token = self.tok
        self.i += 1
        return token

    # -- formulas ----------------------------------------------------------------------
    def parse(self) -> Formula:
        try:
            formula = self.formula()
            if self.tok.kind != "end":
                raise self.fail("an operator ('and', 'or', 'implies', 'until') or end of input")
        except SpecError as err:
            raise (self.furthest or err) from None
        return formula

    def formula(self) -> Formula:
        left = self.disjunction()
        if self.at("implies", "->"):
            self.i += 1
            return Implies(left, self.formula())
        return left

    def disjunction(self) -> Formula:
        args = [self.conjunction()]
        while self.at("or", "|"):
            self.i += 1
            args.append(self.conjunction())
        return args[0] if len(args) == 1 else Or(tuple(args))

    def conjunction(self) -> Formula:
        args = [self.until()]
        while self.at("and", "&"):
            self.i += 1
            args.append(self.until())
        return args[0] if len(args) == 1 else And(tuple(args))

    def until(self) -> Formula:
        left = self.unary()
        while self.at_temporal("until", "U"):
            self.i += 1
            a, b = self.interval_opt()
            left = Until(left, self.unary(), a, b)
        return left

    def unary(self) -> Formula:
        self.enter()
        try:
            if self.at("not", "!"):
                self.i += 1
                return Not(self.unary())
            if self.at_temporal("always", "G"):
                self.i += 1
                a, b = self.interval_opt()
                return Always(self.unary(), a, b)
            if self.at_temporal("eventually", "F"):
                self.i += 1
                a, b = self.interval_opt()
                return Eventually(self.unary(), a, b)
            return self.primary()
        finally:
            self.depth -= 1

    def primary(self) -> Formula:
        start = self.i
        try:
            return self.predicate()
        except SpecError:
            if self.tokens[start].text != "(":
                raise
            self.i = start
        self.expect("(")
        inner = self.formula()
        self.expect(")", "')' to close the parenthesis")
        return inner

    def interval_opt(self) -> tuple[float, float]:
        if not self.at("["):
            return 0.0, math.inf
        open_tok = self.expect("[")
        a = self.bound(allow_inf=False)
        if not self.at(":", ","):
            raise self.fail("':' or ',' between the interval bounds")
        self.i += 1
        b = self.bound(allow_inf=True)
        self.expect("]", "']' to close the interval")
        if b < a:
            raise _error(
                self.source,
                self.origin,
                open_tok,
                f"interval [{a:g}:{b:g}] has its lower bound above its upper bound",
            )
        return a, b

    def bound(self, allow_inf: bool) -> float:
        t = self.tok
        if t.kind == "number":
            self.i += 1
            return self.number(t)
        if allow_inf and t.kind == "name" and t.text == "inf":
            self.i += 1
            return math.inf
        raise self.fail("a non-negative number" + (" or 'inf'" if allow_inf else ""))

    def predicate(self) -> Formula:
        lhs = self.arith()
        if self.tok.kind == "op" and self.tok.text in COMPARISONS:
            op = self.tok.text
            self.i += 1
            return Predicate(lhs, op, self.arith())
        raise self.fail("a comparison (<=, <, >=, >, ==, !=)")

    # -- arithmetic --------------------------------------------------------------------
    def arith(self) -> Expr:
        left = self.term()
        while self.tok.kind == "op" and self.tok.text in ("+", "-"):
            op = self.tok.text
            self.i += 1
            left = BinOp(op, left, self.term())
        return left

    def term(self) -> Expr:
        left = self.factor()
        while self.tok.kind == "op" and self.tok.text in ("*", "/"):
            op_tok = self.tok
            self.i += 1
            right = self.factor()
            if op_tok.text == "/" and isinstance(right, Const) and right.value == 0.0:
                raise _error(self.source, self.origin, op_tok, "division by the constant 0")
            left = BinOp(op_tok.text, left, right)
        return left

    def factor(self) -> Expr:
        t = self.tok
        if t.kind == "op" and t.text == "-":
            self.i += 1
            if self.tok.kind == "number":
                value = self.number(self.tok, -1.0)
                self.i += 1
                return Const(value)
            self.enter()
            try:
                return Neg(self.factor())
            finally:
                self.depth -= 1
        if t.kind == "number":
            self.i += 1
            return Const(self.number(t))
        if t.kind == "name" and t.text in FUNCTIONS and self.peek().text == "(":
            return self.call()
        if t.kind == "name" and t.text not in KEYWORDS:
            self.i += 1
            return Var(t.text, (t.line, t.column))
        if t.kind == "op" and t.text == "(":
            self.i += 1
            self.enter()
            try:
                inner = self.arith()
            finally:
                self.depth -= 1
            self.expect(")", "')' to close the parenthesis")
            return inner
        raise self.fail("a number, a signal name, a function or '('")

    def call(self) -> Expr:
        name_tok = self.tok
        self.i += 1
        self.expect("(")
        args = [self.arith()]
        while self.at(","):
            self.i += 1
            args.append(self.arith())
        self.expect(")", "',' or ')' in the argument list")
        try:
            return Call(name_tok.text, tuple(args))
        except ValueError as exc:
            raise _error(self.source, self.origin, name_tok, str(exc)) from None


def parse(text: str, origin: str = "") -> Formula:
    """Parse STL text into a :class:`~payloadstl.stl.syntax.Formula`.

    Parameters
    ----------
    text : str
        The specification; may span several lines and hold ``#`` comments.
    origin : str, optional
        File name shown in error messages.

    Raises
    ------
    SpecError
        With line, column, the offending line, a caret under the token and what was
        expected.
    """
    if not isinstance(text, str):
        raise SpecError(f"a specification must be text, got {type(text).__name__}")
    tokens_probe = tokenize(text, origin)
    if len(tokens_probe) == 1:
        raise _error(text, origin, tokens_probe[0], "expected a formula, found end of input")
    try:
        formula = _Parser(text, origin).parse()
    except RecursionError:
        raise SpecError(
            f"{origin or 'spec'}: formula nested too deeply (more than {MAX_DEPTH} levels)"
        ) from None
    depth = tree_depth(formula)
    if depth > MAX_DEPTH:
        raise SpecError(
            f"{origin or 'spec'}: formula nested too deeply ({depth} levels, at most {MAX_DEPTH}; "
            "a long chain of '+' or 'until' nests one level per operator)"
        )
    return formula


def tree_depth(node: Formula | Expr) -> int:
    """Depth of a syntax tree (formulas and their expressions), computed without recursion."""
    deepest = 0
    stack: list[tuple[Formula | Expr, int]] = [(node, 1)]
    while stack:
        item, d = stack.pop()
        deepest = max(deepest, d)
        kids: tuple[Formula | Expr, ...] = item.children()
        if isinstance(item, Predicate):
            kids = (item.lhs, item.rhs)
        stack.extend((k, d + 1) for k in kids)
    return deepest


def parse_file(path: str) -> Formula:
    """Parse the STL specification stored in the file ``path``."""
    try:
        with open(path, encoding="utf-8") as handle:
            text = handle.read()
    except OSError as exc:
        raise SpecError(f"cannot read spec file {path}: {exc.strerror}") from None
    except UnicodeDecodeError as exc:
        raise SpecError(f"spec file {path} is not UTF-8 text (byte {exc.start}: {exc.reason})") from None
    return parse(text, origin=str(path))
