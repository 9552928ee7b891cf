"""Plan the temporal functions Gamma_j(t) of a spec's literals: one barrier term each.

The literals and what the spec requires of them come from
:func:`payloadstl.barriers.fragment.analyse`. Each literal becomes one barrier term;
requirements on the same literal are merged.
For a literal that must be *reached* (``eventually``, the right side of ``until``, or an
``always`` whose window opens later) the temporal function is synthesised (docs/controller.md):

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

from payloadstl.barriers.compose import CompositeBarrier, fade_weight
from payloadstl.barriers.fragment import (
    Ball,
    Fragment,
    FragmentError,
    Literal,
    OutsideBall,
    Window,
    analyse,
    resolve_end,
)
from payloadstl.barriers.temporal import SMOOTHSTEP_MAX_ACCEL, Constant, SmoothStep, TemporalFunction
from payloadstl.barriers.terms import BallTerm, HalfSpaceTerm, OutsideBallTerm
from payloadstl.errors import SpecError
from payloadstl.stl.syntax import Formula

__all__ = [
    "CompiledBarrier",
    "DeadlineError",
    "FragmentError",
    "SynthesisOptions",
    "TermPlan",
    "compile_spec",
]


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
    #: smooth-min sharpness eta (1/m); 0: the smallest of ETA_LADDER whose under-approximation
    #: at every required point is at most ``gap_fraction`` of the hold's own barrier value
    sharpness: float = 0.0
    gap_fraction: float = 0.1
    #: the controller's floor on b (m): refuse when b is below it at a required point; None: no check
    floor: float | None = None


#: Sharpness values tried when ``sharpness = 0`` (1 is the paper's smooth min).
ETA_LADDER = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)


class InfeasibleSpecError(SpecError):
    """The compiled safe set is empty (below the controller's floor) where the spec needs the payload."""


@dataclass(frozen=True)
class RequiredPoint:
    """A place the spec requires the payload to be at a time: world m, s."""

    point: tuple[float, float, float]
    t: float
    source: str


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
    """Result of :func:`compile_spec`.

    ``slack`` is the compiled slack: min of b over the required points (m; None when there
    are none or the barrier was written out); ``required`` those points.
    """

    barrier: CompositeBarrier
    plans: tuple[TermPlan, ...]
    slack: float | None = None
    required: tuple[RequiredPoint, ...] = ()

    def peak(self) -> float | None:
        """Smallest barrier value a waypoint term reaches at its own centre (m), None if none."""
        if len(self.plans) != len(self.barrier.terms):
            return None  # written-out terms: no plan
        vals = [
            t.eval(t.center, max(p.t_star, t.t_on))[0]
            for p, t in zip(self.plans, self.barrier.terms, strict=True)
            if isinstance(t, BallTerm) and isinstance(p.literal, Ball)
        ]
        return min(vals) if vals else None

    def check_floor(self, floor: float) -> None:
        """Refuse (InfeasibleSpecError) when b is below ``floor`` (m) at a required point."""
        if self.slack is None or self.slack >= floor:
            return
        values = [self.barrier.eval(q.point, q.t).b for q in self.required]
        k = int(np.argmin(values))
        raise InfeasibleSpecError(_conflict(self.barrier, self.required[k], values[k], floor))


@dataclass
class _Group:
    """A :class:`Requirement` with windows resolved against the horizon (mutable while planning)."""

    literal: Literal
    reach: list[Window] = field(default_factory=list)
    hold: list[Window] = field(default_factory=list)
    until_left_of: list[tuple[Literal, ...]] = field(default_factory=list)


def _groups(fragment: Fragment, horizon: float) -> dict[Literal, _Group]:
    return {
        q.literal: _Group(
            q.literal,
            [(a, resolve_end(a, b, horizon), src) for a, b, src in q.reach],
            [(a, resolve_end(a, b, horizon), src) for a, b, src in q.hold],
            list(q.until_left_of),
        )
        for q in fragment.requirements
    }


# ------------------------------------------------------------------ synthesis


def compile_spec(
    formula: Formula | Fragment,
    start: np.ndarray,
    horizon: float,
    options: SynthesisOptions | None = None,
) -> CompiledBarrier:
    """Barrier terms for ``formula`` flown from position ``start`` (world, m) over [0, horizon] s.

    ``formula`` may be given already analysed (a :class:`Fragment`).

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
    fragment = formula if isinstance(formula, Fragment) else analyse(formula)
    groups = _groups(fragment, horizon)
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
    required = _required_points(plans, start)
    eta = opts.sharpness or _choose_eta(terms, required, opts.gap_fraction)
    barrier = CompositeBarrier(terms, eta)
    slack = None
    if required:
        values = [barrier.eval(q.point, q.t).b for q in required]
        k = int(np.argmin(values))
        slack = float(values[k])
        if opts.floor is not None and slack < opts.floor:
            raise InfeasibleSpecError(_conflict(barrier, required[k], slack, opts.floor))
    return CompiledBarrier(barrier, tuple(plans.values()), slack, tuple(required))


def _required_points(plans: dict[Literal, TermPlan], start: np.ndarray) -> list[RequiredPoint]:
    """The start at t = 0 and every ball's centre over the time its term holds it (every 0.5 s)."""
    out = [RequiredPoint((float(start[0]), float(start[1]), float(start[2])), 0.0, "the start")]
    for p in plans.values():
        if not isinstance(p.literal, Ball) or not p.t_end > p.t_star:
            continue
        n = max(2, math.ceil((p.t_end - p.t_star) / 0.5) + 1)
        if not math.isfinite(p.t_end) or n > 10_000:
            continue  # a window far past any flight: nothing to check in it
        for t in np.linspace(p.t_star, p.t_end, n):
            out.append(RequiredPoint(p.literal.center, float(t), p.sources[0]))
    return out


def _own_and_min(barrier: CompositeBarrier, q: RequiredPoint) -> tuple[float, float]:
    """(value of the required ball's own term, smallest fully active term) at a required point."""
    own, low = math.inf, math.inf
    for term in barrier.terms:
        if fade_weight(term, q.t)[0] < 1e-9:
            continue
        b = term.eval(q.point, q.t)[0]
        low = min(low, b)
        if isinstance(term, BallTerm) and term.center == q.point:
            own = min(own, b)
    return own, low


def _choose_eta(terms: list[BallTerm | OutsideBallTerm | HalfSpaceTerm], required: list[RequiredPoint],
                gap_fraction: float) -> float:  # fmt: skip
    """The smallest sharpness whose smooth-min gap is a small fraction of each hold's own value."""
    if not required:
        return 1.0
    plain = CompositeBarrier(terms, 1.0)
    refs = [_own_and_min(plain, q) for q in required]
    for eta in ETA_LADDER:
        bar = CompositeBarrier(terms, eta)
        ok = True
        for q, (own, low) in zip(required, refs, strict=True):
            scale = abs(own) if math.isfinite(own) else abs(low)
            if not math.isfinite(low):
                continue
            if bar.eval(q.point, q.t).b < low - gap_fraction * scale:
                ok = False
                break
        if ok:
            return eta
    return ETA_LADDER[-1]


def _conflict(barrier: CompositeBarrier, q: RequiredPoint, b: float, floor: float) -> str:
    vals = sorted(
        (term.eval(q.point, q.t)[0], term.label) for term in barrier.terms if fade_weight(term, q.t)[0] > 1e-9
    )
    parts = ", ".join(f"'{label}' (b = {v:.3f})" for v, label in vals[:3])
    where = tuple(round(c, 3) for c in q.point)
    return (
        f"'{q.source}' needs the payload at {where} at t = {q.t:g} s, but the compiled barrier there is "
        f"b = {b:.3f} m, below the controller's floor {floor:.3f} m (smooth-min sharpness "
        f"{barrier.eta:g}): the safe set is empty there; the smallest terms: {parts}"
    )


def _need(g: _Group) -> float:
    """First time the literal must hold: an always-window start or an eventually deadline."""
    return min([a for a, _, _ in g.hold] + [b for _, b, _ in g.reach], default=math.inf)


def _predicted_point(
    plans: dict[Literal, TermPlan], t_on: float, start: np.ndarray
) -> tuple[np.ndarray, float]:
    """Where the payload is expected at ``t_on``: (centre of the ball it is held in, slack m)."""
    best = None
    for p in plans.values():
        if (
            isinstance(p.literal, Ball)
            and p.t_star <= t_on + 1e-9
            and (best is None or p.t_star > best.t_star)
        ):
            best = p
    if best is None or not isinstance(best.literal, Ball):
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
    if isinstance(lit, OutsideBall) or need <= 1e-9 or (g.hold and not g.reach and need <= t_on + 1e-9):
        # must hold from activation: the predicate itself, checked at the predicted point
        if lit.value(point) - slack <= 0 and need <= 1e-9:
            raise DeadlineError(
                f"'{sources[0]}' requires {lit.text} from t = 0, but the start {tuple(np.round(start, 3))} "
                f"violates it"
            )
        exact = Constant(lit.bound)
        return TermPlan(lit, sources, t_on, t_on, t_on, t_end, exact, exact.value, exact.value, 0.0)
    t_shrink = t_on + (opts.fade if t_on > 0 else 0.0)
    lead = min(opts.lead_time, max(0.0, 0.5 * (need - t_shrink)))
    t_star = need - lead
    if isinstance(lit, Ball):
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
        span = t_star - t_shrink  # may be ~1e308 for a window far past the mission: no ** overflow
        needed = SMOOTHSTEP_MAX_ACCEL * (gamma0 - target) / span / span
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
    lit = p.literal
    window = {"label": lit.text, "t_on": p.t_on, "t_off": t_off, "fade_in": fade_in, "fade_out": opts.fade}
    if isinstance(lit, Ball):
        eps = opts.eps_fraction * p.target if p.gamma0 != p.target or p.target < lit.radius else 0.0
        return BallTerm(center=lit.center, gamma=p.gamma, eps=eps, **window)  # type: ignore[arg-type]
    if isinstance(lit, OutsideBall):
        return OutsideBallTerm(center=lit.center, radius=lit.radius, **window)  # type: ignore[arg-type]
    return HalfSpaceTerm(normal=lit.normal, gamma=p.gamma, **window)  # type: ignore[arg-type]
