"""Plan the temporal functions Gamma_j(t) of a spec's literals: one barrier term each.

The literals and what the spec requires of them come from
:func:`payloadstl.plan.fragment.analyse`. Each literal becomes one barrier term;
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
from dataclasses import dataclass, field, replace

import numpy as np

from payloadstl.barriers.compose import CompositeBarrier, fade_weight
from payloadstl.barriers.shrink import RowGains, centre_row, shrink_law, shrink_margin
from payloadstl.barriers.temporal import SMOOTHSTEP_MAX_ACCEL, Constant, SmoothStep, TemporalFunction
from payloadstl.barriers.terms import BallTerm, HalfSpaceTerm, OutsideBallTerm, TubeTerm, tube_radius
from payloadstl.errors import SpecError
from payloadstl.plan.fragment import (
    Ball,
    Fragment,
    FragmentError,
    HalfSpace,
    InsideUnion,
    Literal,
    OutsideBall,
    OutsideBox,
    Requirement,
    Window,
    analyse,
    resolve_end,
)
from payloadstl.plan.path import (
    Block,
    Corridor,
    Obstacle,
    PathError,
    Sphere,
    Wall,
    plan_leg,
    segment_clearance,
    surface_distance,
)
from payloadstl.plan.timing import curve_speed_cap, minimum_time, rest_to_rest
from payloadstl.stl.syntax import Formula

__all__ = [
    "CompiledBarrier",
    "DeadlineError",
    "FragmentError",
    "SynthesisOptions",
    "TermPlan",
    "compile_spec",
    "tube_shrink_margin",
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
    #: a funnel needing more than this share of accel_limit becomes a tube (a PD pulled hard
    #: toward a stop overshoots it; a timed centre brakes it in time)
    funnel_fraction: float = 0.5
    deactivate: bool = True
    eps_fraction: float = 0.5
    #: smooth-min sharpness eta (1/m); 0: the smallest of ETA_LADDER whose under-approximation
    #: at every required point is at most ``gap_fraction`` of the hold's own barrier value
    sharpness: float = 0.0
    gap_fraction: float = 0.1
    #: the controller's floor on b (m): refuse when b is below it at a required point; None: no check
    floor: float | None = None
    #: tubes (docs/controller.md): a reach leg whose straight funnel meets an obstacle, or whose
    #: deadline the funnel cannot meet, becomes a ball moving along a planned, timed path
    tubes: bool = True
    tube_margin: float = 0.5  # tube radius at the start: the previous stop's r* plus this, m
    tube_radius: float = 0.5  # tube radius between its first and last quarter (at least r*), m
    clearance: float = 0.3  # the tube keeps this far from every obstacle, m
    #: the depth a leg keeps inside a corridor instead of the tube's (None: the tube's); set by
    #: the last fallback of :func:`_tube` for corridors whose junctions are shallower
    corridor_depth: float | None = None
    tube_accel_fraction: float = 0.5  # share of accel_limit the tube centre may use (then 0.8)
    max_speed: float = 3.0  # cap on the tube centre's speed, m/s
    #: what the UAVs can give the payload in any direction (m/s^2): the tubes' time budget
    #: (None: accel_limit); a tube's centre leaves the payload behind if it asks for more
    tube_accel_limit: float | None = None
    #: acceleration used for tubes when both limits are None (deadline checks off), m/s^2
    fallback_accel: float = 2.0
    #: the ground the planned paths keep above (z, m; None: not planned for); the flight's
    #: implicit ground row keeps the payload above it
    ground: float | None = None
    #: the controller's HOCBF gains (k1, k2, 1/s): a tube's radius shrinks no faster than the
    #: HOCBF row can follow with the payload on the centre (:func:`tube_shrink_shares`)
    class_k: tuple[float, float] = (2.0, 2.0)
    #: the controller's class-K function (``"linear"`` or ``"square"``) and HOCBF margin delta
    #: (m/s^2); ``margin_share``: the flight makes delta relative, at most this share of
    #: ``k1 k2 b_peak`` (None: absolute). The tubes' radii are shaped for that row.
    alpha: str = "linear"
    margin: float = 0.0
    margin_share: float | None = None


#: Longest leg a tube is planned for, m.
MAX_LEG = 1e5

#: Share of a tube's path over which its radius shrinks from the start, and to the end.
TUBE_SHRINK = 0.25

#: Jerk limit of a tube's time law per unit of its acceleration limit, 1/s (full tilt in 0.25 s).
JERK_RATE = 4.0

#: Shares of a tube's path its radius may take to shrink from the start, and to the end.
SHRINK_LADDER = (0.25, 0.35, 0.5)


def _point(p: np.ndarray | tuple[float, ...]) -> str:
    """A point as text, ``(1.25, -3, 2.5)`` (m)."""
    return "(" + ", ".join(f"{float(c):.3g}" for c in p) + ")"


#: Sharpness values tried when ``sharpness = 0`` (1 is the paper's smooth min).
ETA_LADDER = (1.0, 2.0, 4.0, 8.0, 16.0, 32.0)


class InfeasibleSpecError(SpecError):
    """The compiled safe set is empty (below the controller's floor) where the spec needs the payload."""


@dataclass(frozen=True)
class RequiredPoint:
    """A place the spec requires the payload to be at a time: world m, s.

    ``owner`` is the index of the term that puts it there (-1: the start).
    """

    point: tuple[float, float, float]
    t: float
    source: str
    owner: int = -1


@dataclass(frozen=True)
class TermPlan:
    """How one literal (one visit of it) became a barrier term (for reports and plots).

    ``tube`` is set when the reach leg is a tube along a planned path (then ``gamma`` is
    the radius it ends with and ``t_shrink``/``t_star`` the motion's start and end).
    """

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
    tube: TubeTerm | None = None


def _settled(term: BallTerm | TubeTerm) -> float:
    """When a term's radius has reached its end value: a tube's radius law's end (s)."""
    law = getattr(term, "radius_law", None)
    return law.t1 if law is not None else -math.inf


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
    #: box obstacles (``OutsideBox``) and unions of boxes held (``InsideUnion``, corridors): no
    #: barrier term; the planned paths go around (inside) them and the force QP keeps each
    #: with safety rows of its own over its plan's windows
    avoid: tuple[TermPlan, ...] = ()

    def peak(self) -> float | None:
        """Smallest barrier value a waypoint term reaches at its own centre (m), None if none."""
        if len(self.plans) != len(self.barrier.terms):
            return None  # written-out terms: no plan
        vals = [
            t.eval(t.center, max(p.t_star, t.t_on, _settled(t)))[0]
            for p, t in zip(self.plans, self.barrier.terms, strict=True)
            if isinstance(t, BallTerm | TubeTerm) and isinstance(p.literal, Ball)
        ]
        return min(vals) if vals else None

    def tubes(self) -> tuple[TubeTerm, ...]:
        """The tube terms (reach legs along planned paths)."""
        return tuple(t for t in self.barrier.terms if isinstance(t, TubeTerm))

    def check_floor(self, floor: float) -> None:
        """Refuse (InfeasibleSpecError) when b is below ``floor`` (m) at a required point."""
        if self.slack is None or self.slack >= floor:
            return
        values = [self.barrier.eval(q.point, q.t).b for q in self.required]
        k = int(np.argmin(values))
        raise InfeasibleSpecError(_conflict(self.barrier, self.required[k], values[k], floor))


@dataclass
class _Group:
    """One visit of a literal: the windows that belong together (mutable while planning)."""

    literal: Literal
    reach: list[Window] = field(default_factory=list)
    hold: list[Window] = field(default_factory=list)
    until_left_of: list[tuple[Literal, ...]] = field(default_factory=list)


#: Literals kept by safety rows only, never a term of the mission's barrier (docs/planner.md).
ROW_ONLY = (OutsideBox, InsideUnion)


def _visits(q: Requirement, horizon: float) -> list[_Group]:
    """Split a literal's windows into visits: windows that overlap or touch form one visit.

    The same stop required in two separate windows (a shuttle A, B, A) is two terms, each
    active over its own windows only.
    """
    windows = sorted(
        [(a, resolve_end(a, b, horizon), src, True) for a, b, src in q.reach]
        + [(a, resolve_end(a, b, horizon), src, False) for a, b, src in q.hold],
        key=lambda w: (w[0], w[1]),
    )
    out: list[_Group] = []
    end = -math.inf
    for a, b, src, is_reach in windows:
        if not out or a > end + 1e-9:
            out.append(_Group(q.literal))
            end = b
        else:
            end = max(end, b)
        (out[-1].reach if is_reach else out[-1].hold).append((a, b, src))
    if not out:
        out.append(_Group(q.literal))
    out[0].until_left_of = list(q.until_left_of)
    return out


def _groups(fragment: Fragment, horizon: float) -> list[_Group]:
    return [g for q in fragment.requirements for g in _visits(q, horizon)]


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
        that neither the funnel nor a timed tube can meet (the message says how long the
        leg needs and how long its window gives).
    PathError
        For a reach leg with no path that keeps the tube clear of the obstacles.
    """
    opts = options or SynthesisOptions()
    start = np.asarray(start, dtype=float)
    fragment = formula if isinstance(formula, Fragment) else analyse(formula)
    groups = _groups(fragment, horizon)
    order = sorted(
        range(len(groups)),
        key=lambda k: (min([a for a, _, _ in groups[k].reach], default=0.0), _need(groups[k])),
    )
    plans: dict[int, TermPlan] = {}
    # pass 1: everything but the left sides of until
    for k in order:
        g = groups[k]
        if g.reach or g.hold:
            plans[k] = _plan(g, start, plans, opts, horizon, groups)
    # pass 2: left sides of until hold from 0 until the right side is reached
    for k in order:
        g = groups[k]
        for right in g.until_left_of:
            stars = [p.t_star for j, p in plans.items() if groups[j].literal in right and groups[j].reach]
            t_star = max(stars) if stars else 0.0
            g.hold.append((0.0, t_star, f"left side of until (reached by t = {t_star:g} s)"))
        if g.until_left_of:
            plans[k] = _plan(g, start, plans, opts, horizon, groups)
    avoid = tuple(plans[k] for k in sorted(plans) if isinstance(plans[k].literal, ROW_ONLY))
    ordered = [plans[k] for k in sorted(plans) if not isinstance(plans[k].literal, ROW_ONLY)]
    terms = [_term(p, opts) for p in ordered]
    required = _required_points(ordered, terms, start)
    eta = opts.sharpness or _choose_eta(terms, required, opts.gap_fraction)
    barrier = CompositeBarrier(terms, eta)
    slack = None
    if required:
        values = [barrier.eval(q.point, q.t).b for q in required]
        k = int(np.argmin(values))
        slack = float(values[k])
        if opts.floor is not None and slack < opts.floor:
            raise InfeasibleSpecError(_conflict(barrier, required[k], slack, opts.floor))
    return CompiledBarrier(barrier, tuple(ordered), slack, tuple(required), avoid)


def _required_points(plans: list[TermPlan], terms: list, start: np.ndarray) -> list[RequiredPoint]:
    """The start at t = 0, every ball's centre over the time its term holds it (every 0.5 s),
    and every tube's centre while it moves (every 0.5 s)."""
    out = [RequiredPoint((float(start[0]), float(start[1]), float(start[2])), 0.0, "the start")]
    for k, (p, term) in enumerate(zip(plans, terms, strict=True)):
        if not isinstance(p.literal, Ball):
            continue
        if isinstance(term, TubeTerm):
            t0 = max(term.timing.t0, term.t_on + term.fade_in)
            t1 = term.timing.t1
            if t1 > t0 and math.isfinite(t1):
                for t in np.linspace(t0, t1, max(2, math.ceil((t1 - t0) / 0.5) + 1))[:-1]:
                    c = term.reference(float(t))[0]
                    out.append(RequiredPoint(c, float(t), f"{p.sources[0]} (tube)", k))
        if not p.t_end > p.t_star:
            continue
        n = max(2, math.ceil((p.t_end - p.t_star) / 0.5) + 1)
        if not math.isfinite(p.t_end) or n > 10_000:
            continue  # a window far past any flight: nothing to check in it
        for t in np.linspace(p.t_star, p.t_end, n):
            out.append(RequiredPoint(p.literal.center, float(t), p.sources[0], k))
    return out


def _own_and_min(barrier: CompositeBarrier, q: RequiredPoint) -> tuple[float, float]:
    """(value of the required point's own term, smallest fully active term) at a required point."""
    own, low = math.inf, math.inf
    for k, term in enumerate(barrier.terms):
        if fade_weight(term, q.t)[0] < 1e-9:
            continue
        b = term.eval(q.point, q.t)[0]
        low = min(low, b)
        if k == q.owner:
            own = min(own, b)
    return own, low


def _choose_eta(terms: list, required: list[RequiredPoint], gap_fraction: float) -> float:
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


def _predicted_point(plans: dict[int, TermPlan], t_on: float, start: np.ndarray) -> tuple[np.ndarray, float]:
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


def _active_over(g: _Group, t0: float, t1: float) -> bool:
    """Whether any window of the group overlaps [t0, t1]."""
    return any(a <= t1 and b >= t0 for a, b, _ in g.reach + g.hold)


def _obstacles_and_walls(groups: list[_Group], t0: float, t1: float) -> tuple[list[Obstacle], list[Wall]]:
    spheres: list[Obstacle] = []
    walls: list[Wall] = []
    for g in groups:
        lit = g.literal
        if not _active_over(g, t0, t1):
            continue
        if isinstance(lit, OutsideBall):
            spheres.append(Sphere(lit.center, lit.radius, lit.text))
        elif isinstance(lit, OutsideBox):
            spheres.append(Block(lit.lo, lit.hi, lit.text))
        elif isinstance(lit, InsideUnion) and g.hold:
            spheres.append(Corridor(lit.boxes, lit.label))
        elif isinstance(lit, HalfSpace) and g.hold and not g.reach:
            walls.append(Wall(lit.normal, lit.offset, lit.text))
    return spheres, walls


def _plan(
    g: _Group,
    start: np.ndarray,
    plans: dict[int, TermPlan],
    opts: SynthesisOptions,
    horizon: float,
    groups: list[_Group],
) -> TermPlan:
    lit = g.literal
    sources = tuple(dict.fromkeys(s for _, _, s in g.reach + g.hold))
    need = _need(g)
    t_end = max(b for _, b, _ in g.reach + g.hold)
    t_on = min([a for a, _, _ in g.reach], default=0.0)
    t_on = min(t_on, need)
    point, slack = _predicted_point(plans, t_on, start)
    held = g.hold and not g.reach and need <= t_on + 1e-9
    if isinstance(lit, InsideUnion) and lit.value(start) < 0.0:
        raise DeadlineError(
            f"'{sources[0][:120]}': the union '{lit.label}' is kept from t = 0 (its safety rows), "
            f"but the start {_point(start)} is outside it"
        )
    if isinstance(lit, OutsideBall | OutsideBox | InsideUnion) or need <= 1e-9 or held:
        # must hold from activation: the predicate itself, checked at the predicted point
        if lit.value(point) - slack <= 0 and need <= 1e-9:
            raise DeadlineError(
                f"'{sources[0]}' requires {lit.text} from t = 0, but the start {_point(start)} violates it"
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
    funnel_error: DeadlineError | None = None
    if gamma0 <= target:
        gamma: TemporalFunction = Constant(target)
        needed = 0.0
    else:
        needed = math.inf
        if t_star <= t_shrink + 1e-9:
            funnel_error = DeadlineError(
                f"'{sources[0]}': {lit.text} must hold by t = {need:g} s but its term only "
                f"activates at t = {t_shrink:g} s"
            )
            gamma = Constant(target)
        else:
            gamma = SmoothStep(gamma0, target, t_shrink, t_star)
            span = t_star - t_shrink  # may be ~1e308 for a window far past the mission: no ** overflow
            needed = SMOOTHSTEP_MAX_ACCEL * (gamma0 - target) / span / span
            if opts.accel_limit is not None and needed > opts.accel_fraction * opts.accel_limit:
                funnel_error = DeadlineError(
                    f"'{sources[0]}': reaching {lit.text} from about {gamma0 - opts.gamma_margin:.1f} m away "
                    f"between t = {t_shrink:g} s and t = {t_star:g} s needs {needed:.2f} m/s^2, more than "
                    f"{opts.accel_fraction:.0%} of the acceleration limit {opts.accel_limit:.2f} m/s^2"
                )
    spheres, walls = _obstacles_and_walls(groups, t_on, need)
    # a stop inside an obstacle has no path to it: the funnel's required-point check names it
    reachable = isinstance(lit, Ball) and all(surface_distance(lit.center, s) > 0.0 for s in spheres)
    if isinstance(lit, Ball) and opts.tubes and gamma0 > target and reachable:
        reach = target + opts.tube_margin + opts.clearance
        blocked = [s for s in spheres if segment_clearance(point, lit.center, s) < reach]
        hurried = opts.accel_limit is not None and needed > opts.funnel_fraction * opts.accel_limit
        if blocked or funnel_error is not None or hurried:
            tube = _tube(lit, sources, point, slack, target, t_on, need, t_end, spheres, walls, opts)
            t0, t1 = tube.timing.t0, tube.timing.t1
            return TermPlan(lit, sources, t_on, t0, t1, min(t_end, horizon), Constant(target),
                            tube.radius_start, target, tube_peak_accel(tube), tube)  # fmt: skip
    if funnel_error is not None:
        raise funnel_error
    return TermPlan(lit, sources, t_on, t_shrink, t_star, min(t_end, horizon), gamma, gamma0, target, needed)


def tube_peak_accel(tube: TubeTerm, step: float = 0.05) -> float:
    """Largest |c''| of a tube's centre over its motion, m/s^2."""
    t0, t1 = tube.timing.t0, tube.timing.t1
    n = max(2, math.ceil((t1 - t0) / step) + 1)
    best = 0.0
    for t in np.linspace(t0, t1, n):
        a = tube.reference(float(t))[2]
        best = max(best, math.sqrt(a[0] * a[0] + a[1] * a[1] + a[2] * a[2]))
    return best


#: Thinner tubes tried in turn when a leg's tube cannot be planned or timed: (cruise radius,
#: clearance) in m. The obstacle terms stay in the barrier, so a thin tube risks the reach, not
#: the payload; a shorter detour with gentler bends often makes a window the default misses.
THIN_TUBES = ((0.3, 0.15),)
#: The depth (m) a leg keeps inside a corridor when no tube fits in one box at its junctions:
#: above the rows' 5 cm margin, so the rows can switch boxes in the overlap (docs/planner.md).
CORRIDOR_DEPTH = 0.15


def _tube(
    lit: Ball,
    sources: tuple[str, ...],
    point: np.ndarray,
    slack: float,
    target: float,
    t_on: float,
    need: float,
    t_end: float,
    spheres: list[Obstacle],
    walls: list[Wall],
    opts: SynthesisOptions,
) -> TubeTerm:
    """A tube from ``point`` to the ball's centre, the default one or else a thinner one."""
    args = (lit, sources, point, slack, target, t_on, need, t_end, spheres, walls)
    try:
        return _tube_once(*args, opts)
    except (DeadlineError, PathError) as first:
        tried = []
        for radius, clear in THIN_TUBES:
            if radius >= opts.tube_radius and clear >= opts.clearance:
                continue
            thin = replace(
                opts, tube_radius=min(radius, opts.tube_radius), clearance=min(clear, opts.clearance)
            )
            tried.append(f"radius {thin.tube_radius:g} m and clearance {thin.clearance:g} m")
            try:
                return _tube_once(*args, thin)
            except (DeadlineError, PathError):
                continue
        if any(isinstance(s, Corridor) for s in spheres) and isinstance(first, PathError):
            # junctions shallower than the tube: the path only keeps CORRIDOR_DEPTH inside, the
            # corridor's rows (which outrank the reach) keep the payload in one box there
            radius, clear = THIN_TUBES[0]
            thin = replace(
                opts, tube_radius=min(radius, opts.tube_radius), clearance=min(clear, opts.clearance),
                corridor_depth=CORRIDOR_DEPTH,
            )
            tried.append(f"the thin tube only {CORRIDOR_DEPTH:g} m inside the corridor")
            try:
                return _tube_once(*args, thin)
            except (DeadlineError, PathError):
                pass
        if not tried:
            raise
        raise type(first)(
            f"{first}; tried again with a tube thinner than the default ({', '.join(tried)}): it does not "
            "make it either"
        ) from None


def _tube_once(
    lit: Ball,
    sources: tuple[str, ...],
    point: np.ndarray,
    slack: float,
    target: float,
    t_on: float,
    need: float,
    t_end: float,
    spheres: list[Obstacle],
    walls: list[Wall],
    opts: SynthesisOptions,
) -> TubeTerm:
    """A tube from ``point`` to the ball's centre along a planned path, timed to arrive by ``need``."""
    g0 = slack + opts.tube_margin
    cruise = max(target, min(opts.tube_radius, g0))
    goal = np.asarray(lit.center, dtype=float)
    straight = float(np.linalg.norm(goal - point))
    if not math.isfinite(straight) or straight > MAX_LEG:
        raise DeadlineError(
            f"'{sources[0]}': the leg to {lit.text} is {straight:.3g} m long, beyond any flight"
        )
    where = f"'{sources[0]}'"
    if opts.ground is not None:  # above the ground with the clearance, but where an end lies lower
        floor = min(opts.ground + opts.clearance, float(point[2]), float(goal[2]))
        walls = [*walls, Wall((0.0, 0.0, -1.0), -floor, f"the ground (z >= {floor:.2f} m)")]

    def radius(x: float) -> float:
        return tube_radius(x, g0, cruise, target, TUBE_SHRINK)[0]

    leg = plan_leg(point, goal, spheres, walls, radius, opts.clearance, where, inside=opts.corridor_depth)
    path = leg.path
    length = path.length
    # b >= 0 at arrival already puts the payload within r* = R / 2 of the stop: a short lead
    lead = min(opts.lead_time, 0.05 * max(need - t_on, 0.0))
    t_arrive = need - lead
    window = t_arrive - t_on
    box = next((a for a in (opts.tube_accel_limit, opts.accel_limit) if a is not None), opts.fallback_accel)
    u_grid, kappa = path.curvature()
    around = "" if leg.straight else f" around '{spheres[leg.nearest].text}'" if leg.nearest >= 0 else ""
    for share in (opts.tube_accel_fraction, opts.accel_fraction, 1.0):
        a_lim = share * box
        # lateral acceleration kappa s'^2 within the same budget, averaged over a short burst
        v_lim = curve_speed_cap(u_grid, kappa, opts.max_speed, a_lim, JERK_RATE * a_lim)
        t_min = minimum_time(length, v_lim, a_lim, JERK_RATE * a_lim)
        if t_min <= window:
            break
    if t_min > window + 1e-9:
        # the quickest profile may still arrive in time for the tolerance: at the deadline the
        # tube ball (centre still short of the stop, radius about r*) must lie within 0.9 R
        quickest = rest_to_rest(length, t_on, v_lim, a_lim, JERK_RATE * a_lim)
        short = length - quickest.eval(need)[0]
        g_need = tube_radius(quickest.eval(need)[0] / length, g0, cruise, target, TUBE_SHRINK)[0]
        if not (length > 0 and short + g_need <= 0.9 * lit.radius):
            raise DeadlineError(
                f"'{sources[0]}': the leg from {_point(point)} to {lit.text}{around} is "
                f"{length:.1f} m long; at v <= {v_lim:.2f} m/s and a <= {a_lim:.2f} m/s^2 it needs "
                f"{t_min:.1f} s, the window gives {max(window, 0.0):.1f} s (t = {t_on:g} to {t_arrive:g} s: "
                f"arriving {lead:.2f} s before it closes at {need:g} s)"
            )
        timing = quickest  # inside the tolerance by the deadline, at the centre a little later
    else:
        delay = min(opts.fade, 0.5 * (window - t_min)) if t_on > 0 else 0.0
        # a long window is not crawled through: at most three times the quickest plus 5 s, then it holds
        duration = min(window - delay, 3.0 * t_min + 5.0)
        timing = rest_to_rest(length, t_on + delay, v_lim, a_lim, JERK_RATE * a_lim, duration=duration)
    t_off = t_end if opts.deactivate else math.inf
    tube = TubeTerm(
        path=path,
        timing=timing,
        radius_start=g0,
        radius_end=target,
        center=lit.center,
        radius_cruise=cruise,
        shrink=TUBE_SHRINK,
        # the smoothing below both ends' radii: a wide stop (r* above the start radius, a tube
        # that grows) with eps from r* alone had b = g0 - eps < 0 at its own start (refused)
        eps=opts.eps_fraction * min(target, g0),
        label=lit.text,
        t_on=t_on,
        t_off=t_off,
        fade_in=opts.fade if t_on > 0 else 0.0,
        fade_out=opts.fade,
    )
    return shaped_tube(tube, row_gains(opts, target, tube.eps), lit, need, where)


def row_gains(opts: SynthesisOptions, target: float, eps: float) -> RowGains:
    """The HOCBF row a tube ending at radius ``target`` (eps ``eps``) is shaped for: the
    controller's gains and class-K function, its margin (made relative as the flight makes it,
    bounded by this tube's own ``target - eps``: never less than the flight's) and the
    smallest smooth-min sharpness the composite may take (the fade-in counted at it)."""
    k1, k2 = opts.class_k
    delta = opts.margin
    if opts.margin_share is not None:
        delta = min(delta, opts.margin_share * k1 * k2 * max(target - eps, 0.0))
    return RowGains(k1, k2, opts.alpha, delta, opts.sharpness or ETA_LADDER[0])


def _shrink_deficit(tube: TubeTerm, gains: RowGains) -> tuple[float, float]:
    """Worst deficit of the condition (:mod:`payloadstl.barriers.shrink`) of the radius planned
    in the progress, in the first and the second half of the motion (m/s^2, 0 when it holds)."""
    ts, psi = centre_row(tube, gains, planned=True, worst_fade=True)
    mid = 0.5 * (tube.timing.t0 + tube.timing.t1)
    first, second = psi[ts < mid], psi[ts >= mid]
    start = max(0.0, -float(first.min())) if first.size else 0.0
    end = max(0.0, -float(second.min())) if second.size else 0.0
    return start, end


def tube_shrink_margin(tube: TubeTerm, gains: RowGains) -> float:
    """The least margin (m/s^2) of the tube's shrink condition with the payload on the centre,
    for the radius flown (:func:`payloadstl.barriers.shrink.shrink_margin`)."""
    return shrink_margin(tube, gains)


def tube_shrink_shares(tube: TubeTerm, gains: RowGains) -> TubeTerm:
    """The tube with the shortest shrinks of :data:`SHRINK_LADDER` its HOCBF row can follow.

    Each end's share grows along the ladder until the row holds with the payload on the
    centre (:func:`_shrink_deficit`); at the ladder's end the longest is kept, and
    :func:`shaped_tube` gives it a radius law of time where it still does not hold.
    """
    ladder = [x for x in SHRINK_LADDER if x > tube.shrink]
    start, end = tube.shrink, tube.shrink
    for share in ladder:
        start_def, end_def = _shrink_deficit(replace(tube, shrink=start, shrink_end=end), gains)
        if start_def <= 0.0 and end_def <= 0.0:
            break
        start = share if start_def > 0.0 else start
        end = share if end_def > 0.0 else end
    if start == end == tube.shrink:
        return tube
    return replace(tube, shrink=start, shrink_end=end)


def shaped_tube(tube: TubeTerm, gains: RowGains, lit: Ball, need: float, where: str) -> TubeTerm:
    """The tube whose radius meets the shrink condition: the planned one where it does (the
    shares of :func:`tube_shrink_shares`), else the radius law of time of
    :func:`payloadstl.barriers.shrink.shrink_law` (a fatter tube where the plan shrank too
    fast), checked to put the tube ball within 0.9 R of the stop by the deadline ``need``.

    Raises :class:`DeadlineError` when no law settles on the end radius, or the law's tube is
    still too wide at the deadline. The square class-K function keeps the planned radius (the
    law integrates the linear row; the square row's margin is recorded, not enforced).
    """
    tube = tube_shrink_shares(tube, gains)
    if gains.alpha != "linear" or shrink_margin(tube, gains, planned=True, worst_fade=True) >= 0.0:
        return tube
    law = shrink_law(tube, gains)
    if law is None:
        raise DeadlineError(
            f"{where}: the tube to {lit.text} cannot shrink to its end radius {tube.radius_end:.2f} m: "
            f"the HOCBF row (margin {gains.delta:.2f} m/s^2, gains {gains.k1:g}, {gains.k2:g}) cannot "
            "hold it there"
        )
    shaped = replace(tube, radius_law=law)
    c = np.asarray(shaped.reference(need)[0])
    wide = float(np.linalg.norm(c - np.asarray(lit.center))) + shaped.radius(need)[0]
    if wide > 0.9 * lit.radius:
        raise DeadlineError(
            f"{where}: the tube to {lit.text} shrinks too slowly for the HOCBF row to follow at its centre: "
            f"at the deadline t = {need:g} s its ball reaches {wide:.2f} m from the stop, beyond 0.9 R = "
            f"{0.9 * lit.radius:.2f} m (its radius {shaped.radius(need)[0]:.2f} m; the planned one shrank "
            f"from {tube.radius_start:.2f} m faster than the row allows)"
        )
    return shaped


def _term(p: TermPlan, opts: SynthesisOptions) -> BallTerm | OutsideBallTerm | HalfSpaceTerm | TubeTerm:
    if p.tube is not None:
        return p.tube
    fade_in = opts.fade if p.t_on > 0 else 0.0
    t_off = p.t_end if opts.deactivate else math.inf
    lit = p.literal
    window = {"label": lit.text, "t_on": p.t_on, "t_off": t_off, "fade_in": fade_in, "fade_out": opts.fade}
    if isinstance(lit, Ball):
        eps = opts.eps_fraction * p.target if p.gamma0 != p.target or p.target < lit.radius else 0.0
        return BallTerm(center=lit.center, gamma=p.gamma, eps=eps, **window)  # type: ignore[arg-type]
    if isinstance(lit, OutsideBall):
        return OutsideBallTerm(center=lit.center, radius=lit.radius, **window)  # type: ignore[arg-type]
    if isinstance(lit, ROW_ONLY):  # pragma: no cover - compile_spec keeps these out of the terms
        raise TypeError("a box obstacle or a corridor has no barrier term (its safety rows keep it)")
    return HalfSpaceTerm(normal=lit.normal, gamma=p.gamma, **window)  # type: ignore[arg-type]
