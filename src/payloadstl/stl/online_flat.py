"""The online monitor compiled, for flat formulas: O(1) time and memory per sample.

A formula is *flat* when no temporal operator lies inside another: a Boolean combination
(``not``, ``and``, ``or``, ``implies``) of state formulas and of ``always``/``eventually``/
``until`` windows over state formulas (every mission the compiler writes, the delivery
spec among them). The root's value at the first sample then needs, per window, one running
aggregate over the samples in it (``until``: the best value so far and the running minimum
of its left side), and its interval only those: nothing of the past is kept.

The formula is compiled once into arrays (:class:`FlatProgram`): a postfix program over the
sample's signals (each predicate's value, then each state formula's from them), a table of
the windows ("leaves"), and a postfix program combining the leaves' intervals into each
top-level conjunct's. :func:`flat_step` runs them for one sample (numba-compiled when numba
is installed, else the same code in Python). The tree monitor in :mod:`payloadstl.stl.online`
is the reference: the two agree on every formula and trace (``tests/stl/test_online.py``).

Window edges use the tolerance at the sample's arrival (``1e-9 * max(1, |t|, |t0|)``), as
the tree monitor does when it closes a window.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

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
)

# signal program: pushes floats, PRED stores a predicate, STATE a state formula
VAR, CONST, NEG, ADD, SUB, MUL, DIV, ABS, SQRT, MIN, MAX, DIST, NORMINF, IMPLIES, PRED, LOADP, STATE = range(
    17
)
# leaf kinds
LEAF_STATE, LEAF_ALWAYS, LEAF_EVENTUALLY, LEAF_UNTIL = range(4)
# interval program: LEAF pushes a leaf's (lo, hi); NEG, MIN, MAX, IMPLIES as above; CONJ stores
LEAF, CONJ = 20, 21

_CALLS = {"abs": ABS, "sqrt": SQRT, "min": MIN, "max": MAX, "dist": DIST, "norminf": NORMINF}
_TEMPORAL = (Always, Eventually, Until)
_BOOLEAN = (Not, And, Or, Implies)


def _is_state(f: Formula) -> bool:
    return not any(isinstance(g, _TEMPORAL) for g in _walk(f))


def _walk(f: Formula) -> list[Formula]:
    out = [f]
    for c in f.children():
        out.extend(_walk(c))
    return out


def is_flat(f: Formula) -> bool:
    """True when no temporal operator of ``f`` lies inside another (see module docstring)."""
    if _is_state(f):
        return True
    if isinstance(f, _BOOLEAN):
        return all(is_flat(c) for c in f.children())
    if isinstance(f, _TEMPORAL):
        return all(_is_state(c) for c in f.children())
    return False


# One compiled call per step (numba): split, each part is typed and compiled on its own and
# called across a dispatcher boundary; kept whole on purpose (docs/architecture.md, Kernels).
@dataclass(frozen=True)
class FlatProgram:
    """A flat formula compiled to arrays (see module docstring).

    ``code`` (n, 2) int64 (op, argument) over the signals; ``consts`` its constants;
    ``predicates`` the predicate of each PRED slot (to name one that is undefined);
    ``leaves`` (L, 3) int64 (kind, state slot of the argument or of until's left side,
    state slot of until's right side); ``windows`` (L, 2) the windows [a, b] (s);
    ``icode`` (m, 2) int64 the interval program; ``n_states``, ``n_conjuncts``.
    """

    code: np.ndarray
    consts: np.ndarray
    predicates: tuple[Predicate, ...]
    n_states: int
    leaves: np.ndarray
    windows: np.ndarray
    icode: np.ndarray
    n_conjuncts: int


class _FlatCompiler:
    """The postfix programs of one flat formula (:func:`compile_flat`), built up by its methods."""

    def __init__(self, signals: tuple[str, ...]) -> None:
        self.index = {name: k for k, name in enumerate(signals)}
        self.code: list[tuple[int, int]] = []
        self.consts: list[float] = []
        self.preds: dict[Predicate, int] = {}
        self.states: dict[Formula, int] = {}
        self.leaves: list[tuple[int, int, int]] = []
        self.windows: list[tuple[float, float]] = []
        self.leaf_of: dict[Formula, int] = {}
        self.icode: list[tuple[int, int]] = []

    def expr(self, e: Expr) -> None:
        code = self.code
        if isinstance(e, Var):
            code.append((VAR, self.index[e.name]))
        elif isinstance(e, Const):
            self.consts.append(float(e.value))
            code.append((CONST, len(self.consts) - 1))
        elif isinstance(e, Neg):
            self.expr(e.arg)
            code.append((NEG, 0))
        elif isinstance(e, BinOp):
            self.expr(e.left)
            self.expr(e.right)
            code.append(({"+": ADD, "-": SUB, "*": MUL, "/": DIV}[e.op], 0))
        elif isinstance(e, Call):
            if e.name not in _CALLS:
                raise ValueError(f"function {e.name!r} has no compiled form")
            for a in e.args:
                self.expr(a)
            code.append((_CALLS[e.name], len(e.args)))
        else:
            raise TypeError(f"not an expression: {e!r}")

    def predicate(self, p: Predicate) -> int:
        preds, code = self.preds, self.code
        if p not in preds:
            if p.op in ("<=", "<"):
                self.expr(p.rhs)
                self.expr(p.lhs)
                code.append((SUB, 0))
            elif p.op in (">=", ">"):
                self.expr(p.lhs)
                self.expr(p.rhs)
                code.append((SUB, 0))
            else:  # == : -|l - r|, != : |l - r|
                self.expr(p.lhs)
                self.expr(p.rhs)
                code.append((SUB, 0))
                code.append((ABS, 1))
                if p.op == "==":
                    code.append((NEG, 0))
            preds[p] = len(preds)
            code.append((PRED, preds[p]))
        return preds[p]

    def connective(self, f: Formula, out: list, atom: Callable[[Formula], bool]) -> None:
        """Postfix code of the Boolean connectives over ``f`` into ``out``; ``atom(g)`` emits an
        operand (True) or declines (False: ``g`` must be a connective)."""
        if atom(f):
            return
        if isinstance(f, Not):
            self.connective(f.arg, out, atom)
            out.append((NEG, 0))
        elif isinstance(f, And | Or):
            for c in f.args:
                self.connective(c, out, atom)
            out.append((MIN if isinstance(f, And) else MAX, len(f.args)))
        elif isinstance(f, Implies):
            self.connective(f.left, out, atom)
            self.connective(f.right, out, atom)
            out.append((IMPLIES, 0))
        else:  # pragma: no cover - is_flat checked
            raise TypeError(f"not a flat formula: {f!r}")

    def stored_predicate(self, f: Formula) -> bool:
        """A state formula's operand: a stored predicate."""
        if isinstance(f, Predicate):
            self.code.append((LOADP, self.predicate(f)))
            return True
        return False

    def state(self, f: Formula) -> int:
        """The state slot of a state formula (its value from stored predicates)."""
        if f not in self.states:
            for p in _walk(f):  # predicates first: a state program only loads them
                if isinstance(p, Predicate):
                    self.predicate(p)
            self.connective(f, self.code, self.stored_predicate)
            self.states[f] = len(self.states)
            self.code.append((STATE, self.states[f]))
        return self.states[f]

    def leaf(self, f: Formula) -> int:
        if f not in self.leaf_of:
            if _is_state(f):
                row, ab = (LEAF_STATE, self.state(f), -1), (0.0, 0.0)
            elif isinstance(f, Until):
                row, ab = (LEAF_UNTIL, self.state(f.left), self.state(f.right)), (float(f.a), float(f.b))
            elif isinstance(f, Always | Eventually):
                kind = LEAF_ALWAYS if isinstance(f, Always) else LEAF_EVENTUALLY
                row, ab = (kind, self.state(f.arg), -1), (float(f.a), float(f.b))
            else:  # pragma: no cover - is_flat checked
                raise TypeError(f"not a flat leaf: {f!r}")
            self.leaf_of[f] = len(self.leaves)
            self.leaves.append(row)
            self.windows.append(ab)
        return self.leaf_of[f]

    def leaf_operand(self, f: Formula) -> bool:
        """An interval program's operand: a leaf's interval."""
        if _is_state(f) or isinstance(f, _TEMPORAL):
            self.icode.append((LEAF, self.leaf(f)))
            return True
        return False

    def interval(self, f: Formula) -> None:
        self.connective(f, self.icode, self.leaf_operand)


def compile_flat(formula: Formula, signals: tuple[str, ...], conjuncts: tuple[Formula, ...]) -> FlatProgram:
    """Compile a flat ``formula`` whose top-level conjuncts are ``conjuncts`` (the root's
    value is their minimum) over ``signals`` (the order of a sample's values).

    Raises
    ------
    ValueError
        When the formula is not flat, or uses a function the compiled monitor lacks.
    """
    if not is_flat(formula):
        raise ValueError(f"not a flat formula (a temporal operator inside another): {formula}")
    c = _FlatCompiler(signals)
    for k, conj in enumerate(conjuncts):
        c.interval(conj)
        c.icode.append((CONJ, k))
    return FlatProgram(
        np.array(c.code, dtype=np.int64).reshape(-1, 2),
        np.array([*c.consts, 0.0], dtype=float),
        tuple(c.preds),
        len(c.states),
        np.array(c.leaves, dtype=np.int64).reshape(-1, 3),
        np.array(c.windows, dtype=float).reshape(-1, 2),
        np.array(c.icode, dtype=np.int64).reshape(-1, 2),
        len(conjuncts),
    )


# offsets in the packed integer array (the header): counts, then where each part starts
N_CODE, N_LEAVES, N_ICODE, N_CONJ, O_CODE, O_LEAVES, O_ICODE = range(7)
O_CONSTS, O_WINDOWS, O_PREDS, O_STATES, O_ACC, O_G, O_STACK, O_OUT, O_SIG = range(7, 16)
HEADER = 16


def flat_step(t: float, ended: bool, ints: np.ndarray, fl: np.ndarray) -> int:  # noqa: PLR0915
    """Take the sample in ``fl`` (or end the trace, ``ended``) and write the intervals.

    ``ints`` holds the header (offsets, see ``HEADER``), the signal program, the leaf table
    and the interval program; ``fl`` the constants, the windows, scratch for the predicates'
    and state formulas' values at this sample, per leaf (aggregate, running minimum of until's
    left side, closed), [first time, samples seen], the stack, the output ((conjuncts + 1)
    x (lo, hi), the root's last) and the sample's signal values. Returns -1, or the slot of a
    predicate whose value is not finite (then nothing is updated).
    """
    inf = math.inf
    oc, ol, oi = ints[O_CODE], ints[O_LEAVES], ints[O_ICODE]
    ok, ow, op_, os_ = ints[O_CONSTS], ints[O_WINDOWS], ints[O_PREDS], ints[O_STATES]
    oa, og, st, oo, osig = ints[O_ACC], ints[O_G], ints[O_STACK], ints[O_OUT], ints[O_SIG]
    n_leaves = ints[N_LEAVES]
    if not ended:
        sp = st
        for k in range(ints[N_CODE]):
            op = ints[oc + 2 * k]
            arg = ints[oc + 2 * k + 1]
            if op == VAR:
                fl[sp] = fl[osig + arg]
                sp += 1
            elif op == CONST:
                fl[sp] = fl[ok + arg]
                sp += 1
            elif op == NEG:
                fl[sp - 1] = -fl[sp - 1]
            elif op == ADD:
                sp -= 1
                fl[sp - 1] = fl[sp - 1] + fl[sp]
            elif op == SUB:
                sp -= 1
                fl[sp - 1] = fl[sp - 1] - fl[sp]
            elif op == MUL:
                sp -= 1
                fl[sp - 1] = fl[sp - 1] * fl[sp]
            elif op == DIV:
                sp -= 1
                d = fl[sp]
                fl[sp - 1] = fl[sp - 1] / d if d != 0.0 else math.nan
            elif op == ABS:
                fl[sp - 1] = abs(fl[sp - 1])
            elif op == SQRT:
                v = fl[sp - 1]
                fl[sp - 1] = math.sqrt(v) if v >= 0.0 else math.nan
            elif op == MIN or op == MAX:  # noqa: SIM109 - as Python's min/max: the first, replaced when beaten
                v = fl[sp - arg]
                for j in range(sp - arg + 1, sp):
                    w = fl[j]
                    if op == MIN:  # noqa: SIM108
                        v = w if w < v else v
                    else:
                        v = w if w > v else v
                sp -= arg
                fl[sp] = v
                sp += 1
            elif op == DIST:
                half = arg // 2
                base = sp - arg
                total = 0.0
                for j in range(half):
                    d = fl[base + j] - fl[base + half + j]
                    total += d * d
                fl[base] = math.sqrt(total)
                sp = base + 1
            elif op == NORMINF:
                v = abs(fl[sp - arg])
                for j in range(sp - arg + 1, sp):
                    w = abs(fl[j])
                    v = w if w > v else v
                sp -= arg
                fl[sp] = v
                sp += 1
            elif op == IMPLIES:
                sp -= 1
                a = -fl[sp - 1]
                b = fl[sp]
                fl[sp - 1] = a if a > b else b
            elif op == PRED:
                sp -= 1
                v = fl[sp]
                if v - v != 0.0:  # nan or inf
                    return arg
                fl[op_ + arg] = v
            elif op == LOADP:
                fl[sp] = fl[op_ + arg]
                sp += 1
            elif op == STATE:
                sp -= 1
                fl[os_ + arg] = fl[sp]
        n = fl[og + 1]
        if n == 0.0:
            fl[og] = t
        fl[og + 1] = n + 1.0
        t0 = fl[og]
        tol = 1e-9 * max(1.0, abs(t), abs(t0))
        for i in range(n_leaves):
            a_i = oa + 3 * i
            if fl[a_i + 2] != 0.0:
                continue
            kind = ints[ol + 3 * i]
            v = fl[os_ + ints[ol + 3 * i + 1]]
            if kind == LEAF_STATE:
                fl[a_i] = v
                fl[a_i + 2] = 1.0
                continue
            start = t0 + fl[ow + 2 * i] - tol
            end = t0 + fl[ow + 2 * i + 1] + tol
            if start <= t <= end:
                if kind == LEAF_ALWAYS:
                    fl[a_i] = min(fl[a_i], v)
                elif kind == LEAF_EVENTUALLY:
                    fl[a_i] = max(fl[a_i], v)
                else:  # until: psi here, phi over every sample before it
                    fl[a_i] = max(fl[a_i], min(fl[os_ + ints[ol + 3 * i + 2]], fl[a_i + 1]))
            if kind == LEAF_UNTIL and t <= end:
                fl[a_i + 1] = min(fl[a_i + 1], v)
            if t >= end - 2.0 * tol:  # no sample inside the window can come any more
                fl[a_i + 2] = 1.0
    else:
        for i in range(n_leaves):
            fl[oa + 3 * i + 2] = 1.0
    # the leaves' intervals, combined into each conjunct's: (lo, hi) pairs on the stack
    sp = st
    for k in range(ints[N_ICODE]):
        op = ints[oi + 2 * k]
        arg = ints[oi + 2 * k + 1]
        if op == LEAF:
            a_i = oa + 3 * arg
            lo = hi = fl[a_i]
            if fl[a_i + 2] == 0.0:
                kind = ints[ol + 3 * arg]
                if kind == LEAF_ALWAYS:
                    lo = -inf
                elif kind == LEAF_EVENTUALLY:
                    hi = inf
                elif kind == LEAF_UNTIL:
                    hi = max(lo, fl[a_i + 1])
                else:
                    lo, hi = -inf, inf
            fl[sp] = lo
            fl[sp + 1] = hi
            sp += 2
        elif op == NEG:
            lo = fl[sp - 2]
            fl[sp - 2] = -fl[sp - 1]
            fl[sp - 1] = -lo
        elif op == MIN or op == MAX:  # noqa: SIM109
            lo = fl[sp - 2]
            hi = fl[sp - 1]
            for j in range(sp - 2 * arg, sp - 2, 2):
                if op == MIN:
                    lo = min(lo, fl[j])
                    hi = min(hi, fl[j + 1])
                else:
                    lo = max(lo, fl[j])
                    hi = max(hi, fl[j + 1])
            sp -= 2 * arg
            fl[sp] = lo
            fl[sp + 1] = hi
            sp += 2
        elif op == IMPLIES:
            sp -= 2
            alo, ahi = fl[sp - 2], fl[sp - 1]
            blo, bhi = fl[sp], fl[sp + 1]
            fl[sp - 2] = max(-ahi, blo)
            fl[sp - 1] = max(-alo, bhi)
        elif op == CONJ:
            sp -= 2
            fl[oo + 2 * arg] = fl[sp]
            fl[oo + 2 * arg + 1] = fl[sp + 1]
    n_conj = ints[N_CONJ]  # the root: the conjuncts' minimum
    lo = hi = inf
    for c in range(n_conj):
        lo = min(lo, fl[oo + 2 * c])
        hi = min(hi, fl[oo + 2 * c + 1])
    fl[oo + 2 * n_conj] = lo
    fl[oo + 2 * n_conj + 1] = hi
    return -1


def flat_run(
    ts: np.ndarray, vals: np.ndarray, ints: np.ndarray, fl: np.ndarray, sig: int, root: int,
    lo: np.ndarray, hi: np.ndarray,
) -> int:  # fmt: skip
    """:func:`flat_step` over the samples ``ts`` (n,), ``vals`` (n, signals): the root's interval
    after each into ``lo``, ``hi``; returns n, or the index of the first sample at which a
    predicate is undefined (that sample and those after it are not taken)."""
    n, m = vals.shape
    for i in range(n):
        for j in range(m):
            fl[sig + j] = vals[i, j]
        if flat_step(ts[i], False, ints, fl) >= 0:
            return i
        lo[i] = fl[root]
        hi[i] = fl[root + 1]
    return n


try:  # numba compiles the kernel when installed (the stl package stands alone: no payloadstl.jit here)
    from numba import njit

    COMPILED = True
    flat_step = njit(cache=True)(flat_step)
    flat_run = njit(cache=True)(flat_run)
except ImportError:  # pragma: no cover - exercised on machines without numba
    COMPILED = False


class FlatEngine:
    """The state of one compiled monitor: :func:`flat_step` over a packed :class:`FlatProgram`.

    Write a sample's values at ``fl[sig:sig + n]``, call :meth:`step`, read the intervals
    at ``fl[out:out + 2 * (conjuncts + 1)]`` (pairs (lo, hi), the root's last).
    """

    def __init__(self, program: FlatProgram, n_signals: int) -> None:
        self.program = p = program
        n_leaves = p.leaves.shape[0]
        acc = np.zeros((n_leaves, 3))
        for i in range(n_leaves):  # the identity of each aggregate; until's running min from +inf
            acc[i, 0] = math.inf if p.leaves[i, 0] == LEAF_ALWAYS else -math.inf
            acc[i, 1] = math.inf
        stack = 2 * (p.code.shape[0] + p.icode.shape[0] + 2)
        parts = [p.consts, p.windows.ravel(), np.zeros(max(1, len(p.predicates))),
                 np.zeros(max(1, p.n_states)), acc.ravel(), np.zeros(2), np.zeros(stack),
                 np.zeros(2 * (p.n_conjuncts + 1)), np.zeros(max(1, n_signals))]  # fmt: skip
        starts = np.cumsum([0, *(len(x) for x in parts)])[:-1]
        self.fl = np.concatenate(parts)
        ints = [p.code.ravel(), p.leaves.ravel(), p.icode.ravel()]
        o_code = HEADER
        o_leaves = o_code + ints[0].size
        o_icode = o_leaves + ints[1].size
        header = [p.code.shape[0], n_leaves, p.icode.shape[0], p.n_conjuncts, o_code, o_leaves, o_icode,
                  *starts.tolist()]  # fmt: skip
        self.ints = np.concatenate([np.array(header, dtype=np.int64), *ints]).astype(np.int64)
        self.sig = int(starts[-1])
        self.out = int(starts[-2])
        self.n_out = 2 * (p.n_conjuncts + 1)

    def step(self, t: float, ended: bool = False) -> int:
        """One sample (or the end): -1, or the slot of an undefined predicate."""
        return flat_step(t, ended, self.ints, self.fl)

    def run(self, ts: np.ndarray, vals: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> int:
        """:func:`flat_run` over a block of samples (the root's intervals into ``lo``, ``hi``)."""
        return int(flat_run(ts, vals, self.ints, self.fl, self.sig, self.out + self.n_out - 2, lo, hi))

    def intervals(self) -> list[float]:
        """lo0, hi0, lo1, hi1, ... of the conjuncts, then the root's lo, hi."""
        return self.fl[self.out : self.out + self.n_out].tolist()


__all__ = ["COMPILED", "FlatEngine", "FlatProgram", "compile_flat", "flat_run", "flat_step", "is_flat"]
