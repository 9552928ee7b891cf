"""Parser: syntax, aliases, precedence, round trip, errors, fuzzing."""

from __future__ import annotations

import contextlib
import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from payloadstl.errors import SpecError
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
    conjuncts,
    dist,
    parse,
    signals,
)

from stl_reference import formulas

X1 = Predicate(Var("x"), "<=", Const(1))
Y0 = Predicate(Var("y"), ">", Const(0))


@settings(max_examples=300, deadline=None)
@given(formulas(rtamt_safe=False))
def test_round_trip(formula):
    assert parse(str(formula)) == formula


def test_keywords_and_aliases_agree():
    assert parse("always[0:5] x <= 1") == parse("G[0,5] x <= 1") == Always(X1, 0, 5)
    assert parse("eventually[1:2] x <= 1") == parse("F[1,2](x <= 1)") == Eventually(X1, 1, 2)
    assert parse("x <= 1 until[0:3] y > 0") == parse("(x <= 1) U[0,3] (y > 0)") == Until(X1, Y0, 0, 3)
    assert parse("x <= 1 and y > 0") == parse("x <= 1 & y > 0") == And((X1, Y0))
    assert parse("x <= 1 or y > 0") == parse("x <= 1 | y > 0") == Or((X1, Y0))
    assert parse("not x <= 1") == parse("!(x <= 1)") == Not(X1)
    assert parse("x <= 1 implies y > 0") == parse("x <= 1 -> y > 0") == Implies(X1, Y0)


def test_unbounded_operators_and_inf_bound():
    assert parse("always x <= 1") == parse("always[0:inf] x <= 1") == Always(X1, 0, math.inf)


def test_g_f_u_remain_signal_names_without_interval():
    assert signals(parse("G + F <= U")) == {"G", "F", "U"}


def test_precedence():
    # unary binds tighter than until, until tighter than and, and than or, or than implies
    f = parse("not x <= 1 until[0:1] y > 0 and x <= 1 or y > 0 implies x <= 1")
    expected = Implies(Or((And((Until(Not(X1), Y0, 0, 1), X1)), Y0)), X1)
    assert f == expected
    assert parse("a <= 1 implies b <= 1 implies c <= 1") == Implies(
        parse("a <= 1"), Implies(parse("b <= 1"), parse("c <= 1"))
    )
    assert parse("always[0:1] x <= 1 and y > 0") == And((Always(X1, 0, 1), Y0))


def test_arithmetic_precedence_and_unary_minus():
    p = parse("x - -1.5 * y + 2 / z <= -(3)")
    assert p.lhs == BinOp(
        "+", BinOp("-", Var("x"), BinOp("*", Const(-1.5), Var("y"))), BinOp("/", Const(2), Var("z"))
    )
    assert p.rhs == Neg(Const(3))
    assert parse("-x <= 1").lhs == Neg(Var("x"))
    assert parse("(x + 1) * 2 <= 1").lhs == BinOp("*", BinOp("+", Var("x"), Const(1)), Const(2))


@pytest.mark.parametrize(
    "text,value",
    [("1", 1.0), ("1.5", 1.5), (".5", 0.5), ("2.", 2.0), ("1e3", 1000.0), ("1.5E-2", 0.015), ("7e+1", 70.0)],
)
def test_number_notations(text, value):
    assert parse(f"x <= {text}").rhs == Const(value)


def test_functions():
    p = parse("dist(x, y, z, 10, 10, 5) <= norminf(x, y) + abs(x) + sqrt(y) + min(x, y) + max(x, y, z)")
    assert p.lhs == dist("x", "y", "z", 10, 10, 5)
    assert signals(p) == {"x", "y", "z"}
    assert isinstance(p.rhs, BinOp)


def test_comments_and_lines():
    text = "# mission\n(x <= 1)  # first\n  and # second\n  y > 0\n"
    assert parse(text) == And((X1, Y0))


def test_parenthesised_formula_versus_arithmetic():
    assert parse("(x <= 1) and (y > 0)") == And((X1, Y0))
    assert parse("((x)) <= 1") == X1
    assert parse("((x <= 1))") == X1


def test_conjuncts_keep_parenthesised_groups():
    f = parse("(x <= 1 and y > 0) and always[0:1] x <= 1")
    assert len(conjuncts(f)) == 2
    assert conjuncts(X1) == (X1,)


def test_builders():
    f = (X1 & Y0 & X1) | ~Y0
    assert f == Or((And((X1, Y0, X1)), Not(Y0)))
    assert X1.always(0, 2).until(Y0, 1, 3) == Until(Always(X1, 0, 2), Y0, 1, 3)
    assert X1.implies(Y0) == Implies(X1, Y0)
    assert X1.eventually(1, 2) == Eventually(X1, 1.0, 2.0)
    # nested conjunction built explicitly keeps its structure through text
    nested = And((And((X1, Y0)), X1))
    assert str(nested) == "(x <= 1 and y > 0) and x <= 1"
    assert parse(str(nested)) == nested


def test_immutable_hashable_comparable():
    f = parse("always[0:1] x <= 1")
    with pytest.raises(dataclasses.FrozenInstanceError):
        f.a = 2.0  # type: ignore[misc]
    assert hash(f) == hash(parse("G[0,1](x<=1)"))
    assert {f: 1}[parse("always[0:1](x <= 1)")] == 1
    assert f != parse("always[0:2] x <= 1")


def test_invalid_nodes_rejected():
    with pytest.raises(ValueError):
        Always(X1, 2, 1)
    with pytest.raises(ValueError):
        Call("dist", (Var("x"),))
    with pytest.raises(ValueError):
        Const(math.nan)


def _error(text: str) -> str:
    with pytest.raises(SpecError) as info:
        parse(text)
    return str(info.value)


def test_error_shows_line_column_caret_and_expectation():
    msg = _error("always[0:5] (x <= 1 and )")
    lines = msg.split("\n")
    assert lines[0].startswith("line 1, column 25: expected")
    assert lines[1] == "  always[0:5] (x <= 1 and )"
    assert lines[2].index("^") == lines[1].index(")", 20)


def test_error_on_second_line_with_origin():
    with pytest.raises(SpecError) as info:
        parse("x <= 1 and\n  y >> 2", origin="mission.stl")
    first = str(info.value).split("\n")[0]
    assert first.startswith("mission.stl:2:6:")
    assert info.value.line == 2 and info.value.column == 6


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("", "expected a formula"),
        ("x", "expected a comparison"),
        ("x <= 1 and", "found end of input"),
        ("always[3:1] x <= 1", "lower bound above"),
        ("always[0 1] x <= 1", "':' or ','"),
        ("always[0:1 x <= 1", "']'"),
        ("always[-1:1] x <= 1", "non-negative number"),
        ("x <= 1 $", "unexpected character '$'"),
        ("dist(x, 1, 2) <= 1", "even number"),
        ("sqrt(x, y) <= 1", "one argument"),
        ("(x <= 1", "')'"),
        ("x <= 1)", "end of input"),
        ("and <= 1", "expected"),
    ],
)
def test_error_messages(text, fragment):
    assert fragment in _error(text)


TOKENS = [
    "x",
    "y",
    "1",
    "-",
    "+",
    "*",
    "/",
    "(",
    ")",
    "[",
    "]",
    ":",
    ",",
    "<=",
    "<",
    ">=",
    ">",
    "==",
    "and",
    "or",
    "not",
    "implies",
    "always",
    "eventually",
    "until",
    "G",
    "F",
    "U",
    "abs",
    "dist",
    "sqrt",
    "inf",
    "&",
    "|",
    "!",
    "->",
    "#",
    "\n",
    "2.5e3",
    ".",
]


@settings(max_examples=500, deadline=None)
@given(st.lists(st.sampled_from(TOKENS), max_size=25))
def test_fuzz_token_sequences_only_raise_spec_error(tokens):
    with contextlib.suppress(SpecError):
        parse(" ".join(tokens))


@settings(max_examples=500, deadline=None)
@given(st.text(max_size=40))
def test_fuzz_random_text_only_raises_spec_error(text):
    with contextlib.suppress(SpecError):
        parse(text)


def test_deep_nesting_is_an_error_not_a_crash():
    with pytest.raises(SpecError):
        parse("(" * 2000 + "x <= 1" + ")" * 2000)
    assert parse("not " * 50 + "x <= 1") is not None


def test_generic_fold_and_map_children():
    from payloadstl.stl.syntax import Const, Predicate, fold

    f = parse("always[0:5](x <= 1 and eventually[1:2](y >= 2)) or not z < 3")
    assert fold(f, lambda n, ds: 1 + max(ds, default=0)) == 5
    assert f.map_children(lambda c: c) == f

    def shift(e):  # every constant + 1, through expressions
        e = e.map_children(shift)
        return Const(e.value + 1) if isinstance(e, Const) else e

    def bump(g):
        g = g.map_children(bump)
        return Predicate(shift(g.lhs), g.op, shift(g.rhs)) if isinstance(g, Predicate) else g

    assert str(bump(f)) == str(parse("always[0:5](x <= 2 and eventually[1:2](y >= 3)) or not z < 4"))
    assert fold(parse("dist(x, y, z, 1, 2, 3) <= 1").lhs, lambda n, cs: 1 + sum(cs)) == 7


def test_function_table_is_the_one_source():
    from payloadstl.stl.functions import FUNCTIONS
    from payloadstl.stl.rtamt_bridge import rtamt_expr

    for name, fn in FUNCTIONS.items():
        args = ", ".join(["x", "y"] if fn.arity_ok(2) else ["x"])
        e = parse(f"{name}({args}) <= 1").lhs
        assert rtamt_expr(e)  # every function translates
        bad = next((n for n in (1, 2, 3) if not fn.arity_ok(n)), None)
        if bad is not None:  # the parser's message is the table's arity text
            with pytest.raises(SpecError, match=fn.arity.split()[0]):
                parse(f"{name}({', '.join(['x'] * bad)}) <= 1")
