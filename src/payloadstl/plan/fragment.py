"""STL -> typed literals: the fragment of the paper that barriers can enforce.

The fragment (paper, eqs. psi and phi)::

    psi ::= mu | not mu | psi and psi
    phi ::= always[a:b] psi | eventually[a:b] psi | psi until[a:b] psi | phi and phi

with predicates ``mu`` on the payload position ``x, y, z`` (world, m):

- ``dist(x, y, z, cx, cy, cz) <= R`` (a :class:`Ball`; ``>=`` or ``not`` gives an
  :class:`OutsideBall`),
- ``norminf(...) <= L`` and ``abs(...) <= L`` over affine arguments (a box: six
  :class:`HalfSpace` literals),
- any comparison affine in ``x, y, z`` (a :class:`HalfSpace`).

:func:`analyse` runs once per spec; its :class:`Fragment` lists every literal with the
windows in which the spec requires it (to reach, to hold, or as the left side of an
until). :mod:`payloadstl.barriers.synthesis` plans the temporal functions from it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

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
    Or,
    Predicate,
    Until,
    Var,
)

POSITION = ("x", "y", "z")
Vec3 = tuple[float, float, float]


class FragmentError(SpecError):
    """A formula outside the fragment that barriers can enforce (it can still be monitored)."""


@dataclass(frozen=True)
class Ball:
    """Inside the ball ``||r - center|| <= radius`` (m, world)."""

    center: Vec3
    radius: float
    text: str = field(default="", compare=False)

    @property
    def bound(self) -> float:
        """The constant of the predicate (the radius), m."""
        return self.radius

    def value(self, r: np.ndarray) -> float:
        """Signed satisfaction at position r (>= 0 inside), m."""
        return self.radius - float(np.linalg.norm(np.asarray(r) - np.asarray(self.center)))

    def negated(self) -> OutsideBall:
        return OutsideBall(self.center, self.radius, f"not {self.text}")


@dataclass(frozen=True)
class OutsideBall:
    """Outside the ball ``||r - center|| >= radius`` (an obstacle), m, world."""

    center: Vec3
    radius: float
    text: str = field(default="", compare=False)

    @property
    def bound(self) -> float:
        return self.radius

    def value(self, r: np.ndarray) -> float:
        return float(np.linalg.norm(np.asarray(r) - np.asarray(self.center))) - self.radius

    def negated(self) -> Ball:
        return Ball(self.center, self.radius, f"not {self.text}")


@dataclass(frozen=True)
class HalfSpace:
    """``normal . r <= offset`` with a unit normal (m, world)."""

    normal: Vec3
    offset: float
    text: str = field(default="", compare=False)

    @property
    def bound(self) -> float:
        return self.offset

    def value(self, r: np.ndarray) -> float:
        return self.offset - float(np.dot(self.normal, r))

    def negated(self) -> HalfSpace:
        n = (-self.normal[0], -self.normal[1], -self.normal[2])
        return HalfSpace(n, -self.offset, f"not {self.text}")


@dataclass(frozen=True)
class OutsideBox:
    """Outside the axis-aligned box ``lo <= r <= hi`` (a box obstacle), m, world.

    Its value is the signed exterior distance: ``|r - clamp(r, lo, hi)|`` outside, minus the
    distance to the nearest face inside (continuous, >= 0 exactly outside).
    """

    lo: Vec3
    hi: Vec3
    text: str = field(default="", compare=False)

    @property
    def bound(self) -> float:
        return 0.0

    @property
    def center(self) -> Vec3:
        return _vec3([(a + b) / 2 for a, b in zip(self.lo, self.hi, strict=True)])

    @property
    def radius(self) -> float:
        """The half-diagonal: the box lies inside the ball of this radius about its centre, m."""
        return 0.5 * math.dist(self.lo, self.hi)

    def value(self, r: np.ndarray) -> float:
        return box_exterior_distance(np.asarray(r, dtype=float), self.lo, self.hi)

    def negated(self) -> OutsideBox:
        raise FragmentError(f"'not ({self.text})' (inside a box) is written as the box itself")


@dataclass(frozen=True)
class InsideUnion:
    """Inside at least one of the axis-aligned boxes ``lo_k <= r <= hi_k`` (a corridor, stepping
    stones), m, world: a region to stay in, held over a window from t = 0.

    Its value is the STL robustness of the disjunction: the largest over the boxes of the
    least margin of the box's six faces (inside a box: the distance to its nearest face; so a
    lower bound of the distance to the union's boundary, negative outside every box).
    """

    boxes: tuple[tuple[Vec3, Vec3], ...]
    text: str = field(default="", compare=False)

    @property
    def bound(self) -> float:
        return 0.0

    @property
    def label(self) -> str:
        """The text, shortened for messages when the union is long."""
        if len(self.text) <= 120:
            return self.text
        return f"{self.text[:80]} ... ({len(self.boxes)} boxes)"

    @property
    def lo(self) -> Vec3:
        """The union's bounding box, lower corner (m)."""
        return _vec3([min(b[0][i] for b in self.boxes) for i in range(3)])

    @property
    def hi(self) -> Vec3:
        """The union's bounding box, upper corner (m)."""
        return _vec3([max(b[1][i] for b in self.boxes) for i in range(3)])

    @property
    def center(self) -> Vec3:
        return _vec3([(a + b) / 2 for a, b in zip(self.lo, self.hi, strict=True)])

    @property
    def radius(self) -> float:
        """The bounding box's half-diagonal, m."""
        return 0.5 * math.dist(self.lo, self.hi)

    def value(self, r: np.ndarray) -> float:
        p = np.asarray(r, dtype=float)
        return max(_box_robustness(p, lo, hi) for lo, hi in self.boxes)

    def negated(self) -> InsideUnion:
        raise FragmentError(f"'not ({self.text})' (outside a union of boxes) is not in the fragment: "
                            "write the obstacles one by one")  # fmt: skip


def _box_robustness(p: np.ndarray, lo: Vec3, hi: Vec3) -> float:
    """STL robustness of ``lo <= p <= hi``: the least of the six faces' margins, m."""
    return float(min(np.min(p - np.asarray(lo)), np.min(np.asarray(hi) - p)))


def box_exterior_distance(r: np.ndarray, lo: Vec3, hi: Vec3) -> float:
    """Signed distance (m) from ``r`` to the box ``[lo, hi]``: positive outside, negative inside."""
    lo_a, hi_a = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    q = np.clip(r, lo_a, hi_a)
    out = float(np.linalg.norm(r - q))
    if out > 0.0:
        return out
    return -float(min(np.min(r - lo_a), np.min(hi_a - r)))


def box_of(lits: list[Literal]) -> tuple[Vec3, Vec3] | None:
    """``(lo, hi)`` when ``lits`` are the half-spaces of one axis-aligned box (each axis bounded
    on both sides, or a face left open at infinity), else None."""
    if not lits or not all(isinstance(h, HalfSpace) for h in lits):
        return None
    lo, hi = [-math.inf] * 3, [math.inf] * 3
    for h in lits:
        if not isinstance(h, HalfSpace):
            return None
        n = np.asarray(h.normal)
        axis = int(np.argmax(np.abs(n)))
        if abs(abs(n[axis]) - 1.0) > 1e-9:
            return None
        if n[axis] > 0:
            hi[axis] = min(hi[axis], h.offset)
        else:
            lo[axis] = max(lo[axis], -h.offset)
    if any(lo[i] >= hi[i] for i in range(3)):
        return None
    return _vec3(lo), _vec3(hi)


Literal = Ball | OutsideBall | HalfSpace | OutsideBox | InsideUnion

#: A window ``(a, b, source text)`` in seconds; ``b`` may be inf (resolved by the synthesis).
Window = tuple[float, float, str]


@dataclass(frozen=True)
class Requirement:
    """Everything the spec asks of one literal.

    Attributes
    ----------
    literal : Literal
    reach : tuple of Window
        Windows in which it must be reached (``eventually``, right side of ``until``).
    hold : tuple of Window
        Windows over which it must hold (``always``).
    until_left_of : tuple of tuple of Literal
        For each ``until`` it is the left side of: the literals of its right side.
    """

    literal: Literal
    reach: tuple[Window, ...] = ()
    hold: tuple[Window, ...] = ()
    until_left_of: tuple[tuple[Literal, ...], ...] = ()


@dataclass(frozen=True)
class Fragment:
    """The literals of a spec in the barrier fragment, in the order the spec names them."""

    requirements: tuple[Requirement, ...]

    def waypoints(self) -> tuple[Ball, ...]:
        """Every ball literal (places the payload must reach or stay in)."""
        return tuple(q.literal for q in self.requirements if isinstance(q.literal, Ball))

    def safe_halfspaces(self) -> tuple[HalfSpace, ...]:
        """Half-spaces that must hold from t = 0 (the safe region's walls)."""
        return tuple(
            q.literal
            for q in self.requirements
            if isinstance(q.literal, HalfSpace) and any(a == 0 for a, _, _ in q.hold)
        )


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


def _vec3(values: np.ndarray | list[float]) -> Vec3:
    return (float(values[0]), float(values[1]), float(values[2]))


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
                    if bound <= 0:
                        raise FragmentError(f"predicate '{text}': the radius must be positive")
                    ball = Ball(_vec3(centre), float(bound), text)  # type: ignore[arg-type]
                    return [ball if inside else OutsideBall(ball.center, ball.radius, text)]
            if not inside and inner.name == "norminf":  # norminf(...) >= L: outside the box
                box = box_of(literals_of_predicate(Predicate(inner, "<=", outer)))
                if box is not None and all(math.isfinite(v) for v in (*box[0], *box[1])):
                    return [OutsideBox(box[0], box[1], text)]
            if inside and inner.name in ("norminf", "abs"):
                out: list[Literal] = []
                for arg in inner.args:
                    aff = _affine(arg, f"predicate '{text}'")
                    if aff is None or not aff[0].any():
                        break
                    coef, c0 = aff
                    norm = float(np.linalg.norm(coef))
                    for sign in (1.0, -1.0):  # +-(coef . r + c0) <= bound
                        out.append(HalfSpace(_vec3(sign * coef / norm), (bound - sign * c0) / norm, text))
                else:
                    return out
    lhs = _affine(small, f"predicate '{text}'")
    rhs = _affine(big, f"predicate '{text}'")
    if lhs is not None and rhs is not None:
        coef, c0 = lhs[0] - rhs[0], lhs[1] - rhs[1]  # coef . r + c0 <= 0
        norm = float(np.linalg.norm(coef))
        if norm == 0:
            raise FragmentError(f"predicate '{text}' does not depend on the position x, y, z")
        return [HalfSpace(_vec3(coef / norm), -c0 / norm, text)]
    raise FragmentError(
        f"predicate '{text}' is not in the barrier fragment: use dist(x, y, z, cx, cy, cz) <= R, "
        "norminf(...) <= L, abs(...) <= L or a comparison affine in x, y, z "
        "(any formula can still be monitored with payloadstl check)"
    )


def _psi_literals(f: Formula, context: str) -> list[Literal]:
    if isinstance(f, Predicate):
        return literals_of_predicate(f)
    if isinstance(f, Not) and isinstance(f.arg, Predicate | And):
        lits = _psi_literals(f.arg, context)
        if len(lits) == 1:
            return [lits[0].negated()]
        box = box_of(lits)
        if box is None or not all(math.isfinite(v) for v in (*box[0], *box[1])):
            raise FragmentError(f"'{f}' is not the outside of a bounded axis-aligned box: not in the "
                                "fragment (it can still be monitored)")  # fmt: skip
        return [OutsideBox(box[0], box[1], str(f))]
    if isinstance(f, And):
        return [lit for a in f.args for lit in _psi_literals(a, context)]
    if isinstance(f, Or):
        return [union_of(f, context)]
    raise FragmentError(
        f"subformula '{f}' inside '{context}' is outside the barrier fragment "
        "(under a temporal operator only predicates, their negations and 'and' are allowed)"
    )


#: The most boxes a corridor may have (each control step looks at every box; planning checks
#: them at every sampled point).
MAX_UNION_BOXES = 64


def union_of(f: Or, context: str) -> InsideUnion:
    """The :class:`InsideUnion` of a disjunction of bounded axis-aligned boxes.

    Raises
    ------
    FragmentError
        When a disjunct is not such a box (named in the message).
    """
    if len(f.args) > MAX_UNION_BOXES:
        raise FragmentError(
            f"the union inside '{context[:80]}' has {len(f.args)} regions; at most {MAX_UNION_BOXES} boxes "
            "are kept by the corridor's rows (merge boxes that line up, or split the mission)"
        )
    boxes = []
    for arg in f.args:
        try:
            box = box_of(_psi_literals(arg, context))
        except FragmentError:
            box = None
        if box is None or not all(math.isfinite(v) for v in (*box[0], *box[1])):
            raise FragmentError(
                f"'{arg}' in the union '{f}' (inside '{context}') is not a bounded axis-aligned box: a "
                "union held over time is enforced for boxes only (it can still be monitored)"
            )
        boxes.append(box)
    return InsideUnion(merged_boxes(tuple(dict.fromkeys(boxes))), str(f))


def merged_boxes(boxes: tuple[tuple[Vec3, Vec3], ...]) -> tuple[tuple[Vec3, Vec3], ...]:
    """The same union with fewer boxes (an equivalence): two boxes with the same extent on two
    axes whose intervals on the third overlap or touch are one box; merged until no pair merges."""
    out = [[list(lo), list(hi)] for lo, hi in boxes]
    changed = True
    while changed and len(out) > 1:
        changed = False
        for i in range(len(out)):
            for j in range(i + 1, len(out)):
                (lo1, hi1), (lo2, hi2) = out[i], out[j]
                same = [k for k in range(3) if abs(lo1[k] - lo2[k]) < 1e-9 and abs(hi1[k] - hi2[k]) < 1e-9]
                if len(same) < 2:
                    continue
                k = next((k for k in range(3) if k not in same), same[0])
                if max(lo1[k], lo2[k]) <= min(hi1[k], hi2[k]) + 1e-9:
                    lo1[k], hi1[k] = min(lo1[k], lo2[k]), max(hi1[k], hi2[k])
                    out.pop(j)
                    changed = True
                    break
            if changed:
                break
    return tuple((_vec3(lo), _vec3(hi)) for lo, hi in out)


def _no_union(lits: list[Literal], f: Formula) -> list[Literal]:
    if any(isinstance(lit, InsideUnion) for lit in lits):
        raise FragmentError(
            f"'{f}': a union of regions to reach is a choice: the planner makes it "
            "(payloadstl plan); the barrier fragment holds a union, it does not reach one"
        )
    return lits


def analyse(formula: Formula) -> Fragment:
    """The literals of ``formula`` and what the spec requires of each.

    Raises
    ------
    FragmentError
        For a subformula outside the fragment (named in the message); such a spec can
        still be monitored.
    """
    reach: dict[Literal, list[Window]] = {}
    hold: dict[Literal, list[Window]] = {}
    left_of: dict[Literal, list[tuple[Literal, ...]]] = {}
    order: dict[Literal, None] = {}

    def touch(lit: Literal) -> Literal:
        order.setdefault(lit, None)
        return lit

    def top(f: Formula) -> None:
        if isinstance(f, And):
            for a in f.args:
                top(a)
            return
        if isinstance(f, Always | Eventually):
            table = hold if isinstance(f, Always) else reach
            lits = _psi_literals(f.arg, str(f))
            for lit in lits if isinstance(f, Always) else _no_union(lits, f):
                table.setdefault(touch(lit), []).append((f.a, f.b, str(f)))
            return
        if isinstance(f, Until):
            right = tuple(_no_union(_psi_literals(f.right, str(f)), f))
            for lit in right:
                reach.setdefault(touch(lit), []).append((f.a, f.b, str(f)))
            for lit in _psi_literals(f.left, str(f)):
                left_of.setdefault(touch(lit), []).append(right)
            return
        raise FragmentError(
            f"'{f}' is outside the barrier fragment: the mission must be a conjunction of "
            "always/eventually/until over conjunctions of predicates (it can still be monitored)"
        )

    top(formula)
    return Fragment(
        tuple(
            Requirement(
                lit,
                tuple(reach.get(lit, ())),
                tuple(hold.get(lit, ())),
                tuple(left_of.get(lit, ())),
            )
            for lit in order
        )
    )


def conjuncts_of(formula: Formula) -> tuple[Formula, ...]:
    """The top-level conjuncts of ``formula`` (nested ``and`` flattened)."""
    if isinstance(formula, And):
        return tuple(c for a in formula.args for c in conjuncts_of(a))
    return (formula,)


def is_safety_literal(lit: Literal, start: np.ndarray) -> bool:
    """A literal the payload starts inside (so that holding it from t = 0 is a safety
    requirement, not a reach)."""
    return lit.value(np.asarray(start, dtype=float)) >= 0.0


def safety_conjuncts(formula: Formula, start: np.ndarray) -> tuple[Formula, ...]:
    """The spec's safety conjuncts: top-level ``always[0:b] psi`` with ``psi`` a conjunction
    of literals the payload starts inside (obstacles, walls, floors, ceilings, safe boxes;
    docs/controller.md, "Safety rows"). A conjunct outside the fragment is not one."""
    out = []
    for f in conjuncts_of(formula):
        if not (isinstance(f, Always) and f.a <= 0.0):
            continue
        try:
            lits = _psi_literals(f.arg, str(f))
        except FragmentError:
            continue
        if lits and all(is_safety_literal(lit, start) for lit in lits):
            out.append(f)
    return tuple(out)


def resolve_end(a: float, b: float, horizon: float) -> float:
    """The end of a window ``[a, b]`` with an unbounded ``b`` cut at the mission horizon."""
    return b if math.isfinite(b) else max(horizon, a)
