"""Compile an STL mission in the paper's fragment to time-varying barrier terms.

The fragment (paper, eqs. psi and phi)::

    psi ::= mu | not mu | psi and psi
    phi ::= always[a:b] psi | eventually[a:b] psi | psi until[a:b] psi | phi and phi

with predicates ``mu`` on the payload position ``x, y, z`` (world, m):

- ``dist(x, y, z, cx, cy, cz) <= R`` (a ball; ``>=`` or ``not`` gives "stay outside"),
- ``norminf(...) <= L`` and ``abs(...) <= L`` over affine arguments (a box: half-spaces),
- any comparison affine in ``x, y, z`` (a half-space).

Each literal becomes one barrier term; requirements on the same literal are merged.
For a literal that must be *reached* (``eventually``, the right side of ``until``, or an
``always`` whose window opens later) the temporal function is synthesised (DESIGN.md):

- activation ``t_on``: the start of its ``eventually`` window (0 if it has none); it
  fades in over ``fade`` seconds;
- ``Gamma_0`` = the distance predicted at activation (from the previous waypoint it is
  held at, or the start) plus ``gamma_margin``; held during the fade-in;
- shrinks along the quintic smoothstep to ``r* = radius_fraction * R`` by
  ``t* = (first time it is needed) - lead_time`` (the always-window's start, or the
  eventually deadline);
- held until the end of its last window, then fades out over ``fade`` seconds (unless
  ``deactivate`` is off), so that b never jumps down.

Literals that must hold from t = 0 use the predicate itself (``Gamma = R``) and must hold
at the start. The left side of ``until`` is held from 0 until the right side's ``t*``.
Deadlines that need more than 80 % of the acceleration limit are reported.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from payloadstl.barriers.compose import CompositeBarrier
from payloadstl.barriers.temporal import SMOOTHSTEP_MAX_ACCEL, Constant, SmoothStep, TemporalFunction
from payloadstl.barriers.terms import BallTerm, HalfSpaceTerm, OutsideBallTerm
from payloadstl.errors import SpecError
from payloadstl.stl.syntax import (
    Always,
    And,
    BinOp,
    Call,
    Const,
    Eventually,
    Expr,
    Formula,
    Neg,
    Not,
    Predicate,
    Until,
    Var,
)

POSITION = ("x", "y", "z")


class FragmentError(SpecError):
    """A formula outside the fragment that barriers can enforce (it can still be monitored)."""


class DeadlineError(SpecError):
    """A deadline that the acceleration limits cannot meet."""


@dataclass(frozen=True)
class SynthesisOptions:
    """Knobs of the Gamma synthesis (lengths m, times s, accelerations m/s^2)."""

    radius_fraction: float = 0.5
    lead_time: float = 1.0
    fade: float = 1.0
    gamma_margin: float = 1.0
    halfspace_margin: float = 0.25
    accel_limit: float | None = None
    accel_fraction: float = 0.8
    deactivate: bool = True
    eps_fraction: float = 0.5


@dataclass(frozen=True)
class Literal:
    """A predicate on the position, as geometry.

    ``kind`` is ``"ball"`` (inside ``center`` radius ``radius``), ``"outside"`` or
    ``"half"`` (``normal . r <= offset``, unit normal).
    """

    kind: str
    text: str = field(compare=False)
    center: tuple[float, float, float] = (0.0, 0.0, 0.0)
    radius: float = 0.0
    normal: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: float = 0.0

    def value(self, r: np.ndarray) -> float:
        """Signed satisfaction at position r (>= 0 inside), m."""
        if self.kind == "half":
            return self.offset - float(np.dot(self.normal, r))
        d = float(np.linalg.norm(np.asarray(r) - np.asarray(self.center)))
        return self.radius - d if self.kind == "ball" else d - self.radius

    def negated(self) -> Literal:
        if self.kind == "ball":
            return Literal("outside", f"not {self.text}", self.center, self.radius)
        if self.kind == "outside":
            return Literal("ball", f"not {self.text}", self.center, self.radius)
        n = tuple(-v for v in self.normal)
        return Literal("half", f"not {self.text}", normal=n, offset=-self.offset)  # type: ignore[arg-type]


@dataclass(frozen=True)
class TermPlan:
    """How one literal became a barrier term (for reports and plots)."""

    literal: Literal
    sources: tuple[str, ...]
    t_on: float
    t_shrink: float
    t_star: float
    t_end: float
    gamma: TemporalFunction
    gamma0: float
    target: float
    needed_accel: float


@dataclass(frozen=True)
class CompiledBarrier:
    """Result of :func:`compile_spec`."""

    barrier: CompositeBarrier
    plans: tuple[TermPlan, ...]


# ------------------------------------------------------------------ predicates -> literals


def _affine(e: Expr, where: str) -> tuple[np.ndarray, float] | None:
    """(coefficients on x, y, z, constant) if ``e`` is affine in the position, else None."""
    if isinstance(e, Const):
        return np.zeros(3), e.value
    if isinstance(e, Var):
        if e.name not in POSITION:
            raise FragmentError(
                f"{where}: signal {e.name!r} cannot be enforced by a barrier "
                "(barriers act on the payload position x, y, z); it can still be monitored"
            )
        c = np.zeros(3)
        c[POSITION.index(e.name)] = 1.0
        return c, 0.0
    if isinstance(e, Neg):
        inner = _affine(e.arg, where)
        return None if inner is None else (-inner[0], -inner[1])
    if isinstance(e, BinOp):
        left, right = _affine(e.left, where), _affine(e.right, where)
        if left is None or right is None:
            return None
        if e.op == "+":
            return left[0] + right[0], left[1] + right[1]
        if e.op == "-":
            return left[0] - right[0], left[1] - right[1]
        if e.op == "*":
            if not left[0].any():
                return right[0] * left[1], right[1] * left[1]
            if not right[0].any():
                return left[0] * right[1], left[1] * right[1]
            return None
        if not right[0].any() and right[1] != 0:  # division by a constant
            return left[0] / right[1], left[1] / right[1]
        return None
    return None


def _const(e: Expr) -> float | None:
    if isinstance(e, Const):
        return e.value
    if isinstance(e, Neg) and isinstance(e.arg, Const):
        return -e.arg.value
    return None


def literals_of_predicate(p: Predicate) -> list[Literal]:
    """The literal(s) of one predicate (a box gives six half-spaces)."""
    text = str(p)
    if p.op in ("==", "!="):
        raise FragmentError(f"predicate '{text}': equality cannot be enforced by a barrier")
    # normalise to  big <= small  (the side that must stay small on the left)
    small, big = (p.lhs, p.rhs) if p.op in ("<=", "<") else (p.rhs, p.lhs)
    for inner, outer, inside in ((small, big, True), (big, small, False)):
        bound = _const(outer)
        if isinstance(inner, Call) and bound is not None:
            if inner.name == "dist" and len(inner.args) == 6:
                point = inner.args[:3]
                centre = [_const(a) for a in inner.args[3:]]
                if [getattr(a, "name", None) for a in point] == list(POSITION) and None not in centre:
                    lit = Literal("ball", text, tuple(centre), float(bound))  # type: ignore[arg-type]
                    if bound <= 0:
                        raise FragmentError(f"predicate '{text}': the radius must be positive")
                    return [lit if inside else lit.negated()]
            if inside and inner.name in ("norminf", "abs"):
                out = []
                for arg in inner.args:
                    aff = _affine(arg, f"predicate '{text}'")
                    if aff is None or not aff[0].any():
                        break
                    coef, c0 = aff
                    norm = float(np.linalg.norm(coef))
                    for sign in (1.0, -1.0):  # +-(coef . r + c0) <= bound
                        n = tuple(float(v) for v in sign * coef / norm)
                        out.append(Literal("half", text, normal=n, offset=(bound - sign * c0) / norm))  # type: ignore[arg-type]
                else:
                    return out
    lhs = _affine(small, f"predicate '{text}'")
    rhs = _affine(big, f"predicate '{text}'")
    if lhs is not None and rhs is not None:
        coef, c0 = lhs[0] - rhs[0], lhs[1] - rhs[1]  # coef . r + c0 <= 0
        norm = float(np.linalg.norm(coef))
        if norm == 0:
            raise FragmentError(f"predicate '{text}' does not depend on the position x, y, z")
        return [Literal("half", text, normal=tuple(float(v) for v in coef / norm), offset=-c0 / norm)]  # type: ignore[arg-type]
    raise FragmentError(
        f"predicate '{text}' is not in the barrier fragment: use dist(x, y, z, cx, cy, cz) <= R, "
        "norminf(...) <= L, abs(...) <= L or a comparison affine in x, y, z "
        "(any formula can still be monitored with payloadstl check)"
    )


def _psi_literals(f: Formula, context: str) -> list[Literal]:
    if isinstance(f, Predicate):
        return literals_of_predicate(f)
    if isinstance(f, Not) and isinstance(f.arg, Predicate):
        lits = literals_of_predicate(f.arg)
        if len(lits) != 1:
            raise FragmentError(f"'{f}' (the outside of a box) is not convex: not in the fragment")
        return [lits[0].negated()]
    if isinstance(f, And):
        return [lit for a in f.args for lit in _psi_literals(a, context)]
    raise FragmentError(
        f"subformula '{f}' inside '{context}' is outside the barrier fragment "
        "(under a temporal operator only predicates, their negations and 'and' are allowed)"
    )


@dataclass
class _Group:
    literal: Literal
    reach: list[tuple[float, float, str]] = field(default_factory=list)
    hold: list[tuple[float, float, str]] = field(default_factory=list)
    until_left_of: list[tuple[Literal, ...]] = field(default_factory=list)


def _requirements(formula: Formula, horizon: float) -> dict[Literal, _Group]:
    groups: dict[Literal, _Group] = {}

    def group(lit: Literal) -> _Group:
        return groups.setdefault(lit, _Group(lit))

    def top(f: Formula) -> None:
        if isinstance(f, And):
            for a in f.args:
                top(a)
            return
        if isinstance(f, Always | Eventually):
            b = f.b if math.isfinite(f.b) else max(horizon, f.a)
            for lit in _psi_literals(f.arg, str(f)):
                (group(lit).hold if isinstance(f, Always) else group(lit).reach).append((f.a, b, str(f)))
            return
        if isinstance(f, Until):
            b = f.b if math.isfinite(f.b) else max(horizon, f.a)
            right = tuple(_psi_literals(f.right, str(f)))
            for lit in right:
                group(lit).reach.append((f.a, b, str(f)))
            for lit in _psi_literals(f.left, str(f)):
                group(lit).until_left_of.append(right)
            return
        raise FragmentError(
            f"'{f}' is outside the barrier fragment: the mission must be a conjunction of "
            "always/eventually/until over conjunctions of predicates (it can still be monitored)"
        )

    top(formula)
    return groups


def waypoints_and_safe_set(formula: Formula) -> tuple[list[Literal], list[Literal]]:
    """(ball literals of the spec, half-spaces that must hold from t = 0).

    For scene decor and scenario checks; raises :class:`FragmentError` outside the fragment.
    """
    groups = _requirements(formula, math.inf)
    balls = [g.literal for g in groups.values() if g.literal.kind == "ball"]
    halves = [
        g.literal for g in groups.values() if g.literal.kind == "half" and any(a == 0 for a, _, _ in g.hold)
    ]
    return balls, halves


# ------------------------------------------------------------------ synthesis


def compile_spec(
    formula: Formula,
    start: np.ndarray,
    horizon: float,
    options: SynthesisOptions | None = None,
) -> CompiledBarrier:
    """Barrier terms for ``formula`` flown from position ``start`` (world, m) over [0, horizon] s.

    Raises
    ------
    FragmentError
        For a subformula outside the fragment (named in the message).
    DeadlineError
        For a literal that must hold at t = 0 but does not at ``start``, or a deadline
        needing more than ``accel_fraction`` of ``accel_limit``.
    """
    opts = options or SynthesisOptions()
    start = np.asarray(start, dtype=float)
    groups = _requirements(formula, horizon)
    order = sorted(
        groups.values(),
        key=lambda g: (min([a for a, _, _ in g.reach], default=0.0), _need(g)),
    )
    plans: dict[Literal, TermPlan] = {}
    # pass 1: everything but the left sides of until
    for g in order:
        if g.reach or g.hold:
            plans[g.literal] = _plan(g, start, plans, opts, horizon)
    # pass 2: left sides of until hold from 0 until the right side is reached
    for g in order:
        for right in g.until_left_of:
            t_star = max(plans[lit].t_star for lit in right)
            g.hold.append((0.0, t_star, f"left side of until (reached by t = {t_star:g} s)"))
        if g.until_left_of:
            plans[g.literal] = _plan(g, start, plans, opts, horizon)
    terms = [_term(p, opts) for p in plans.values()]
    return CompiledBarrier(CompositeBarrier(terms), tuple(plans.values()))


def _need(g: _Group) -> float:
    """First time the literal must hold: an always-window start or an eventually deadline."""
    return min([a for a, _, _ in g.hold] + [b for _, b, _ in g.reach], default=math.inf)


def _predicted_point(
    plans: dict[Literal, TermPlan], t_on: float, start: np.ndarray
) -> tuple[np.ndarray, float]:
    """Where the payload is expected at ``t_on``: (centre of the ball it is held in, slack m)."""
    best = None
    for p in plans.values():
        if p.literal.kind == "ball" and p.t_star <= t_on + 1e-9 and (best is None or p.t_star > best.t_star):
            best = p
    if best is None:
        return start, 0.0
    return np.asarray(best.literal.center), best.target


def _plan(
    g: _Group, start: np.ndarray, plans: dict[Literal, TermPlan], opts: SynthesisOptions, horizon: float
) -> TermPlan:
    lit = g.literal
    sources = tuple(dict.fromkeys(s for _, _, s in g.reach + g.hold))
    need = _need(g)
    t_end = max(b for _, b, _ in g.reach + g.hold)
    t_on = min([a for a, _, _ in g.reach], default=0.0)
    t_on = min(t_on, need)
    point, slack = _predicted_point(plans, t_on, start)
    if lit.kind == "outside" or need <= 1e-9 or (g.hold and not g.reach and need <= t_on + 1e-9):
        # must hold from activation: the predicate itself, checked at the predicted point
        if lit.value(point) - slack <= 0 and need <= 1e-9:
            raise DeadlineError(
                f"'{sources[0]}' requires {lit.text} from t = 0, but the start {tuple(np.round(start, 3))} "
                f"violates it"
            )
        exact = Constant(lit.radius if lit.kind != "half" else lit.offset)
        return TermPlan(lit, sources, t_on, t_on, t_on, t_end, exact, exact.value, exact.value, 0.0)
    t_shrink = t_on + (opts.fade if t_on > 0 else 0.0)
    lead = min(opts.lead_time, max(0.0, 0.5 * (need - t_shrink)))
    t_star = need - lead
    if lit.kind == "ball":
        target = opts.radius_fraction * lit.radius
        gamma0 = float(np.linalg.norm(point - np.asarray(lit.center))) + slack + opts.gamma_margin
    else:
        target = lit.offset - opts.halfspace_margin
        gamma0 = float(np.dot(lit.normal, point)) + slack + opts.gamma_margin
    if gamma0 <= target:
        gamma: TemporalFunction = Constant(target)
        needed = 0.0
    else:
        if t_star <= t_shrink + 1e-9:
            raise DeadlineError(
                f"'{sources[0]}': {lit.text} must hold by t = {need:g} s but its term only "
                f"activates at t = {t_shrink:g} s"
            )
        gamma = SmoothStep(gamma0, target, t_shrink, t_star)
        needed = SMOOTHSTEP_MAX_ACCEL * (gamma0 - target) / (t_star - t_shrink) ** 2
        if opts.accel_limit is not None and needed > opts.accel_fraction * opts.accel_limit:
            raise DeadlineError(
                f"'{sources[0]}': reaching {lit.text} from about {gamma0 - opts.gamma_margin:.1f} m away "
                f"between t = {t_shrink:g} s and t = {t_star:g} s needs {needed:.2f} m/s^2, more than "
                f"{opts.accel_fraction:.0%} of the acceleration limit {opts.accel_limit:.2f} m/s^2"
            )
    return TermPlan(lit, sources, t_on, t_shrink, t_star, min(t_end, horizon), gamma, gamma0, target, needed)


def _term(p: TermPlan, opts: SynthesisOptions) -> BallTerm | OutsideBallTerm | HalfSpaceTerm:
    fade_in = opts.fade if p.t_on > 0 else 0.0
    t_off = p.t_end if opts.deactivate else math.inf
    common = {
        "label": p.literal.text,
        "t_on": p.t_on,
        "t_off": t_off,
        "fade_in": fade_in,
        "fade_out": opts.fade,
    }
    lit = p.literal
    if lit.kind == "ball":
        eps = opts.eps_fraction * p.target if p.gamma0 != p.target or p.target < lit.radius else 0.0
        return BallTerm(center=lit.center, gamma=p.gamma, eps=eps, **common)  # type: ignore[arg-type]
    if lit.kind == "outside":
        return OutsideBallTerm(center=lit.center, radius=lit.radius, **common)  # type: ignore[arg-type]
    return HalfSpaceTerm(normal=lit.normal, gamma=p.gamma, **common)  # type: ignore[arg-type]
