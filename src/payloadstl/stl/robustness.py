"""Discrete-time quantitative semantics (robustness) of STL on a sampled trace.

The semantics equal RTAMT's discrete-time offline monitor on uniformly sampled traces:

- ``e1 <= e2`` and ``e1 < e2`` give ``e2 - e1``; ``>=``/``>`` give ``e1 - e2``;
  ``==`` gives ``-|e1 - e2|`` and ``!=`` gives ``|e1 - e2|``;
- ``not`` negates, ``and``/``or`` take the pointwise min/max, ``a implies b`` is
  ``max(-a, b)``;
- ``always[a:b]``/``eventually[a:b]`` take the min/max over the samples with time in
  ``[t+a, t+b]``; over an empty part past the trace end the result is +inf / -inf;
- ``phi until[a:b] psi`` is the max over samples t' in [t+a, t+b] of
  ``min(rho_psi(t'), min of rho_phi over [t, t'))`` (RTAMT's convention: phi need not
  hold at t' itself; the paper's definition includes t').

Time stamps may be non-uniform: windows are found by time, with a tolerance of 1e-9 of
the trace's time scale so that ``t + a`` hits a sample exactly on a float grid.

Every temporal operator costs O(n) numpy work for windows of fixed sample length
(uniform sampling): the van Herk/Gil-Werman block scheme, with a sparse table over block
extrema for windows of varying length. ``until`` reduces to a windowed max, a windowed
min and the unbounded until, computed by an O(n log n) parallel scan over clamp
functions.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from payloadstl.errors import SpecError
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
)
from payloadstl.stl.trace import Trace

# ----------------------------------------------------------------------- window kernels


def _range_query(values: np.ndarray, a: np.ndarray, b: np.ndarray, op: np.ufunc) -> np.ndarray:
    """op-reduction of ``values[a_k:b_k]`` for every k (all ranges non-empty), sparse table."""
    length = b - a
    level = np.frexp(length.astype(float))[1] - 1  # floor(log2(length)), exact for ints
    out = np.empty(a.shape[0])
    table = values
    k = 0
    top = int(level.max())
    while True:
        sel = level == k
        if sel.any():
            out[sel] = op(table[a[sel]], table[b[sel] - (1 << k)])
        if k == top:
            return out
        half = 1 << k
        table = op(table[:-half], table[half:])
        k += 1


def window_reduce(x: np.ndarray, lo: np.ndarray, hi: np.ndarray, op: np.ufunc, identity: float) -> np.ndarray:
    """``out[i] = op.reduce(x[lo[i]:hi[i]])`` (``identity`` for empty ranges).

    Parameters
    ----------
    x : ndarray, shape (n,)
    lo, hi : ndarray of int, shape (n,)
        Window bounds, half-open, each non-decreasing in i, ``0 <= lo, hi <= n``.
    op : numpy.minimum or numpy.maximum
    identity : float
        +inf for min, -inf for max.
    """
    n = x.shape[0]
    out = np.full(n, identity)
    nonempty = lo < hi
    clipped = nonempty & (hi >= n)
    if clipped.any():
        suffix = op.accumulate(x[::-1])[::-1]
        out[clipped] = suffix[lo[clipped]]
    inner = nonempty & (hi < n)
    if not inner.any():
        return out
    left = lo[inner]
    right = hi[inner] - 1  # inclusive
    width = int((right - left).min()) + 1
    n_blocks = -(-n // width)
    # blocks laid out as columns so that accumulate runs over rows (vectorised across blocks)
    padded = np.full(n_blocks * width, identity)
    padded[:n] = x
    cols = np.ascontiguousarray(padded.reshape(n_blocks, width).T)
    prefix = op.accumulate(cols, axis=0)
    suffix_b = op.accumulate(cols[::-1], axis=0)[::-1]
    # flat index of sample j in the (width, n_blocks) layout: (j % width) * n_blocks + j // width
    fl = (left % width) * n_blocks + left // width
    fr = (right % width) * n_blocks + right // width
    res = op(suffix_b.ravel()[fl], prefix.ravel()[fr])
    first_full = left // width + 1
    last_full = right // width  # exclusive
    mid = first_full < last_full
    if mid.any():
        res[mid] = op(res[mid], _range_query(prefix[-1], first_full[mid], last_full[mid], op))
    out[inner] = res
    return out


def sliding_reduce(x: np.ndarray, ka: int, kb: int, op: np.ufunc, identity: float) -> np.ndarray:
    """``out[i] = op.reduce(x[i+ka : i+kb+1])`` clipped to the trace (uniform sampling).

    Windows past the end of ``x`` give ``identity``. O(n): van Herk/Gil-Werman with
    blocks of the window length, two accumulates and one pointwise op.

    Parameters
    ----------
    x : ndarray, shape (n,)
    ka, kb : int
        Window offsets in samples, ``ka >= 0``; ``kb < ka`` is an empty window.
    """
    n = x.shape[0]
    out = np.full(n, identity)
    m = n - ka  # samples whose window holds at least one sample
    if m <= 0 or kb < ka:  # past the end, or no sample falls in [t+a, t+b]
        return out
    if kb >= n - 1:  # every window runs to the end of the trace
        out[:m] = op.accumulate(x[::-1])[::-1][ka:]
        return out
    w = kb - ka + 1
    if w == 1:
        out[:m] = x[ka:]
        return out
    n_blocks = -(-(m + w - 1) // w)
    y = np.empty(n_blocks * w)
    y[:m] = x[ka:]
    y[m:] = identity
    prefix = op.accumulate(y.reshape(n_blocks, w), axis=1).ravel()
    # block suffixes = block prefixes of the reversed array (blocks align), reversed back
    suffix = op.accumulate(y[::-1].reshape(n_blocks, w), axis=1).ravel()[::-1]
    op(suffix[:m], prefix[w - 1 : w - 1 + m], out=out[:m])
    return out


def _until_unbounded(phi: np.ndarray, psi: np.ndarray) -> np.ndarray:
    """``u[s] = max_{t' >= s} min(psi[t'], min phi[s:t'])``, with ``u[n] = -inf`` appended.

    The recursion ``u[s] = max(psi[s], min(phi[s], u[s+1]))`` composes clamp functions
    ``x -> min(hi, max(lo, x))`` with ``lo = psi``, ``hi = max(psi, phi)``; composition of
    clamps is a clamp, so a doubling (Hillis-Steele) suffix scan evaluates it.
    """
    n = phi.shape[0]
    lo = psi.copy()
    hi = np.maximum(psi, phi)
    d = 1
    while d < n:
        l2, h2 = lo[d:], hi[d:]
        l1, h1 = lo[:-d], hi[:-d]
        new_lo = np.minimum(h1, np.maximum(l1, l2))
        new_hi = np.minimum(h1, np.maximum(l1, h2))
        lo = np.concatenate((new_lo, lo[n - d :]))
        hi = np.concatenate((new_hi, hi[n - d :]))
        d *= 2
    return np.append(lo, -np.inf)


# ----------------------------------------------------------------------- evaluation


class _Evaluator:
    def __init__(self, trace: Trace, boolean: bool) -> None:
        self.trace = trace
        self.boolean = boolean
        self.t = trace.t
        self.n = trace.n_samples
        steps = np.diff(self.t)
        min_step = float(steps.min()) if steps.size else 1.0
        # window-edge tolerance: absorbs rounding in t + a, never a sizeable part of a step
        self.tol = min(1e-9 * max(1.0, float(np.max(np.abs(self.t)))), 1e-3 * min_step)
        self.memo: dict[Formula, np.ndarray] = {}
        self.windows: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}
        self.dt = self._uniform_step()

    # --- windows ---------------------------------------------------------------------
    def _uniform_step(self) -> float | None:
        t = self.t
        if self.n < 2:
            return 1.0
        dt = (t[-1] - t[0]) / (self.n - 1)
        grid = t[0] + dt * np.arange(self.n)
        # evenly sampled: every sample within a millionth of a step of the grid (relative to
        # the step, not to the time stamps: epoch-stamped traces are judged the same)
        rounding = 4.0 * np.finfo(float).eps * float(np.max(np.abs(t)))
        tol = max(1e-6 * dt, rounding)
        return float(dt) if tol < 1e-3 * dt and np.max(np.abs(t - grid)) <= tol else None

    def offsets(self, a: float, b: float) -> tuple[int, int]:
        """Window ``[t+a, t+b]`` as sample offsets ``[i+ka, i+kb]`` (uniform sampling)."""
        dt = float(self.dt)  # type: ignore[arg-type]  # only called for uniformly sampled traces
        n = self.n
        qa, qb = a / dt, b / dt  # windows beyond the trace are clamped: no int overflow
        ka = n if qa > n else math.ceil(qa - 1e-6)
        kb = n if qb > n else math.floor(qb + 1e-6)
        return ka, kb

    def window(self, a: float, b: float) -> tuple[np.ndarray, np.ndarray]:
        """Window ``[t+a, t+b]`` as half-open sample ranges ``[lo_i, hi_i)`` (any sampling)."""
        key = (a, b)
        if key not in self.windows:
            t = self.t
            lo = np.searchsorted(t, t + (a - self.tol), side="left")
            if math.isinf(b):
                hi = np.full(self.n, self.n)
            else:
                hi = np.searchsorted(t, t + (b + self.tol), side="right")
            self.windows[key] = (lo, hi)
        return self.windows[key]

    def reduce(self, x: np.ndarray, a: float, b: float, op: np.ufunc, identity: float) -> np.ndarray:
        """op-reduction of ``x`` over the window ``[t+a, t+b]`` at every sample."""
        if self.dt is not None:
            ka, kb = self.offsets(a, b)
            return sliding_reduce(x, ka, kb, op, identity)
        lo, hi = self.window(a, b)
        return window_reduce(x, lo, hi, op, identity)

    # --- expressions -----------------------------------------------------------------
    def expr(self, e: Expr) -> np.ndarray | float:
        if isinstance(e, Var):
            if e.name not in self.trace:
                where = f" (line {e.pos[0]}, column {e.pos[1]})" if e.pos else ""
                cols = ", ".join(self.trace)
                raise SpecError(f"unknown signal {e.name!r}{where}; the trace has columns: {cols}")
            return self.trace[e.name]
        if isinstance(e, Const):
            return e.value  # a scalar; numpy broadcasts it
        if isinstance(e, Neg):
            return -self.expr(e.arg)
        if isinstance(e, BinOp):
            left, right = self.expr(e.left), self.expr(e.right)
            with np.errstate(all="ignore"):
                if e.op == "+":
                    return left + right
                if e.op == "-":
                    return left - right
                if e.op == "*":
                    return left * right
                return self._finite(left / right, e)
        if isinstance(e, Call):
            args = [self.expr(a) for a in e.args]
            fn = FUNCTIONS[e.name]
            with np.errstate(all="ignore"):
                values = fn.evaluate(args)
            return self._finite(values, e) if fn.may_be_undefined else values
        raise TypeError(f"not an expression: {e!r}")

    def _finite(self, values: np.ndarray | float, e: Expr | Formula) -> np.ndarray | float:
        values_arr = np.broadcast_to(values, (self.n,))
        finite = np.isfinite(values_arr)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            k = int(bad[0])
            raise SpecError(
                f"expression '{e}' is undefined ({values_arr[k]}) at t = {self.t[k]:g} (sample {k})"
            )
        return values

    # --- formulas --------------------------------------------------------------------
    def formula(self, f: Formula) -> np.ndarray:
        cached = self.memo.get(f)
        if cached is None:
            cached = self._formula(f)
            cached.setflags(write=False)
            self.memo[f] = cached
        return cached

    def _formula(self, f: Formula) -> np.ndarray:
        if isinstance(f, Predicate):
            return self.predicate(f)
        if isinstance(f, Not):
            return -self.formula(f.arg)
        if isinstance(f, And):
            return np.minimum.reduce([self.formula(a) for a in f.args])
        if isinstance(f, Or):
            return np.maximum.reduce([self.formula(a) for a in f.args])
        if isinstance(f, Implies):
            return np.maximum(-self.formula(f.left), self.formula(f.right))
        if isinstance(f, Always):
            return self.reduce(self.formula(f.arg), f.a, f.b, np.minimum, np.inf)
        if isinstance(f, Eventually):
            return self.reduce(self.formula(f.arg), f.a, f.b, np.maximum, -np.inf)
        if isinstance(f, Until):
            return self.until(f)
        raise TypeError(f"not an STL formula: {f!r}")

    def predicate(self, f: Predicate) -> np.ndarray:
        lhs, rhs = self.expr(f.lhs), self.expr(f.rhs)
        with np.errstate(all="ignore"):
            if f.op in ("<=", "<"):
                rho = rhs - lhs
            elif f.op in (">=", ">"):
                rho = lhs - rhs
            elif f.op == "==":
                rho = -np.abs(lhs - rhs)
            else:
                rho = np.abs(lhs - rhs)
        if np.ndim(rho) == 0 or rho is lhs or rho is rhs:
            rho = np.array(np.broadcast_to(rho, (self.n,)), dtype=float)
        rho = np.asarray(self._finite(rho, f))
        if not self.boolean:
            return rho
        truth = rho > 0 if f.op in ("<", ">", "!=") else rho >= 0
        return np.where(truth, 1.0, -1.0)

    def until(self, f: Until) -> np.ndarray:
        phi, psi = self.formula(f.left), self.formula(f.right)
        n = self.n
        unbounded = _until_unbounded(phi, psi)
        # U(i) = min(hold_i, max psi over the window, unbounded until from the window start)
        # where hold_i = min phi over [t, t+a): phi must hold up to the window start.
        if self.dt is not None:
            ka, kb = self.offsets(f.a, f.b)
            start = np.minimum(np.arange(n) + ka, n)
            hold = sliding_reduce(phi, 0, ka - 1, np.minimum, np.inf) if ka > 0 else np.full(n, np.inf)
            reach = sliding_reduce(psi, ka, kb, np.maximum, -np.inf)
            empty = start >= n
        else:
            lo, hi = self.window(f.a, f.b)
            start = lo
            hold = window_reduce(phi, np.arange(n), lo, np.minimum, np.inf)
            reach = window_reduce(psi, lo, hi, np.maximum, -np.inf)
            empty = lo >= hi
        out = np.minimum(hold, np.minimum(reach, unbounded[start]))
        out[empty] = -np.inf
        return out


def _prepare(formula: Formula | str, trace: Mapping[str, object]) -> tuple[Formula, Trace]:
    if isinstance(formula, str):
        from payloadstl.stl.parse import parse

        formula = parse(formula)
    if not isinstance(formula, Formula):
        raise SpecError(f"expected an STL formula, got {type(formula).__name__}")
    return formula, Trace.coerce(trace)


def robustness_signals(formula: Formula | str, trace: Mapping[str, object]) -> dict[Formula, np.ndarray]:
    """Robustness signal of every subformula of ``formula`` on ``trace``.

    Returns
    -------
    dict
        Maps each subformula (the formula itself included) to its robustness signal,
        an array of shape (n,) aligned with ``trace["t"]``; read-only.
    """
    formula, tr = _prepare(formula, trace)
    ev = _Evaluator(tr, boolean=False)
    ev.formula(formula)
    return dict(ev.memo)


def robustness_signal(formula: Formula | str, trace: Mapping[str, object]) -> np.ndarray:
    """Robustness of ``formula`` at every sample of ``trace``, shape (n,).

    Parameters
    ----------
    formula : Formula or str
        The specification (text is parsed).
    trace : Mapping[str, array_like] or Trace
        Columns of equal length, including ``"t"`` in seconds (strictly increasing).
    """
    formula, tr = _prepare(formula, trace)
    return _Evaluator(tr, boolean=False).formula(formula)


def robustness(formula: Formula | str, trace: Mapping[str, object]) -> float:
    """Robustness of ``formula`` at the first sample of ``trace`` (t = t[0])."""
    return float(robustness_signal(formula, trace)[0])


def satisfaction_signal(formula: Formula | str, trace: Mapping[str, object]) -> np.ndarray:
    """Boolean semantics at every sample (strict ``<``, ``>`` honoured), dtype bool."""
    formula, tr = _prepare(formula, trace)
    return _Evaluator(tr, boolean=True).formula(formula) > 0


def satisfied(formula: Formula | str, trace: Mapping[str, object]) -> bool:
    """Boolean verdict of ``formula`` at the first sample of ``trace``."""
    return bool(satisfaction_signal(formula, trace)[0])
