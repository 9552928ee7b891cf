"""The mission planner: a spec outside the barrier fragment -> a conjunction inside it.

The barriers enforce a conjunction of reach, hold and avoid requirements over literals
(:mod:`payloadstl.plan.fragment`). Missions the STL literature writes are wider: either/or,
reach-and-stay, patrols, several targets in any order, box goals. :func:`plan_spec` makes
every choice such a spec leaves open and writes the result as a formula inside the
fragment whose satisfaction implies the spec's (each rewrite is an equivalence or a
strengthening, listed below), so that the flown trace is judged against the spec itself
(docs/planner.md):

- ``or`` (anywhere above the literals, ``F (A or B)`` distributed, ``G`` over an ``or`` of
  safety literals refused): the spec as a disjunction of conjunctions (DNF), each a
  candidate, ranked by an estimate of the time each needs against its windows, then by
  travel; the flight compiles them in that order and flies the first that compiles
  (``flight.choose_plan``);
- ``F[a:b] G[0:c] phi`` (reach and stay): an entry time ``tau`` in ``[a, b]`` after the
  previous visit, then ``F[s:tau] phi and G[tau:tau+c] phi``;
- ``G[a:b] F[0:c] phi`` (patrol): visits in windows ``[s_k, s_k + c/2]``, ``s_k = a + k c/2``
  up to ``s_k >= b``: every window ``[t, t + c]`` with ``t`` in ``[a, b]`` contains one
  (sound: the next window's start is within ``c/2`` of ``t`` and it ends within ``c``);
- several reach requirements whose windows overlap (``F A and F B`` over the same time):
  an order (all of them for up to six, nearest-next beyond) and narrowed windows, each
  opening when the previous closes;
- ``F[a:b] F[c:d] phi = F[a+c:b+d] phi``, ``G[a:b] G[c:d] phi = G[a+c:b+d] phi`` (exact);
- a box goal (``abs(x - cx) <= hx and ...``, ``norminf(...) <= L``) reached or held: its
  inscribed ball (inside the ball implies inside the box), so it gets the planned tube
  a ball target gets; a box thinner than ``MIN_INSCRIBED`` keeps its faces.

Safety conjuncts (``G`` over obstacles, walls, boxes) pass through unchanged, and ``until``
keeps its meaning (its left side held until its right side's visit).
"""

from __future__ import annotations

import itertools
import math
import time
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from payloadstl.plan.fragment import (
    Ball,
    Fragment,
    FragmentError,
    HalfSpace,
    Literal,
    OutsideBall,
    OutsideBox,
    _psi_literals,
    analyse,
    box_of,
    union_of,
)
from payloadstl.stl.syntax import (
    Always,
    And,
    BinOp,
    Call,
    Const,
    Eventually,
    Formula,
    Implies,
    Not,
    Or,
    Predicate,
    Until,
    Var,
)

#: A box goal is replaced by its inscribed ball when that ball is at least this large (m).
MIN_INSCRIBED = 0.25
#: Most DNF candidates the planner ranks (beyond, the cheapest alternative per conjunct).
MAX_CANDIDATES = 256
#: Most visits a patrol is unrolled to (beyond, it is only held).
MAX_VISITS = 200
#: Travel estimates: straight-line distance times this (detours around obstacles), m/m.
DETOUR = 1.3
#: Time a leg costs beyond its travel, s: the term's fade-in and the lead before its deadline.
LEG_OVERHEAD = 2.0
#: Largest share of spare time (s) a visit's window keeps past its estimated arrival.
MAX_EXTRA = 5.0


class PlanError(FragmentError):
    """A spec the planner cannot bring into the fragment (the message names the subformula)."""


@dataclass(frozen=True)
class Visit:
    """One planned visit: the region, its window (s) and what it is for."""

    region: str
    t_from: float
    t_to: float
    kind: str  # "reach", "hold", "patrol", "stay"
    point: tuple[float, float, float]
    arrive: float  # the estimated arrival, s


@dataclass(frozen=True)
class Candidate:
    """A conjunction inside the fragment, with the choices that made it and its estimate."""

    formula: Formula
    choices: tuple[str, ...]
    visits: tuple[Visit, ...]
    travel: float  # m, estimated
    late: float  # s the estimate runs past the windows (0: on time by the estimate)

    @property
    def key(self) -> tuple[bool, float, float]:
        return (self.late > 1e-6, self.late, self.travel)


@dataclass(frozen=True)
class MissionPlan:
    """What the planner chose: the candidates, best first; ``chosen`` the one flown."""

    spec: str
    candidates: tuple[Candidate, ...]
    planned: bool  # False: the spec was inside the fragment already (one candidate: itself)
    seconds: float
    chosen: int = 0
    rejected: tuple[str, ...] = field(default=())  # why candidates tried before the chosen failed

    @property
    def formula(self) -> Formula:
        return self.candidates[self.chosen].formula

    def with_choice(self, k: int, rejected: tuple[str, ...] = ()) -> MissionPlan:
        return MissionPlan(self.spec, self.candidates, self.planned, self.seconds, k, rejected)

    def to_json(self) -> dict[str, object]:
        c = self.candidates[self.chosen]
        return {
            "spec": self.spec,
            "planned": self.planned,
            "plan_seconds": self.seconds,
            "candidates": len(self.candidates),
            "chosen": self.chosen,
            "formula": str(c.formula),
            "choices": list(c.choices),
            "travel_m": c.travel,
            "late_s": c.late,
            "visits": [_visit_json(v) for v in c.visits],
            "rejected": list(self.rejected),
        }

    def lines(self) -> list[str]:
        c = self.candidates[self.chosen]
        out = [
            f"plan: {'planned' if self.planned else 'inside the fragment as written'}; "
            f"{len(self.candidates)} candidate(s) in {1e3 * self.seconds:.1f} ms; flying #{self.chosen + 1}"
        ]
        out += [f"  rejected: {r}" for r in self.rejected]
        out += [f"  choice: {ch}" for ch in c.choices]
        for v in c.visits:
            slack = v.t_to - v.arrive
            out.append(f"  {v.kind:<6} {v.region}  window [{v.t_from:.2f}, {v.t_to:.2f}] s, "
                       f"arrives ~{v.arrive:.2f} s ({slack:+.2f} s to spare)")  # fmt: skip
        out.append(f"  flown as: {c.formula}")
        return out


def _visit_json(v: Visit) -> dict[str, object]:
    return {"region": v.region, "kind": v.kind, "from": v.t_from, "to": v.t_to, "point": list(v.point),
            "arrive_estimate": v.arrive}  # fmt: skip


# ------------------------------------------------------------------ geometry of a requirement


def _region(psi: Formula) -> tuple[list[Literal], tuple[float, float, float] | None]:
    """The literals of a state formula and a point inside it (for travel), if it has one."""
    lits = _psi_literals(psi, str(psi))
    balls = [lit for lit in lits if isinstance(lit, Ball)]
    if balls:
        return lits, balls[0].center
    box = box_of(lits)
    if box is not None and all(math.isfinite(v) for v in (*box[0], *box[1])):
        lo, hi = box
        return lits, ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)
    return lits, None


def _ball_formula(c: tuple[float, float, float], r: float) -> Formula:
    call = Call("dist", (Var("x"), Var("y"), Var("z"), Const(c[0]), Const(c[1]), Const(c[2])))
    return Predicate(call, "<=", Const(math.floor(r * 1e6 + 1e-6) / 1e6))  # to the micrometre


def _goal(psi: Formula) -> tuple[Formula, str | None]:
    """A box goal as its inscribed ball (a strengthening), else ``psi``; and the choice made."""
    try:
        lits, _ = _region(psi)
    except FragmentError:
        return psi, None
    box = box_of(lits)
    if box is None or not all(math.isfinite(v) for v in (*box[0], *box[1])):
        return psi, None
    lo, hi = box
    r = min(hi[i] - lo[i] for i in range(3)) / 2
    if r < MIN_INSCRIBED:
        return psi, None
    c = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)
    return _ball_formula(c, r), f"box goal '{psi}' flown as its inscribed ball (radius {r:.2f} m)"


def _is_safety(psi: Formula) -> bool:
    """Obstacles and walls (a bounded box of half-spaces is a place to be: a goal)."""
    try:
        lits = _psi_literals(psi, str(psi))
    except FragmentError:
        return False
    box = box_of(lits)
    if box is not None and all(math.isfinite(v) for v in (*box[0], *box[1])):
        return False
    return all(isinstance(lit, OutsideBall | OutsideBox | HalfSpace) for lit in lits)


# ------------------------------------------------------------------ atoms and DNF


@dataclass(frozen=True)
class _Atom:
    """One requirement of a DNF term: ``kind`` reach / stay / patrol / hold / fixed."""

    kind: str
    psi: Formula | None
    a: float
    b: float
    c: float = 0.0
    formula: Formula | None = None  # "fixed": kept as written (safety, holds from 0)
    left: Formula | None = None  # "until": its left side, held until the visit to psi


def nnf(f: Formula) -> Formula:
    """``f`` with its negations pushed to the predicates (and to the boxes, whose outside is a
    literal): De Morgan, ``not G = F not``, ``not F = G not``, ``not (a implies b) = a and not b``."""
    if isinstance(f, Not):
        g = f.arg
        if isinstance(g, Not):
            return nnf(g.arg)
        if isinstance(g, Or):
            return And(tuple(nnf(Not(a)) for a in g.args))
        if isinstance(g, And):
            if _is_box(g):
                return f
            return Or(tuple(nnf(Not(a)) for a in g.args))
        if isinstance(g, Implies):
            return And((nnf(g.left), nnf(Not(g.right))))
        if isinstance(g, Always):
            return Eventually(nnf(Not(g.arg)), g.a, g.b)
        if isinstance(g, Eventually):
            return Always(nnf(Not(g.arg)), g.a, g.b)
        return f
    if isinstance(f, And):
        return And(tuple(nnf(a) for a in f.args))
    if isinstance(f, Or):
        return Or(tuple(nnf(a) for a in f.args))
    if isinstance(f, Implies):
        return Or((nnf(Not(f.left)), nnf(f.right)))
    if isinstance(f, Always):
        return Always(nnf(f.arg), f.a, f.b)
    if isinstance(f, Eventually):
        return Eventually(nnf(f.arg), f.a, f.b)
    if isinstance(f, Until):
        return Until(nnf(f.left), nnf(f.right), f.a, f.b)
    return f


def merge_boxes(union: Or) -> Formula | None:
    """The box a union of boxes is, when it is one (an equivalence, :func:`merged_boxes`), else None."""
    try:
        boxes = union_of(union, str(union)).boxes
    except FragmentError:
        return None
    if len(boxes) != 1:
        return None
    lo, hi = boxes[0]
    parts = []
    for k, name in enumerate("xyz"):
        c, h = (lo[k] + hi[k]) / 2, (hi[k] - lo[k]) / 2
        parts.append(Predicate(Call("abs", (BinOp("-", Var(name), Const(c)),)), "<=", Const(h)))
    return And(tuple(parts))


def _is_box(f: Formula) -> bool:
    try:
        lits = _psi_literals(f, str(f))
    except FragmentError:
        return False
    box = box_of(lits)
    return box is not None and all(math.isfinite(v) for v in (*box[0], *box[1]))


def _alternatives(f: Formula) -> list[list[_Atom]]:
    """The DNF of ``f``: a list of alternatives, each a list of atoms (all must hold); beyond
    ``4 MAX_CANDIDATES`` alternatives, :func:`_greedy` chooses (a documented heuristic)."""
    if isinstance(f, And):
        out: list[list[_Atom]] = [[]]
        parts = [_alternatives(arg) for arg in f.args]
        if math.prod(len(p) for p in parts) > 4 * MAX_CANDIDATES:
            return [_greedy(parts)]
        for alts in parts:
            out = [x + y for x in out for y in alts]
        return out
    if isinstance(f, Or):
        return [alt for arg in f.args for alt in _alternatives(arg)]
    if isinstance(f, Implies):
        return _alternatives(Or((Not(f.left), f.right)))
    if isinstance(f, Eventually):
        inner = f.arg
        if isinstance(inner, Or):  # F (A or B) = F A or F B
            return [alt for arg in inner.args for alt in _alternatives(Eventually(arg, f.a, f.b))]
        if isinstance(inner, Eventually):  # F[a:b] F[c:d] = F[a+c:b+d]
            return _alternatives(Eventually(inner.arg, f.a + inner.a, f.b + inner.b))
        if isinstance(inner, Always) and inner.a > 0.0 and math.isfinite(inner.b):
            # F[a:b] G[c:d] phi = F[a+c:b+c] G[0:d-c] phi (the hold's start is the witness)
            held = Always(inner.arg, 0.0, inner.b - inner.a)
            return _alternatives(Eventually(held, f.a + inner.a, f.b + inner.a))
        if isinstance(inner, Always) and inner.a == 0.0 and math.isfinite(inner.b):  # reach and stay
            _check_depth(inner.arg, f)
            return [[_Atom("stay", inner.arg, f.a, f.b, inner.b)]]
        if isinstance(inner, And) and any(not _is_state(x) for x in inner.args):
            raise PlanError(f"'{f}': a conjunction of temporal requirements under eventually is not planned "
                            "(it can still be monitored)")  # fmt: skip
        _check_state(inner, f)
        return [[_Atom("reach", inner, f.a, f.b)]]
    if isinstance(f, Always):
        inner = f.arg
        if isinstance(inner, Always):
            return _alternatives(Always(inner.arg, f.a + inner.a, f.b + inner.b))
        if isinstance(inner, Eventually) and inner.a > 0.0 and math.isfinite(inner.b) and inner.b > inner.a:
            # G[a:b] F[c:d] phi = G[a+c:b+c] F[0:d-c] phi
            visit = Eventually(inner.arg, 0.0, inner.b - inner.a)
            return _alternatives(Always(visit, f.a + inner.a, f.b + inner.a))
        if isinstance(inner, Eventually) and inner.a == 0.0 and math.isfinite(inner.b) and inner.b > 0:
            _check_depth(inner.arg, f)
            _check_state(inner.arg, f)
            return [[_Atom("patrol", inner.arg, f.a, f.b, inner.b)]]
        if isinstance(inner, And) and all(not _is_state(x) for x in inner.args):  # G (A and B) = G A and G B
            return _alternatives(And(tuple(Always(x, f.a, f.b) for x in inner.args)))
        if isinstance(inner, Or):  # a union of boxes: one box (stones in a row), or a corridor
            merged = merge_boxes(inner)
            if merged is not None:
                return _alternatives(Always(merged, f.a, f.b))
            _check_union(inner, f)
            return [[_Atom("fixed", None, f.a, f.b, formula=f)]]
        _check_state(inner, f)
        if f.a <= 0.0 or _is_safety(inner):
            return [[_Atom("fixed", None, f.a, f.b, formula=f)]]
        return [[_Atom("hold", inner, f.a, f.b)]]
    if isinstance(f, Until):
        if isinstance(f.right, Or):  # phi U (A or B) = (phi U A) or (phi U B)
            return [alt for arg in f.right.args for alt in _alternatives(Until(f.left, arg, f.a, f.b))]
        _check_state(f.left, f)
        _check_state(f.right, f)
        return [[_Atom("until", f.right, f.a, f.b, left=f.left)]]
    if _is_state(f):  # a state formula at t = 0
        return [[_Atom("fixed", None, 0.0, 0.0, formula=Always(f, 0.0, 0.0))]]
    raise PlanError(f"'{f}' is outside what the planner handles (it can still be monitored)")


def _greedy(parts: list[list[list[_Atom]]]) -> list[_Atom]:
    """One alternative when there are too many to rank: the conjuncts with one alternative
    kept; of the others, nearest next (from the first places of those kept, else the origin)
    the alternative whose first place is nearest."""
    chosen: list[_Atom] = [a for p in parts if len(p) == 1 for a in p[0]]
    here = next((pt for a in chosen for pt in [_atom_point(a)] if pt is not None), (0.0, 0.0, 0.0))
    open_parts = [p for p in parts if len(p) > 1]
    while open_parts:
        best = None
        for i, p in enumerate(open_parts):
            for alt in p:
                pt = next((q for a in alt for q in [_atom_point(a)] if q is not None), here)
                d = math.dist(here, pt)
                if best is None or d < best[0]:
                    best = (d, i, alt, pt)
        if best is None:
            break
        _, i, alt, here = best
        chosen += alt
        open_parts.pop(i)
    return chosen


def _atom_point(a: _Atom) -> tuple[float, float, float] | None:
    if a.psi is None:
        return None
    try:
        return _region(a.psi)[1]
    except FragmentError:
        return None


def _is_state(f: Formula) -> bool:
    if isinstance(f, Predicate):
        return True
    if isinstance(f, Not | And | Or):
        args = (f.arg,) if isinstance(f, Not) else f.args
        return all(_is_state(a) for a in args)
    return False


def _check_depth(psi: Formula, where: Formula) -> None:
    """Under two temporal operators only a state formula (no third level)."""
    if not _is_state(psi):
        raise PlanError(f"'{where}': three temporal operators deep ('{psi}' under two) is not planned "
                        "(it can still be checked and monitored)")  # fmt: skip


def _check_union(psi: Or, where: Always) -> None:
    """A union held over time is a corridor: boxes only (held from t = 0 by its rows, a
    strengthening: the compiler refuses it when the start is outside)."""
    try:
        union_of(psi, str(where))
    except FragmentError as exc:
        raise PlanError(str(exc)) from None


def _check_state(psi: Formula, where: Formula) -> None:
    """``psi`` must be a conjunction of literals (the fragment's psi)."""
    if isinstance(psi, Or):
        raise PlanError(f"'{where}': a union of regions held over time ('{psi}') is not planned yet: "
                        "write which region when (it can still be checked and monitored)")  # fmt: skip
    try:
        _psi_literals(psi, str(where))
    except FragmentError as exc:
        raise PlanError(str(exc)) from None


# ------------------------------------------------------------------ scheduling


def travel_time(d: float, speed: float, accel: float) -> float:
    """Rest-to-rest time (s) over ``d`` m at most ``speed`` m/s and ``accel`` m/s^2."""
    if d <= 0.0:
        return 0.0
    if d <= speed * speed / accel:
        return 2.0 * math.sqrt(d / accel)
    return d / speed + speed / accel


@dataclass
class _Task:
    atom: _Atom
    point: tuple[float, float, float] | None
    psi: Formula
    a: float
    b: float
    dwell: float = 0.0
    kind: str = "reach"


def _tasks(
    atoms: list[_Atom], width: float = 0.5, horizon: float = math.inf
) -> tuple[list[_Task], list[Formula], list[str]]:
    """Visits to schedule, formulas kept as written, and the choices already made; a patrol's
    visit windows are ``width`` of its period long (module docstring); ``width`` 0: each
    patrol held instead (``G[a:b] phi`` implies ``G[a:b] F[0:c] phi``). Windows past the
    mission's ``horizon`` (s) are cut there."""
    tasks: list[_Task] = []
    fixed: list[Formula] = []
    choices: list[str] = []
    patrols = [a for a in atoms if a.kind == "patrol"]
    for atom in atoms:
        if atom.formula is not None:  # kept as written
            fixed.append(atom.formula)
            continue
        if atom.psi is None:
            continue
        goal, choice = _goal(atom.psi)
        _, point = _region(goal)
        if choice:
            choices.append(choice)
        if atom.kind == "patrol" and width <= 0.0:  # held: reached by a, kept to the end
            end = min(atom.b, horizon)
            tasks.append(_Task(atom, point, goal, atom.a, atom.a, max(0.0, end - atom.a), "hold"))
            choices.append(f"patrol '{atom.psi}' over [{atom.a:g}, {end:g}] s held throughout")
        elif atom.kind == "patrol":
            # windows [s_k, s_k + w], s_k = a + phase + k (c - w): a visit in each keeps every
            # gap within c (the next window ends c after this one starts), the first within
            # [a, a + c], the last after b; several patrols are phased so their windows alternate
            w = width * atom.c
            step = atom.c - w
            phase = step * patrols.index(atom) / len(patrols)
            end = min(atom.b, horizon)
            if (end - atom.a) / step > MAX_VISITS:
                raise PlanError(f"'patrol {atom.psi}' every {atom.c:g} s over [{atom.a:g}, {end:g}] s "
                                f"needs more than {MAX_VISITS} visits")  # fmt: skip
            k, s = 0, atom.a + phase
            while True:
                tasks.append(_Task(atom, point, goal, s, s + w, 0.0, "patrol"))
                if s >= end:
                    break
                k += 1
                s = atom.a + phase + k * step
            choices.append(f"patrol '{atom.psi}' over [{atom.a:g}, {atom.b:g}] s: {k + 1} visits in "
                           f"windows of {w:.2f} s every {step:.2f} s (gaps <= {atom.c:g} s)")  # fmt: skip
        elif atom.kind == "until":
            tasks.append(_Task(atom, point, goal, atom.a, atom.b, 0.0, "until"))
        elif atom.kind == "stay":
            tasks.append(_Task(atom, point, goal, atom.a, atom.b, atom.c, "stay"))
        elif atom.kind == "hold":
            tasks.append(_Task(atom, point, goal, atom.a, atom.a, atom.b - atom.a, "hold"))
        else:
            tasks.append(_Task(atom, point, goal, atom.a, atom.b, 0.0, "reach"))
    return _merged(tasks), fixed, choices


def _merged(tasks: list[_Task]) -> list[_Task]:
    """Reaches of one region whose windows overlap become one visit in the intersection (a
    visit there meets both; ``until`` keeps its left side)."""
    out: list[_Task] = []
    for task in tasks:
        for other in out:
            if (
                task.kind in ("reach", "until")
                and other.kind in ("reach", "until")
                and str(task.psi) == str(other.psi)
                and max(task.a, other.a) <= min(task.b, other.b)
            ):
                other.a, other.b = max(task.a, other.a), min(task.b, other.b)
                if task.kind == "until":
                    other.kind, other.atom = "until", task.atom
                break
        else:
            out.append(task)
    return out


def _past(task: _Task, t_start: float) -> bool:
    """A visit whose window closed before ``t_start`` (re-planning in flight): not scheduled,
    written with its own window (the flight's history says whether it was met)."""
    return t_start > 0.0 and task.kind in ("reach", "until", "patrol") and task.b < t_start


def _simulate(
    order: list[_Task],
    start: np.ndarray,
    speed: float,
    accel: float,
    extra: float = 0.0,
    t_start: float = 0.0,
) -> tuple[float, float, list[float], list[float], list[float]]:
    """Visit ``order`` from ``start`` at ``t_start`` (s) as the synthesis will fly it: each
    visit's term opens when the previous visit's window closes (``opens``, not before its own
    window), and the payload is there ``LEG_OVERHEAD`` + the travel time later (``arrive``);
    each window closes ``extra`` s after the arrival (``due``), within its own. Visits whose
    window closed before ``t_start`` keep their window and cost nothing.

    Returns (travel m, lateness s, opens, arrivals, dues)."""
    prev_end, pos, travel, late = t_start, start, 0.0, 0.0
    opens_l, arrivals, dues = [], [], []
    for task in order:
        if _past(task, t_start):
            opens_l.append(task.a)
            arrivals.append(task.a)
            dues.append(task.b)
            continue
        p = np.asarray(task.point if task.point is not None else pos, dtype=float)
        d = DETOUR * float(np.linalg.norm(p - pos))
        opens = prev_end if task.kind == "stay" else max(prev_end, task.a)
        arrive = opens + LEG_OVERHEAD + travel_time(d, speed, accel)
        if task.kind in ("stay", "hold"):
            arrive = max(arrive, task.a)
        late += max(0.0, arrive - task.b)
        due = min(task.b, arrive + extra) if task.kind not in ("stay", "hold") else arrive
        due = max(due, min(task.b, opens + 1e-3))
        opens_l.append(min(opens, due))
        arrivals.append(arrive)
        dues.append(due)
        travel += d
        prev_end = due + task.dwell if task.kind in ("stay", "hold") else due
        pos = p
    return travel, late, opens_l, arrivals, dues


def _order(
    tasks: list[_Task], start: np.ndarray, speed: float, accel: float, t_start: float = 0.0
) -> list[_Task]:
    """The visit order: by window, the tasks whose windows overlap permuted (exact up to six)."""
    if len(tasks) <= 1:
        return tasks
    # fixed-time tasks (patrol windows, holds, stays) anchor; free reaches are placed among them
    best, best_key = None, (math.inf, math.inf)
    free = ("reach", "stay", "until", "patrol")
    flexible = [t for t in tasks if t.kind in free]
    anchored = sorted([t for t in tasks if t.kind not in free], key=lambda t: (t.a, t.b))
    orders: Iterator[tuple[_Task, ...]]
    if len(flexible) <= 6:
        orders = itertools.permutations(flexible)
    else:  # by deadline, then by opening: a documented heuristic beyond six
        orders = iter([tuple(sorted(flexible, key=lambda t: (t.b, t.a))),
                       tuple(sorted(flexible, key=lambda t: (t.a, t.b)))])  # fmt: skip
    after = _precedence(tasks)
    for perm in orders:
        order = _merge(list(perm), anchored)
        if after and not _respects(order, after):
            if len(flexible) <= 6:
                continue  # the exact search: orders that visit a region while an until forbids it are out
            order = _respected(order, after)
        travel, late, _, _, _ = _simulate(order, start, speed, accel, 0.0, t_start)
        key = (late, travel)
        if key < best_key:
            best, best_key = order, key
    return best if best is not None else tasks


def _precedence(tasks: list[_Task]) -> dict[int, set[int]]:
    """``phi until psi`` with an avoid-type ``phi`` forbids ``phi``'s region until ``psi`` is
    visited: every visit whose place lies in that region must come after the until's visit.
    Returns, by task id, the ids of the until tasks it must follow."""
    out: dict[int, set[int]] = {}
    for u in tasks:
        if u.kind != "until" or u.atom.left is None:
            continue
        try:
            lits = _psi_literals(u.atom.left, str(u.atom.left))
        except FragmentError:
            continue
        for task in tasks:
            inside = task.point is not None and any(lit.value(np.asarray(task.point)) < 0 for lit in lits)
            if task is not u and inside:
                out.setdefault(id(task), set()).add(id(u))
    return out


def _respects(order: list[_Task], after: dict[int, set[int]]) -> bool:
    seen: set[int] = set()
    for task in order:
        if not after.get(id(task), set()) <= seen:
            return False
        seen.add(id(task))
    return True


def _respected(order: list[_Task], after: dict[int, set[int]]) -> list[_Task]:
    """``order`` with each visit moved just after the untils it must follow (a stable fix)."""
    out: list[_Task] = []
    waiting = list(order)
    while waiting:
        done = {id(t) for t in out}
        k = next((i for i, t in enumerate(waiting) if after.get(id(t), set()) <= done), 0)
        out.append(waiting.pop(k))
    return out


def _merge(flexible: list[_Task], anchored: list[_Task]) -> list[_Task]:
    """Interleave the free reaches (in their order) with the anchored visits by deadline."""
    out: list[_Task] = []
    i = 0
    for task in anchored:
        while i < len(flexible) and flexible[i].a <= task.a + 1e-9:
            out.append(flexible[i])
            i += 1
        out.append(task)
    out.extend(flexible[i:])
    return out


def _window_fmt(v: float) -> str:
    return f"{v:.3f}".rstrip("0").rstrip(".")


def _schedule(
    order: list[_Task], start: np.ndarray, speed: float, accel: float, horizon: float, t_start: float = 0.0
) -> tuple[list[Formula], list[Visit], list[str], float, float]:
    """The fragment's formulas for the visits in ``order``: windows narrowed inside their own so
    that each opens when the previous closes (the synthesis then flies one leg after the
    other); the spare time of the tightest window shared evenly among the visits."""
    _, _, _, arr, _ = _simulate(order, start, speed, accel, 0.0, t_start)
    spare = min((t.b - a for t, a in zip(order, arr, strict=True) if not _past(t, t_start)), default=0.0)
    extra = min(MAX_EXTRA, max(1.0, spare / max(1, len(order))))
    travel, late, opens_l, arrivals, dues = _simulate(order, start, speed, accel, extra, t_start)
    formulas: list[Formula] = []
    visits: list[Visit] = []
    choices: list[str] = []
    for task, opens, arrive, due in zip(order, opens_l, arrivals, dues, strict=True):
        if _past(task, t_start):  # its own window: the flight's history judges it
            if task.kind == "until" and task.atom.left is not None:
                formulas.append(Until(task.atom.left, task.psi, task.a, task.b))
            else:
                formulas.append(Eventually(task.psi, task.a, task.b))
            continue
        if task.kind in ("reach", "until", "patrol"):
            if task.kind == "until" and task.atom.left is not None:
                formulas.append(Until(task.atom.left, task.psi, *_inward(opens, due)))
            else:
                formulas.append(Eventually(task.psi, *_inward(opens, due)))
            visits.append(Visit(str(task.psi), opens, due, task.kind, _pt(task.point), arrive))
        elif task.kind == "stay":
            tau = min(task.b, max(task.a, due))
            formulas.append(Eventually(task.psi, *_inward(min(opens, tau), tau)))
            formulas.append(Always(task.psi, *_outward(tau, tau + task.dwell)))
            visits.append(Visit(str(task.psi), opens, tau + task.dwell, "stay", _pt(task.point), arrive))
            choices.append(f"reach and stay '{task.atom.psi}': enter by {tau:.2f} s, "
                           f"hold to {tau + task.dwell:.2f} s")  # fmt: skip
        else:  # hold: reached by its window's start, held over it
            formulas.append(Eventually(task.psi, *_inward(min(opens, task.a), task.a)))
            formulas.append(Always(task.psi, *_outward(task.a, task.a + task.dwell)))
            visits.append(Visit(str(task.psi), task.a, task.a + task.dwell, "hold", _pt(task.point), arrive))
    return formulas, visits, choices, travel, late


def _inward(a: float, b: float) -> tuple[float, float]:
    """An eventually window written to the millisecond inside ``[a, b]`` (a visit in it is one
    in ``[a, b]``: rounding never loosens the spec)."""
    lo, hi = math.ceil(a * 1e3 - 1e-9) / 1e3, math.floor(b * 1e3 + 1e-9) / 1e3
    return (lo, hi) if lo <= hi else (a, b)


def _outward(a: float, b: float) -> tuple[float, float]:
    """An always window written to the millisecond around ``[a, b]`` (holding it holds ``[a, b]``)."""
    return max(0.0, math.floor(a * 1e3 + 1e-9) / 1e3), math.ceil(b * 1e3 - 1e-9) / 1e3


def _pt(p: tuple[float, float, float] | None) -> tuple[float, float, float]:
    return (math.nan, math.nan, math.nan) if p is None else (float(p[0]), float(p[1]), float(p[2]))


# ------------------------------------------------------------------ the planner


def plan_spec(
    formula: Formula,
    start: np.ndarray,
    horizon: float,
    speed: float = 1.5,
    accel: float = 1.0,
    t_start: float = 0.0,
) -> MissionPlan:
    """Every choice ``formula`` leaves open, made (module docstring): its candidates, best first.

    ``start`` (world, m) the payload's position at ``t_start`` (s; 0 before the flight, the
    current time when re-planning in flight), ``horizon`` (s) the mission's duration,
    ``speed`` (m/s) and ``accel`` (m/s^2) the travel estimate's limits.

    Raises
    ------
    PlanError
        When the spec has a subformula the planner cannot bring into the fragment (named).
    """
    t0 = time.perf_counter()
    start = np.asarray(start, dtype=float)
    try:  # inside the fragment as written, its visits in sequence: nothing to choose
        if t_start <= 0.0 and _in_sequence(analyse(formula)):
            cand = Candidate(formula, (), (), 0.0, 0.0)
            return MissionPlan(str(formula), (cand,), False, time.perf_counter() - t0)
    except FragmentError:
        pass
    alternatives = _alternatives(nnf(formula))
    if len(alternatives) > MAX_CANDIDATES:
        alternatives = alternatives[:MAX_CANDIDATES]
    candidates: list[Candidate] = []
    reasons: list[str] = []
    widths = (0.5, 1 / 3, 0.25, 0.0)  # a patrol's visit windows (shares of its period), or held
    variants = [(k, atoms, w) for k, atoms in enumerate(alternatives)
                for w in (widths if any(a.kind == "patrol" for a in atoms) else (0.5,))]  # fmt: skip
    for k, atoms, width in variants:
        try:
            tasks, fixed, choices = _tasks(atoms, width, horizon)
            order = _order(tasks, start, speed, accel, t_start)
            formulas, visits, more, travel, late = _schedule(order, start, speed, accel, horizon, t_start)
            body = fixed + formulas
            f = body[0] if len(body) == 1 else And(tuple(body))
            analyse(f)
        except FragmentError as exc:
            reasons.append(str(exc))
            continue
        if len(alternatives) > 1:
            choices = [f"branch {k + 1} of {len(alternatives)}: {_branch_text(atoms)}", *choices]
        candidates.append(Candidate(f, tuple(choices + more), tuple(visits), travel, late))
    if not candidates:
        raise PlanError(reasons[0] if reasons else f"'{formula}': nothing to plan")
    candidates.sort(key=lambda c: c.key)
    return MissionPlan(str(formula), tuple(candidates), True, time.perf_counter() - t0)


def _in_sequence(fragment: Fragment) -> bool:
    """No two different places must be reached in overlapping windows (else an order is
    chosen), and no box is a goal (it is flown as its inscribed ball, with a planned tube)."""
    reaches = [(q.literal, a, b) for q in fragment.requirements if isinstance(q.literal, Ball)
               for a, b, _ in q.reach]  # fmt: skip
    for (l1, a1, b1), (l2, a2, b2) in itertools.combinations(reaches, 2):
        if l1 != l2 and max(a1, a2) < min(b1, b2) - 1e-9:
            return False
    faces: dict[str, int] = {}
    for q in fragment.requirements:
        if isinstance(q.literal, HalfSpace):
            for _, _, src in q.reach:
                faces[src] = faces.get(src, 0) + 1
    return all(n < 6 for n in faces.values())


def _branch_text(atoms: list[_Atom]) -> str:
    parts = []
    for a in atoms:
        if a.kind == "fixed":
            continue
        parts.append(f"{a.kind} {a.psi}")
    return "; ".join(parts) or "as written"


__all__ = ["Candidate", "MissionPlan", "PlanError", "Visit", "plan_spec", "travel_time"]
