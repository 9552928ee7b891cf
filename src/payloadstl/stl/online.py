"""Online robustness: a streaming STL monitor with robust satisfaction intervals (RoSI).

``OnlineMonitor(formula).update(t, sample)`` takes one sample at a time and returns the
interval ``[lo, hi]`` that the robustness at the first sample can still take, over every
way the trace may go on (more samples with any values, or the trace ending now), with the
interval of every top-level conjunct and a verdict: *satisfied* (``lo > 0``), *violated*
(``hi < 0``) or *open* (Deshmukh, Donzé, Ghosh, Jin, Juniwal, Seshia, "Robust online
monitoring of signal temporal logic", FMSD 2017). :meth:`OnlineMonitor.finish` ends the
trace: the value is then exactly the offline monitor's (:func:`payloadstl.stl.robustness`).

Each subformula keeps the values that can no longer change ("final": its window lies
inside the samples seen): a state formula's at once, ``always``/``eventually[a:b]``'s once
the samples reach ``t + b``, computed with a monotonic wedge (Lemire's streaming min/max:
each child value enters and leaves the wedge once, amortised O(1) per sample whatever the
window's length); ``until[a:b]`` scans its window (O(window) per final value). The
interval of a value not yet final combines the final values (folded in once, incrementally,
for the values the verdict asks about) and the children's intervals over the part still
moving: with the semantics of the offline monitor, a sample not seen yet may hold any value,
or not come at all (then a window is cut at the trace end, as offline).

Two engines compute this. A *flat* formula (no temporal operator inside another: every
mission the compiler writes, the delivery spec) runs compiled (:mod:`payloadstl.stl.online_flat`):
O(1) time and memory per sample. Any other formula runs the *tree* of nodes below: a
temporal operator nested inside another costs O(inner window) per update until the verdict
is decided, and once the root's value is final no more samples are taken (memory within the
formula's horizon), unless ``keep_signal`` asks for the whole robustness signal.
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from payloadstl.errors import SpecError
from payloadstl.stl.functions import FUNCTIONS
from payloadstl.stl.online_flat import COMPILED, FlatEngine, compile_flat, is_flat
from payloadstl.stl.parse import parse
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
)
from payloadstl.stl.syntax import signals as signals_of

INF = math.inf
Interval = tuple[float, float]

VERDICTS = ("satisfied", "violated", "open")


@dataclass(frozen=True)
class OnlineValue:
    """The robustness interval after a sample (m for distance predicates), its verdict, and
    the interval of each top-level conjunct (``(text, lo, hi)``)."""

    t: float
    lo: float
    hi: float
    verdict: str
    conjuncts: tuple[tuple[str, float, float], ...]


def verdict_of(lo: float, hi: float) -> str:
    """satisfied when every continuation satisfies (lo > 0), violated when none does (hi < 0)."""
    if lo > 0.0:
        return "satisfied"
    if hi < 0.0:
        return "violated"
    return "open"


# ---------------------------------------------------------------- expressions


def _compile_expr(e: Expr) -> Callable[[Mapping[str, float]], float]:
    if isinstance(e, Var):
        name = e.name
        return lambda s: s[name]
    if isinstance(e, Const):
        v = float(e.value)
        return lambda s: v
    if isinstance(e, Neg):
        f = _compile_expr(e.arg)
        return lambda s: -f(s)
    if isinstance(e, BinOp):
        left, right = _compile_expr(e.left), _compile_expr(e.right)
        op = e.op
        if op == "+":
            return lambda s: left(s) + right(s)
        if op == "-":
            return lambda s: left(s) - right(s)
        if op == "*":
            return lambda s: left(s) * right(s)

        text = str(e)

        def div(s: Mapping[str, float]) -> float:
            d, n = right(s), left(s)
            q = n / d if d != 0.0 else math.nan
            if not math.isfinite(q):  # as offline: an undefined quotient is an error, not a value
                raise SpecError(f"expression '{text}' is undefined ({n} / {d})")
            return q

        return div
    if isinstance(e, Call):
        args = [_compile_expr(a) for a in e.args]
        scalar = FUNCTIONS[e.name].scalar
        if scalar is not None:  # numpy on one float is slow
            return lambda s: scalar([a(s) for a in args])
        fn = FUNCTIONS[e.name].evaluate
        return lambda s: float(fn([a(s) for a in args]))
    raise TypeError(f"not an expression: {e!r}")


# ---------------------------------------------------------------- nodes


class _Node:
    """One subformula: its final values (index = sample) and its interval at any sample."""

    def __init__(self, formula: Formula, children: Sequence[_Node]) -> None:
        self.formula = formula
        self.children = tuple(children)
        self.finals: list[float] = []

    def advance(self, m: _Monitor, ended: bool) -> None:
        """Append every value that has become final (children advanced first)."""
        raise NotImplementedError

    def interval(self, m: _Monitor, i: int) -> Interval:
        """[lo, hi] of this subformula's value at sample i given the samples seen."""
        if i < len(self.finals):
            v = self.finals[i]
            return v, v
        key = (id(self), i)
        got = m.memo.get(key)
        if got is None:
            got = self._open(m, i)
            m.memo[key] = got
        return got

    def _open(self, m: _Monitor, i: int) -> Interval:
        raise NotImplementedError


class _Predicate(_Node):
    def __init__(self, formula: Predicate) -> None:
        super().__init__(formula, ())
        self.predicate = formula
        lhs, rhs = _compile_expr(formula.lhs), _compile_expr(formula.rhs)
        op = formula.op
        if op in ("<=", "<"):
            self.value = lambda s: rhs(s) - lhs(s)
        elif op in (">=", ">"):
            self.value = lambda s: lhs(s) - rhs(s)
        elif op == "==":
            self.value = lambda s: -abs(lhs(s) - rhs(s))
        else:
            self.value = lambda s: abs(lhs(s) - rhs(s))

        self.pending = math.nan

    def take(self, sample: Mapping[str, float], t: float, i: int) -> None:
        """Compute the value at the newest sample (before it is appended: an undefined value
        leaves the monitor as it was)."""
        self.pending = _checked(self.predicate, self.value(sample), t, i)

    def advance(self, m: _Monitor, ended: bool) -> None:
        if not ended and len(self.finals) < len(m.t):  # a predicate is final at once
            self.finals.append(self.pending)

    def _open(self, m: _Monitor, i: int) -> Interval:
        return (-INF, INF)  # a sample not seen yet


class _Boolean(_Node):
    def __init__(self, formula: Formula, children: Sequence[_Node]) -> None:
        super().__init__(formula, children)
        if isinstance(formula, Not):
            self.kind = "not"
        elif isinstance(formula, And):
            self.kind = "and"
        elif isinstance(formula, Or):
            self.kind = "or"
        else:
            self.kind = "implies"

    def _value(self, vals: Sequence[float]) -> float:
        if self.kind == "not":
            return -vals[0]
        if self.kind == "and":
            return min(vals)
        if self.kind == "or":
            return max(vals)
        return max(-vals[0], vals[1])

    def advance(self, m: _Monitor, ended: bool) -> None:
        upto = min(len(c.finals) for c in self.children)
        while len(self.finals) < upto:
            i = len(self.finals)
            self.finals.append(self._value([c.finals[i] for c in self.children]))

    def _open(self, m: _Monitor, i: int) -> Interval:
        ivs = [c.interval(m, i) for c in self.children]
        if self.kind == "not":
            lo, hi = ivs[0]
            return -hi, -lo
        if self.kind == "and":
            return min(x[0] for x in ivs), min(x[1] for x in ivs)
        if self.kind == "or":
            return max(x[0] for x in ivs), max(x[1] for x in ivs)
        (alo, ahi), (blo, bhi) = ivs
        return max(-ahi, blo), max(-alo, bhi)


class _SuffixStack:
    """min (``is_min``) or max over any suffix ``vals[s:]`` of a list that only grows: the
    indices whose value beats every later one, extended as ``vals`` grows, read by bisection."""

    def __init__(self, is_min: bool) -> None:
        self.is_min = is_min
        self.idx: list[int] = []
        self.val: list[float] = []

    def query(self, vals: list[float], s: int) -> float:
        idx, val, is_min = self.idx, self.val, self.is_min
        for j in range(idx[-1] + 1 if idx else 0, len(vals)):
            v = vals[j]
            while val and (v <= val[-1] if is_min else v >= val[-1]):
                idx.pop()
                val.pop()
            idx.append(j)
            val.append(v)
        k = bisect.bisect_left(idx, s)
        return val[k] if k < len(idx) else (INF if is_min else -INF)


class _Window(_Node):
    """always (min) or eventually (max) over [t + a, t + b]."""

    def __init__(self, formula: Always | Eventually, child: _Node) -> None:
        super().__init__(formula, (child,))
        self.a, self.b = float(formula.a), float(formula.b)
        self.is_min = isinstance(formula, Always)
        self.identity = INF if self.is_min else -INF
        self.wedge: deque[int] = deque()  # child indices, values monotone (min: increasing)
        self.next = 0  # next child index to enter the wedge
        # incremental aggregates of the final child values for queried samples: i -> (upto, agg)
        self.folds: dict[int, tuple[int, float]] = {}
        # over every final child value so far: the indices whose value beats every later one
        # (max: decreasing values; min: increasing), so that the aggregate of a suffix
        # [s, newest] is the first such index >= s (an open window's known part, O(log n))
        self.suffix = _SuffixStack(self.is_min)
        # the shape of the moving part's shortcut (_open), fixed by the child: a window over a
        # state formula, else the monotone leaves of a conjunction (always) / disjunction
        # (eventually) of such, each with its own suffix stack over its final values
        self.over_state = _over_state(child)
        self.leaves = None if self.over_state else _monotone_leaves(child, self.is_min)
        self.leaf_stacks = [_SuffixStack(self.is_min) for _ in self.leaves or ()]

    def _better(self, x: float, y: float) -> bool:
        return x <= y if self.is_min else x >= y

    def advance(self, m: _Monitor, ended: bool) -> None:
        child = self.children[0]
        n = len(m.t)
        while len(self.finals) < n:
            i = len(self.finals)
            start, end = m.t[i] + self.a - m.tol, m.t[i] + self.b + m.tol
            if not ended and m.t[-1] < end - 2 * m.tol:
                return  # samples inside the window may still come
            # every known sample with t <= end must be final in the child
            last = m.last_at_or_before(end)
            if last >= len(child.finals):
                return
            vals = child.finals
            while self.next <= last:
                j = self.next
                while self.wedge and self._better(vals[j], vals[self.wedge[-1]]):
                    self.wedge.pop()
                self.wedge.append(j)
                self.next += 1
            while self.wedge and m.t[self.wedge[0]] < start:
                self.wedge.popleft()
            self.finals.append(vals[self.wedge[0]] if self.wedge else self.identity)
            self.folds.pop(i, None)

    def _open(self, m: _Monitor, i: int) -> Interval:
        if i >= len(m.t):
            return (-INF, INF)  # a sample not seen yet
        child = self.children[0]
        start, end = m.t[i] + self.a - m.tol, m.t[i] + self.b + m.tol
        first = m.first_at_or_after(start)
        last = m.last_at_or_before(end)
        open_end = m.t[-1] < end - 2 * m.tol  # samples inside the window may still come
        # final child values in [first, min(last, nf - 1)]: folded once, extended as they come
        nf = len(child.finals)
        stop = min(last, nf - 1)
        vals = child.finals
        op = min if self.is_min else max
        if ENDPOINTS and stop == len(m.t) - 1 and stop >= first:  # a suffix: the stack's answer
            agg = self.suffix.query(vals, first)
        else:
            upto, agg = self.folds.get(i, (first, self.identity))
            upto = max(upto, first)  # no sample before the window's start is folded in
            for j in range(upto, stop + 1):
                agg = op(agg, vals[j])
            self.folds[i] = (max(upto, stop + 1), agg)
        lo = hi = agg
        j0 = max(first, nf)
        moving = ENDPOINTS and last >= j0
        if moving and self.over_state:
            # the part still moving is a window over a state formula at samples whose windows
            # are all open: each one's known part is [its start, the newest sample], so its lo
            # and hi are running max/min over shrinking suffixes, monotone in j, and their
            # min or max over j is reached at j0 or at last (exactly: no loop over the lag)
            for j in (j0, last):
                clo, chi = child.interval(m, j)
                lo, hi = op(lo, clo), op(hi, chi)
        elif moving and self.leaves is not None:
            # a conjunction under always (a disjunction under eventually) of such windows and
            # state formulas: min over j of min over the operands is min over the operands of
            # min over j (both bounds: the conjunction's interval is its operands' min, bound by
            # bound); per operand, its final values in the range, then its still-open part's two
            # ends (monotone there, as above)
            for leaf, stack in zip(self.leaves, self.leaf_stacks, strict=True):
                nl = len(leaf.finals)
                if j0 < nl:  # its final values from j0 on: a suffix of them, [j0, last] within it
                    suffix = last >= nl - 1
                    v = stack.query(leaf.finals, j0) if suffix else op(leaf.finals[j0 : last + 1])
                    lo, hi = op(lo, v), op(hi, v)
                for j in {max(j0, nl), last} if max(j0, nl) <= last else ():
                    clo, chi = leaf.interval(m, j)
                    lo, hi = op(lo, clo), op(hi, chi)
        else:
            for j in range(j0, last + 1):  # the part of the window still moving
                clo, chi = child.interval(m, j)
                lo, hi = op(lo, clo), op(hi, chi)
        if open_end:  # more samples may come into the window: any value, or none
            if self.is_min:
                lo = -INF
            else:
                hi = INF
        return lo, hi


#: The endpoint shortcut of a window over a window over a state formula (``_Window._open``);
#: False: the plain loop (the tests compare the two, interval by interval).
ENDPOINTS = True


def _over_state(node: _Node) -> bool:
    """``node`` is a window whose operand is a state formula (final at every sample at once)."""
    return isinstance(node, _Window) and _is_state_node(node.children[0])


def _monotone_leaves(node: _Node, is_min: bool) -> list[_Node] | None:
    """The operands whose ends bound a window's moving part over ``node`` (``_Window._open``):
    ``node`` itself when it is a window over a state formula; for a conjunction under a min
    window (a disjunction under a max one) the leaves of its operands, each such a window or
    a state formula; None otherwise (the plain loop)."""
    if _over_state(node):
        return [node]
    if _is_state_node(node):
        return [node]
    if isinstance(node, _Boolean) and node.kind == ("and" if is_min else "or"):
        out: list[_Node] = []
        for c in node.children:
            sub = _monotone_leaves(c, is_min)
            if sub is None:
                return None
            out += sub
        return out
    return None


def _is_state_node(node: _Node) -> bool:
    if isinstance(node, _Predicate):
        return True
    return isinstance(node, _Boolean) and all(_is_state_node(c) for c in node.children)


class _Until(_Node):
    """phi until[a:b] psi: max over t' in the window of min(psi(t'), min phi over [t, t'))."""

    def __init__(self, formula: Until, left: _Node, right: _Node) -> None:
        super().__init__(formula, (left, right))
        self.a, self.b = float(formula.a), float(formula.b)

    def advance(self, m: _Monitor, ended: bool) -> None:
        phi, psi = self.children
        n = len(m.t)
        while len(self.finals) < n:
            i = len(self.finals)
            end = m.t[i] + self.b + m.tol
            if not ended and m.t[-1] < end - 2 * m.tol:
                return
            last = m.last_at_or_before(end)
            if last >= len(psi.finals) or last >= len(phi.finals):
                return
            first = m.first_at_or_after(m.t[i] + self.a - m.tol)
            running, best = INF, -INF
            for k in range(i, last + 1):
                if k >= first:
                    best = max(best, min(psi.finals[k], running))
                running = min(running, phi.finals[k])
            self.finals.append(best)

    def _open(self, m: _Monitor, i: int) -> Interval:
        if i >= len(m.t):
            return (-INF, INF)
        phi, psi = self.children
        end = m.t[i] + self.b + m.tol
        first = m.first_at_or_after(m.t[i] + self.a - m.tol)
        last = m.last_at_or_before(end)
        open_end = m.t[-1] < end - 2 * m.tol
        run_lo = run_hi = INF
        best_lo = best_hi = -INF
        for k in range(i, last + 1):
            plo, phi_hi = phi.interval(m, k)
            if k >= first:
                slo, shi = psi.interval(m, k)
                best_lo = max(best_lo, min(slo, run_lo))
                best_hi = max(best_hi, min(shi, run_hi))
            run_lo, run_hi = min(run_lo, plo), min(run_hi, phi_hi)
        if open_end:  # a later t' with psi = +inf needs phi up to it: at most min phi so far
            best_hi = max(best_hi, run_hi)
        return best_lo, best_hi


def _checked(pred: Predicate, v: float, t: float, i: int) -> float:
    """``v`` when finite, else the error naming the predicate, the time and the sample."""
    if not math.isfinite(v):
        raise SpecError(f"predicate '{pred}' is undefined ({v}) at t = {t:g} (sample {i})")
    return v


def _build(f: Formula) -> _Node:
    if isinstance(f, Predicate):
        return _Predicate(f)
    if isinstance(f, Not | And | Or | Implies):
        return _Boolean(f, [_build(c) for c in f.children()])
    if isinstance(f, Always | Eventually):
        return _Window(f, _build(f.arg))
    if isinstance(f, Until):
        return _Until(f, _build(f.left), _build(f.right))
    raise TypeError(f"not an STL formula: {f!r}")


class _Monitor:
    """The samples seen and the per-update memo (shared by the nodes)."""

    def __init__(self) -> None:
        self.t: list[float] = []
        self.memo: dict[tuple[int, int], Interval] = {}
        self.tol = 1e-9

    def last_at_or_before(self, time: float) -> int:
        """Index of the last sample with t <= time (-1 if none)."""
        return bisect.bisect_right(self.t, time) - 1

    def first_at_or_after(self, time: float) -> int:
        """Index of the first sample with t >= time (len(t) if none)."""
        return bisect.bisect_left(self.t, time)


class _TreeEngine:
    """Any formula: one node per subformula, final values kept per sample.

    Once the root's value at the first sample is final nothing more is taken (memory stays
    within the formula's horizon), unless ``keep_signal``: then every sample is kept and the
    root's final values at later samples are computed too (:meth:`OnlineMonitor.final_values`).
    """

    def __init__(self, formula: Formula, signals: tuple[str, ...], keep_signal: bool) -> None:
        self.signals = signals
        self.root = _build(formula)
        self.tops = self.root.children if isinstance(formula, And) else (self.root,)
        self.nodes = _postorder(self.root)
        self.preds = [n for n in self.nodes if isinstance(n, _Predicate)]
        self.keep = keep_signal
        self.m = _Monitor()

    def take(self, t: float, vec: list[float], i: int) -> list[float]:
        """Sample ``i`` at ``t`` (the signals' values): lo, hi of each top-level conjunct, then
        the root's lo, hi."""
        m = self.m
        if self.keep or not self.root.finals:
            sample = dict(zip(self.signals, vec, strict=True))
            for p in self.preds:
                p.take(sample, t, i)
            m.t.append(t)
            m.tol = 1e-9 * max(1.0, abs(t), abs(m.t[0]))
        return self._intervals(ended=False)

    def end(self) -> list[float]:
        """The trace ends: the intervals (now single values) as :meth:`take`."""
        return self._intervals(ended=True)

    def _intervals(self, ended: bool) -> list[float]:
        m = self.m
        m.memo.clear()
        for node in self.nodes:
            node.advance(m, ended)
        return [v for node in (*self.tops, self.root) for v in node.interval(m, 0)]


def _postorder(node: _Node) -> list[_Node]:
    out: list[_Node] = []

    def walk(n: _Node) -> None:
        for c in n.children:
            walk(c)
        out.append(n)

    walk(node)
    return out


ENGINES = ("auto", "flat", "tree")


class OnlineMonitor:
    """A streaming monitor of one formula (see module docstring).

    Parameters
    ----------
    formula : Formula or str
        The specification (the project's STL text or a parsed formula).
    signals : sequence of str, optional
        The signal names every sample must carry, in the order of :meth:`update_values`
        (default: the formula's variables, sorted).
    engine : {"auto", "flat", "tree"}
        ``flat``: compiled, O(1) time and memory per sample, for formulas with no temporal
        operator inside another (:mod:`payloadstl.stl.online_flat`); ``tree``: any formula;
        ``auto`` (default): flat when the formula is.
    keep_signal : bool
        Keep every sample and compute the root's final value at each (:meth:`final_values`);
        uses the tree engine.
    """

    def __init__(
        self,
        formula: Formula | str,
        signals: Sequence[str] | None = None,
        *,
        engine: str = "auto",
        keep_signal: bool = False,
    ) -> None:
        if engine not in ENGINES:
            raise ValueError(f"engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        self.formula = parse(formula) if isinstance(formula, str) else formula
        tops = conjuncts(self.formula)
        self._top_text = tuple(str(c) for c in tops)
        names = set(signals_of(self.formula))
        self.signals = tuple(signals) if signals is not None else tuple(sorted(names))
        missing = sorted(names - set(self.signals))
        if missing:
            have = ", ".join(self.signals) or "none"
            raise SpecError(f"the spec uses signal(s) {', '.join(missing)}, the samples have {have}")
        flat = is_flat(self.formula)
        if engine == "flat" and (not flat or keep_signal):
            why = "keep_signal needs the tree engine" if flat else "a temporal operator lies inside another"
            raise ValueError(f"the flat engine cannot monitor this formula: {why}")
        # without numba the flat kernel runs as plain Python, slower than the tree: auto takes the tree
        auto_flat = flat and COMPILED
        use_flat = engine == "flat" or (engine == "auto" and auto_flat and not keep_signal)
        self.engine = "flat" if use_flat else "tree"
        self._tree = _TreeEngine(self.formula, self.signals, keep_signal) if not use_flat else None
        self._engine: _FlatAdapter | _TreeEngine = self._tree or _FlatAdapter(
            FlatEngine(compile_flat(self.formula, self.signals, tops), len(self.signals)), self.signals
        )
        self._n = 0
        self._last = -INF
        self._ended = False

    @property
    def samples(self) -> int:
        """Samples taken."""
        return self._n

    @property
    def conjunct_texts(self) -> tuple[str, ...]:
        """The top-level conjuncts' texts, in the order of ``OnlineValue.conjuncts``."""
        return self._top_text

    def final_values(self) -> list[float]:
        """The robustness signal as far as it can no longer change: its value at each of the first
        samples whose window the samples seen cover (needs ``keep_signal=True``)."""
        if self._tree is None or not self._tree.keep:
            raise ValueError("final_values() needs OnlineMonitor(..., keep_signal=True)")
        return list(self._tree.root.finals)

    def update(self, t: float, sample: Mapping[str, float]) -> OnlineValue:
        """Take the sample at time ``t`` (s, increasing) and return the interval at the first sample.

        Raises
        ------
        SpecError
            For a time not after the previous one, a missing or non-finite signal, a predicate
            undefined at this sample (the monitor is then as it was before the call).
        """
        t = self._check_time(t)
        try:
            vec = [float(sample[name]) for name in self.signals]
        except KeyError as exc:
            raise SpecError(f"sample at t = {t:g} has no signal {exc.args[0]!r}") from None
        return self._take(t, vec)

    def update_values(self, t: float, values: Sequence[float]) -> OnlineValue:
        """:meth:`update` with the signals' values in the order of :attr:`signals`."""
        t = self._check_time(t)
        if len(values) != len(self.signals):
            raise SpecError(f"sample at t = {t:g} has {len(values)} values, the monitor {len(self.signals)}")
        return self._take(t, [float(v) for v in values])

    def update_many(self, ts: np.ndarray, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Take a block of samples: times ``ts`` (n,), values ``values`` (n, signals) in the order of
        :attr:`signals`. Returns the root's ``lo``, ``hi`` after each sample taken and how many
        were taken: all, or up to (not including) the first whose time is not after the last,
        whose value is not finite or at which a predicate is undefined (the caller takes that
        one with :meth:`update_values`, which says why)."""
        ts = np.ascontiguousarray(ts, dtype=float)
        values = np.ascontiguousarray(values, dtype=float).reshape(len(ts), len(self.signals))
        n = len(ts)
        if self._ended:
            return np.empty(0), np.empty(0), 0
        prev = np.concatenate([[self._last], ts[:-1]]) if n else ts
        ok = np.isfinite(ts) & (ts > prev) & np.isfinite(values).all(axis=1)
        good = n if ok.all() else int(np.argmin(ok))
        lo, hi = np.empty(good), np.empty(good)
        adapter = self._engine
        if isinstance(adapter, _FlatAdapter):
            taken = adapter.engine.run(ts[:good], values[:good], lo, hi)
        else:
            taken = 0
            for i in range(good):
                try:
                    v = self._engine.take(float(ts[i]), values[i].tolist(), self._n + i)
                except SpecError:
                    break
                lo[i], hi[i] = v[-2], v[-1]
                taken += 1
        if taken:
            self._n += taken
            self._last = float(ts[taken - 1])
        return lo[:taken], hi[:taken], taken

    def _check_time(self, t: float) -> float:
        if self._ended:
            raise SpecError("the trace has ended (finish() was called): no more samples")
        t = float(t)
        if t - t != 0.0 or t <= self._last:
            prev = f" after t = {self._last:g}" if self._n else ""
            raise SpecError(f"sample time {t!r} must be finite and increasing{prev}")
        return t

    def _take(self, t: float, vec: list[float]) -> OnlineValue:
        for name, v in zip(self.signals, vec, strict=True):
            if v - v != 0.0:
                raise SpecError(f"signal {name!r} is not finite ({v}) at t = {t:g}")
        value = self._value(t, self._engine.take(t, vec, self._n))
        self._n += 1
        self._last = t
        return value

    def finish(self) -> OnlineValue:
        """End the trace: the value is the offline monitor's on the samples seen."""
        if not self._n:
            raise SpecError("no samples: nothing to monitor")
        self._ended = True
        return self._value(self._last, self._engine.end())

    def _value(self, t: float, v: list[float]) -> OnlineValue:
        lo, hi = v[-2], v[-1]
        conj = tuple([(text, v[2 * k], v[2 * k + 1]) for k, text in enumerate(self._top_text)])
        return OnlineValue(t, lo, hi, verdict_of(lo, hi), conj)


class _FlatAdapter:
    """The compiled engine behind the tree engine's interface (``take``, ``end``)."""

    def __init__(self, engine: FlatEngine, signals: tuple[str, ...]) -> None:
        self.engine = engine
        self.signals = signals

    def take(self, t: float, vec: list[float], i: int) -> list[float]:
        e = self.engine
        fl, k = e.fl, e.sig
        for v in vec:
            fl[k] = v
            k += 1
        bad = e.step(t)
        if bad >= 0:  # the tree's predicate node words the error (an expression's, or the value's)
            pred = e.program.predicates[bad]
            _Predicate(pred).take(dict(zip(self.signals, vec, strict=True)), t, i)
            raise SpecError(f"predicate '{pred}' is undefined at t = {t:g} (sample {i})")
        return e.intervals()

    def end(self) -> list[float]:
        self.engine.step(0.0, ended=True)
        return self.engine.intervals()


@dataclass(frozen=True)
class MonitorTrace:
    """The online monitor replayed over a whole trace: one interval per sample.

    ``lo``, ``hi`` (samples,) the root's interval after each sample; ``conjuncts`` the text
    and (lo, hi) arrays of each top-level conjunct; ``decided_at`` the first time (s) the
    verdict was certain (None if only the trace's end decided it), ``verdict`` the final one.
    """

    t: Any
    lo: Any
    hi: Any
    conjuncts: tuple[tuple[str, Any, Any], ...]
    decided_at: float | None
    verdict: str
    robustness: float


def monitor_trace(formula: Formula | str, trace: Mapping[str, Any]) -> MonitorTrace:
    """Replay ``trace`` (columns ``t`` and the spec's signals) through :class:`OnlineMonitor`."""
    import numpy as np

    mon = OnlineMonitor(formula)
    t = np.asarray(trace["t"], dtype=float)
    cols = [np.asarray(trace[name], dtype=float) for name in mon.signals]
    n = t.size
    lo, hi = np.empty(n), np.empty(n)
    k_conj = len(mon.conjunct_texts)
    clo, chi = np.empty((k_conj, n)), np.empty((k_conj, n))
    decided = None
    rows = [c.tolist() for c in cols]
    for k in range(n):
        v = mon.update(float(t[k]), {name: rows[j][k] for j, name in enumerate(mon.signals)})
        lo[k], hi[k] = v.lo, v.hi
        for j, (_, a, b) in enumerate(v.conjuncts):
            clo[j, k], chi[j, k] = a, b
        if decided is None and v.verdict != "open":
            decided = float(t[k])
    end = mon.finish()
    conj = tuple((text, clo[j], chi[j]) for j, text in enumerate(mon.conjunct_texts))
    return MonitorTrace(t, lo, hi, conj, decided, end.verdict, end.lo)


@dataclass(frozen=True)
class StreamLine:
    """One input line of :func:`monitor_csv`: its value, or why it was skipped (``error``)."""

    line: int
    value: OnlineValue | None = None
    error: str = ""
    end: bool = False  # the value at the end of the input (the trace ended: exact)


@dataclass(frozen=True)
class SampleRun:
    """Consecutive judged samples of :func:`monitor_blocks`: times (s) and the root's interval
    after each (arrays of one length)."""

    t: np.ndarray
    lo: np.ndarray
    hi: np.ndarray


def monitor_blocks(formula: Formula | str, blocks: Iterable[str]) -> Iterator[SampleRun | StreamLine]:
    """:func:`monitor_csv` over CSV text arriving in blocks of any size (a line may span two):
    the same values and messages, in the same order, but the well-formed lines of a block are
    parsed and judged together (:meth:`OnlineMonitor.update_many`, one compiled call for the
    flat engine) and yielded as one :class:`SampleRun`; a skipped line, and the end of the
    input, as a :class:`StreamLine`. Every complete line of a block is judged before the next
    block is read, so a reader of a pipe sees each result as soon as its line arrived."""
    pending = ""
    mon: OnlineMonitor | None = None
    header: list[str] = []
    number = 0
    k_t, order = 0, np.zeros(0, dtype=np.int64)

    def judge(m: OnlineMonitor, lines: list[str], first: int) -> Iterator[SampleRun | StreamLine]:
        width = len(header)
        rows: list[list[float]] = []
        where: list[tuple[int, str]] = []
        for k, raw in enumerate(lines):
            text = raw.strip()
            if not text:
                continue
            cells = text.split(",")
            if len(cells) == width:
                try:
                    rows.append([float(c) for c in cells])
                    where.append((first + k, text))
                    continue
                except ValueError:
                    pass
            yield from flush(m, rows, where)
            rows, where = [], []
            yield from monitor_line(m, header, k_t, first + k, text)
        yield from flush(m, rows, where)

    def flush(m: OnlineMonitor, rows: list[list[float]], where: list[tuple[int, str]]
              ) -> Iterator[SampleRun | StreamLine]:  # fmt: skip
        mon = m
        start = 0
        data = np.array(rows, dtype=float).reshape(len(rows), len(header))
        while start < len(rows):
            lo, hi, taken = mon.update_many(data[start:, k_t], data[start:][:, order])
            if taken:
                yield SampleRun(data[start : start + taken, k_t].copy(), lo, hi)
            start += taken
            if start < len(rows):  # this one is refused: the per-line path words why
                yield from monitor_line(mon, header, k_t, *where[start])
                start += 1

    for block in blocks:
        pending += block
        *lines, pending = pending.split("\n")
        if mon is None and lines:
            header = [h.strip() for h in lines[0].strip().split(",")]
            if "t" not in header:
                raise SpecError(f"line 1: the CSV header must have a column t, got {', '.join(header)}")
            mon = OnlineMonitor(formula, [h for h in header if h != "t"])
            k_t = header.index("t")
            order = np.array([header.index(s) for s in mon.signals], dtype=np.int64)
            number, lines = 1, lines[1:]
        if mon is not None and lines:
            yield from judge(mon, lines, number + 1)
            number += len(lines)
    if mon is None:
        if not pending.strip():
            raise SpecError("no input: the first line must be the CSV header (t and the signal names)")
        yield from monitor_blocks(formula, [pending + "\n"])
        return
    if pending.strip():
        yield from judge(mon, [pending], number + 1)
        number += 1
    if mon.samples:
        yield StreamLine(number + 1, mon.finish(), end=True)


def monitor_line(
    mon: OnlineMonitor, header: list[str], k_t: int, number: int, text: str
) -> Iterator[StreamLine]:
    """One CSV data line through ``mon``: its value, or why it is skipped (:func:`monitor_csv`)."""
    cells = [c.strip() for c in text.split(",")]
    if len(cells) != len(header):
        yield StreamLine(number, error=f"line {number}: {len(cells)} values, the header has {len(header)}")
        return
    try:
        vals = [float(c) for c in cells]
    except ValueError:
        yield StreamLine(number, error=f"line {number}: not numbers: {text[:60]!r}")
        return
    sample = {h: v for h, v in zip(header, vals, strict=True) if h != "t"}
    try:
        yield StreamLine(number, mon.update(vals[k_t], sample))
    except SpecError as exc:
        yield StreamLine(number, error=f"line {number}: {exc}")


def monitor_csv(formula: Formula | str, lines: Iterable[str]) -> Iterator[StreamLine]:
    """Monitor CSV text line by line: the header (``t`` and the signal names), then samples.

    Yields one :class:`StreamLine` per data line: the interval after it, or the reason it
    was skipped (not numbers, a time not after the last, a missing signal), and a last one
    for the end of the input (``finish``: the offline value) when any sample was taken.

    Raises
    ------
    SpecError
        For a header without ``t`` or without a signal the spec uses.
    """
    it = iter(lines)
    header_line = next(it, None)
    if header_line is None:
        raise SpecError("no input: the first line must be the CSV header (t and the signal names)")
    header = [h.strip() for h in header_line.strip().split(",")]
    if "t" not in header:
        raise SpecError(f"line 1: the CSV header must have a column t, got {', '.join(header)}")
    names = [h for h in header if h != "t"]
    mon = OnlineMonitor(formula, names)
    k_t = header.index("t")
    number = 1
    for number, raw in enumerate(it, start=2):
        text = raw.strip()
        if text:
            yield from monitor_line(mon, header, k_t, number, text)
    if mon.samples:
        yield StreamLine(number + 1, mon.finish(), end=True)


__all__ = [
    "VERDICTS",
    "MonitorTrace",
    "OnlineMonitor",
    "OnlineValue",
    "SampleRun",
    "StreamLine",
    "monitor_blocks",
    "monitor_csv",
    "monitor_trace",
    "verdict_of",
]
