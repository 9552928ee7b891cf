"""Collision-free paths for the payload: planned by OMPL, smoothed, checked for clearance.

A reach leg from the point the payload is held at (the start, or the previous stop) to
a stop's centre needs a path around the mission's obstacles (outside-ball and outside-box
literals), inside its half-spaces (boxes, floors) and corridors (a union of boxes held,
:class:`Corridor`) and above the ground. When one obstacle blocks the
straight leg, :func:`plan_leg` takes the exact shortest path around it
(:func:`around_sphere`: tangent, arc, tangent on the ball inflated by the tube's radius
and the clearance) if that keeps clear of the others. Otherwise it asks OMPL's
RRT-Connect (Kuffner and LaValle 2000; the ``ompl`` wheel) for a path whose every point
keeps a clearance from each obstacle, seeded so that a compiled mission is replayable,
shortens it with OMPL's path simplifier, rounds its corners with a C^2 cubic spline
(scipy's ``CubicSpline``, chord-length parameter u) through points a corner length
before and after each vertex (the longest of 2, 1, 0.5, 0.25, 0.1 m whose curve keeps the
clearance, checked every 5 cm), and keeps the quickest of three seeds (each stopped after
``iterations`` planner iterations, so that a compiled mission does not depend on the
machine's load) (length plus a cost
of its sharpest bend). The planner inflates the clearance by 0.25 m away from the ends so
that rounding has room.

:class:`GeometricPath` is the result as a frozen, picklable piecewise cubic
``p(u), p'(u), p''(u)`` (world m, u in m; |p'| ~ 1). A straight leg is the special case
of one linear piece.
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from payloadstl.errors import BackendUnavailable, SpecError

Vec3 = tuple[float, float, float]
#: A point: a sequence of three floats or an array (3,), world m.
Point = Sequence[float] | np.ndarray


class PathError(SpecError):
    """No path with the clearance the tube needs (the message names the leg and what blocks it)."""


@dataclass(frozen=True)
class Sphere:
    """An obstacle: a ball the payload must stay out of (world m)."""

    center: Vec3
    radius: float
    text: str = ""


@dataclass(frozen=True)
class Block:
    """An obstacle: an axis-aligned box ``lo <= r <= hi`` the payload must stay out of (world m).

    ``center`` and ``radius`` (the half-diagonal) bound it by a ball, for the planner's bounds.
    """

    lo: Vec3
    hi: Vec3
    text: str = ""

    @property
    def center(self) -> Vec3:
        lo, hi = self.lo, self.hi
        return (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2]))

    @property
    def radius(self) -> float:
        return 0.5 * math.dist(self.lo, self.hi)

    def distance(self, p: Point) -> float:
        """Signed distance from ``p`` to the box's surface (m; negative inside)."""
        out2, inside = 0.0, math.inf
        for i in range(3):
            q = float(p[i])
            if q < self.lo[i]:
                out2 += (self.lo[i] - q) ** 2
            elif q > self.hi[i]:
                out2 += (q - self.hi[i]) ** 2
            else:
                inside = min(inside, q - self.lo[i], self.hi[i] - q)
        return math.sqrt(out2) if out2 > 0.0 else -inside


@dataclass(frozen=True)
class Corridor:
    """A region to stay in: the union of axis-aligned boxes ``lo_k <= r <= hi_k`` (world m).

    Its :meth:`distance` is positive inside (the free side, as an obstacle's is outside):
    the largest over the boxes of the least face margin, a lower bound of the distance to
    the union's boundary. ``center`` and ``radius`` bound it by a ball.
    """

    boxes: tuple[tuple[Vec3, Vec3], ...]
    text: str = ""

    @property
    def lo(self) -> Vec3:
        lo = [min(b[0][i] for b in self.boxes) for i in range(3)]
        return (lo[0], lo[1], lo[2])

    @property
    def hi(self) -> Vec3:
        hi = [max(b[1][i] for b in self.boxes) for i in range(3)]
        return (hi[0], hi[1], hi[2])

    @property
    def center(self) -> Vec3:
        lo, hi = self.lo, self.hi
        return (0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), 0.5 * (lo[2] + hi[2]))

    @property
    def radius(self) -> float:
        return 0.5 * math.dist(self.lo, self.hi)

    def distance(self, p: Point) -> float:
        """Signed depth of ``p`` in the union (m; negative outside every box)."""
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        best = -math.inf
        for (l0, l1, l2), (h0, h1, h2) in self.boxes:
            best = max(best, min(x - l0, h0 - x, y - l1, h1 - y, z - l2, h2 - z))
        return best


Obstacle = Sphere | Block | Corridor


def surface_distance(p: Point, obstacle: Obstacle) -> float:
    """Signed distance (m) from ``p`` to an obstacle's surface (negative inside)."""
    if isinstance(obstacle, Block | Corridor):
        return obstacle.distance(p)
    return math.dist(p, obstacle.center) - obstacle.radius


@dataclass(frozen=True)
class Wall:
    """A half-space the payload must stay in: ``normal . r <= offset`` (unit normal, m)."""

    normal: Vec3
    offset: float
    text: str = ""


@dataclass(frozen=True)
class GeometricPath:
    """A C^2 piecewise cubic curve ``p(u)`` for u in [0, length] (world m).

    ``knots`` are the piece boundaries (m); ``coef[k][d]`` the four coefficients of axis d
    on piece k, highest power first, in ``(u - knots[k])``.
    """

    knots: tuple[float, ...]
    coef: tuple[tuple[tuple[float, float, float, float], ...], ...]

    @property
    def length(self) -> float:
        return self.knots[-1]

    @classmethod
    def straight(cls, a: Point, b: Point) -> GeometricPath:
        """The segment from a to b, parametrised by arc length."""
        d = [float(b[i]) - float(a[i]) for i in range(3)]
        n = math.sqrt(sum(x * x for x in d))
        u = [x / n for x in d] if n > 0 else [0.0, 0.0, 0.0]
        piece = tuple((0.0, 0.0, u[i], float(a[i])) for i in range(3))
        return cls((0.0, max(n, 0.0)), (piece,))

    @classmethod
    def through(cls, points: np.ndarray, start_dir: np.ndarray, end_dir: np.ndarray) -> GeometricPath:
        """The clamped cubic spline through ``points`` (m, (K, 3)), chord-length parameter."""
        from scipy.interpolate import CubicSpline

        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        u = np.concatenate([[0.0], np.cumsum(seg)])
        spline = CubicSpline(u, points, bc_type=((1, start_dir), (1, end_dir)), axis=0)
        c = spline.c  # (4, pieces, 3)
        coef = tuple(
            tuple(
                (float(c[0, k, d]), float(c[1, k, d]), float(c[2, k, d]), float(c[3, k, d])) for d in range(3)
            )
            for k in range(c.shape[1])
        )
        return cls(tuple(float(x) for x in u), coef)

    def eval(self, u: float) -> tuple[Vec3, Vec3, Vec3]:
        """``(p, p', p'')`` at parameter u (clamped to [0, length]): m, 1, 1/m."""
        u = min(max(u, 0.0), self.knots[-1])
        k = min(max(bisect.bisect_right(self.knots, u) - 1, 0), len(self.coef) - 1)
        h = u - self.knots[k]
        out_p, out_d, out_dd = [], [], []
        for c3, c2, c1, c0 in self.coef[k]:
            out_p.append(c0 + h * (c1 + h * (c2 + h * c3)))
            out_d.append(c1 + h * (2.0 * c2 + 3.0 * h * c3))
            out_dd.append(2.0 * c2 + 6.0 * h * c3)
        return tuple(out_p), tuple(out_d), tuple(out_dd)  # type: ignore[return-value]

    def samples(self, step: float = 0.05) -> np.ndarray:
        """Points every ``step`` m of parameter (both ends included), (K, 3)."""
        n = max(2, math.ceil(self.length / step) + 1)
        return np.array([self.eval(u)[0] for u in np.linspace(0.0, self.length, n)])

    def curvature(self, step: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
        """``(u, |p''(u)|)`` every ``step`` m of parameter, both ends included (m, 1/m)."""
        n = max(2, math.ceil(self.length / step) + 1)
        us = np.linspace(0.0, self.length, n)
        out = np.empty(n)
        for i, u in enumerate(us):
            dd = self.eval(float(u))[2]
            out[i] = math.sqrt(dd[0] ** 2 + dd[1] ** 2 + dd[2] ** 2)
        return us, out

    def max_curvature(self, step: float = 0.05) -> float:
        """Largest |p''| along the curve (1/m; the curvature when |p'| = 1)."""
        return float(self.curvature(step)[1].max())


def _point(p: Point) -> str:
    return "(" + ", ".join(f"{float(c):.3g}" for c in p) + ")"


def clearance(p: Point, spheres: Sequence[Obstacle]) -> tuple[float, int]:
    """Smallest distance (m) from point p to an obstacle's surface, and that obstacle's index."""
    best, k = math.inf, -1
    for i, s in enumerate(spheres):
        d = surface_distance(p, s)
        if d < best:
            best, k = d, i
    return best, k


def segment_clearance(a: Point, b: Point, sphere: Obstacle) -> float:
    """Distance (m) from the segment [a, b] to the obstacle's surface (negative: it crosses it)."""
    if isinstance(sphere, Block | Corridor):  # sampled every 5 cm (a box's distance is not a quadratic)
        pa, pb = np.asarray(a, float), np.asarray(b, float)
        n = max(2, math.ceil(float(np.linalg.norm(pb - pa)) / 0.05) + 1)
        return min(sphere.distance(pa + (pb - pa) * (i / (n - 1))) for i in range(n))
    pa, pb, c = np.asarray(a, float), np.asarray(b, float), np.asarray(sphere.center, float)
    d = pb - pa
    dd = float(d @ d)
    s = 0.0 if dd == 0 else min(1.0, max(0.0, float((c - pa) @ d) / dd))
    return float(np.linalg.norm(pa + s * d - c)) - sphere.radius


def _ompl() -> Any:
    try:
        from ompl import base, geometric, util
    except ImportError:
        raise BackendUnavailable(
            "planning around obstacles needs OMPL's Python wheel: pip install ompl "
            "(or pip install 'payloadstl[plan]')"
        ) from None
    util.setLogLevel(util.LogLevel.LOG_NONE)
    return base, geometric, util


#: Wall-clock cap on one OMPL query, s (a safety net: the iteration count ends it first).
OMPL_TIME_CAP = 20.0


def _ompl_path(
    start: np.ndarray,
    goal: np.ndarray,
    valid: Callable[[float, float, float], bool],
    lo: np.ndarray,
    hi: np.ndarray,
    seed: int,
    iterations: int,
) -> np.ndarray | None:
    ob, og, ou = _ompl()
    ou.RNG.setSeed(seed)
    space = ob.RealVectorStateSpace(3)
    bounds = ob.RealVectorBounds(3)
    for i in range(3):
        bounds.setLow(i, float(lo[i]))
        bounds.setHigh(i, float(hi[i]))
    space.setBounds(bounds)
    ss = og.SimpleSetup(space)
    ss.setStateValidityChecker(lambda s: valid(s[0], s[1], s[2]))
    si = ss.getSpaceInformation()
    si.setStateValidityCheckingResolution(max(1e-4, 0.05 / float(np.max(hi - lo))))
    s0, s1 = space.allocState(), space.allocState()
    for i in range(3):
        s0[i], s1[i] = float(start[i]), float(goal[i])
    ss.setStartAndGoalStates(s0, s1)
    ss.setPlanner(og.RRTConnect(si))
    calls = [0]

    def enough() -> bool:  # RRT-Connect asks once per iteration: a count, not a clock
        calls[0] += 1
        return calls[0] > iterations

    stop = ob.plannerOrTerminationCondition(
        ob.PlannerTerminationCondition(enough), ob.timedPlannerTerminationCondition(OMPL_TIME_CAP)
    )
    solved = ss.solve(stop)
    if not ss.haveExactSolutionPath() or not solved:
        return None
    path = ss.getSolutionPath()
    simplifier = og.PathSimplifier(si)
    simplifier.simplifyMax(path)
    return np.array([[path.getState(i)[d] for d in range(3)] for i in range(path.getStateCount())])


def around_sphere(a: Point, b: Point, center: Point, radius: float, step: float = 0.05) -> np.ndarray:
    """The shortest path from a to b outside a ball (world m), as points every ``step`` m.

    In the plane through a, b and the centre (the vertical plane's horizontal detour when
    the centre lies on the segment): the tangent from a to the circle, the arc around it,
    the tangent to b; of the consistent tangent-arc-tangent paths (one on each side) the
    shorter. Both ends must lie outside the ball.

    Raises
    ------
    ValueError
        When an end lies inside the ball.
    """
    pa, pb, c = (np.asarray(v, dtype=float) for v in (a, b, center))
    ab = pb - pa
    length = float(np.linalg.norm(ab))
    u = ab / length
    w = (c - pa) - float((c - pa) @ u) * u
    if float(np.linalg.norm(w)) < 1e-9:  # centre on the segment: go around horizontally
        side = np.cross(u, np.array([0.0, 0.0, 1.0]))
        if float(np.linalg.norm(side)) < 1e-9:
            side = np.array([1.0, 0.0, 0.0])
        w = side
    e2 = w / float(np.linalg.norm(w))
    # 2-D: a = (0, 0), b = (L, 0), centre (cx, cy) with cy >= 0; detour below (y < cy)
    cx, cy = float((c - pa) @ u), float((c - pa) @ e2)

    def tangents(px: float, py: float) -> list[float]:
        dx, dy = px - cx, py - cy
        d = math.hypot(dx, dy)
        if d <= radius:
            raise ValueError("an end of the leg lies inside the ball")
        phi, beta = math.atan2(dy, dx), math.acos(radius / d)
        return [phi + beta, phi - beta]

    best: tuple[float, list[tuple[float, float]]] | None = None
    for ta in tangents(0.0, 0.0):
        for tb in tangents(length, 0.0):
            for sense in (1.0, -1.0):  # +1: counter-clockwise around the centre
                sweep = (tb - ta) % (2 * math.pi) if sense > 0 else -((ta - tb) % (2 * math.pi))
                pa2 = (cx + radius * math.cos(ta), cy + radius * math.sin(ta))
                pb2 = (cx + radius * math.cos(tb), cy + radius * math.sin(tb))
                # the arc's direction at each tangent point must continue the straight parts
                ta_dir = (-math.sin(ta) * sense, math.cos(ta) * sense)
                tb_dir = (-math.sin(tb) * sense, math.cos(tb) * sense)
                if pa2[0] * ta_dir[0] + pa2[1] * ta_dir[1] <= 0:
                    continue
                if (length - pb2[0]) * tb_dir[0] + (0.0 - pb2[1]) * tb_dir[1] <= 0:
                    continue
                total = math.hypot(*pa2) + abs(sweep) * radius + math.hypot(length - pb2[0], pb2[1])
                pts = [(0.0, 0.0)]
                n_arc = max(2, math.ceil(abs(sweep) * radius / step))
                angles = [ta + sweep * k / n_arc for k in range(n_arc + 1)]
                pts += [(cx + radius * math.cos(q), cy + radius * math.sin(q)) for q in angles]
                pts.append((length, 0.0))
                if best is None or total < best[0]:
                    best = (total, pts)
    if best is None:
        raise ValueError("no tangent path")
    return np.array([pa + x * u + y * e2 for x, y in best[1]])


def _resampled(points: np.ndarray, spacing: float) -> np.ndarray:
    """Points every ``spacing`` m of arc length along a polyline (both ends kept)."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    s = np.concatenate([[0.0], np.cumsum(seg[seg > 1e-9])])
    n = max(2, math.ceil(s[-1] / spacing) + 1)
    grid = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(grid, s, points[:, i]) for i in range(3)])


def _fitted(points: np.ndarray, spacing: float) -> GeometricPath:
    """The clamped C^2 spline through a smooth polyline resampled every ``spacing`` m."""
    pts = _resampled(points, spacing)
    if len(pts) == 2:
        return GeometricPath.straight(pts[0], pts[1])
    d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
    return GeometricPath.through(pts, d0 / np.linalg.norm(d0), d1 / np.linalg.norm(d1))


def _rounded(points: np.ndarray, corner: float) -> GeometricPath:
    """A C^2 spline through the polyline with each interior vertex cut at ``corner`` m."""
    if len(points) == 2:
        return GeometricPath.straight(points[0], points[1])
    pts = [points[0]]
    for k in range(1, len(points) - 1):
        prev, v, nxt = points[k - 1], points[k], points[k + 1]
        la, lb = float(np.linalg.norm(v - prev)), float(np.linalg.norm(nxt - v))
        d = min(corner, 0.4 * la, 0.4 * lb)
        pts.append(v + (prev - v) * d / la)
        pts.append(v + (nxt - v) * d / lb)
    pts.append(points[-1])
    arr = np.array(pts)
    keep = np.concatenate([[True], np.linalg.norm(np.diff(arr, axis=0), axis=1) > 1e-6])
    arr = arr[keep]
    d0 = arr[1] - arr[0]
    d1 = arr[-1] - arr[-2]
    return GeometricPath.through(arr, d0 / np.linalg.norm(d0), d1 / np.linalg.norm(d1))


@dataclass(frozen=True)
class LegPlan:
    """A planned leg: the curve, the smallest clearance along it (m) and the obstacle nearest."""

    path: GeometricPath
    clearance: float
    nearest: int
    straight: bool


def plan_leg(
    start: Point,
    goal: Point,
    spheres: Sequence[Obstacle],
    walls: Sequence[Wall],
    radius: Callable[[float], float],
    need: float,
    where: str,
    seeds: int = 3,
    iterations: int = 1500,
    inside: float | None = None,
) -> LegPlan:
    """A path from ``start`` to ``goal`` (world m) keeping ``radius(progress) + need`` from every
    obstacle, progress in [0, 1] along the path, and ``need`` inside every wall.

    ``radius`` is the tube's radius as the path is travelled (m); near the ends the
    required clearance is relaxed to what the end point itself has (the stops are where
    the spec puts them). The straight segment is returned when it is clear. ``inside`` (m),
    when given, is the depth asked inside a :class:`Corridor` instead of the tube's
    (a corridor whose junctions are shallower than the tube: its rows, not the tube, keep
    the payload in one box there).

    Raises
    ------
    PathError
        When no path keeps the clearance (the message says the leg ``where``, the
        obstacle and the clearance that is missing).
    """
    a, b = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)
    length = float(np.linalg.norm(b - a))
    full = max(radius(0.0), radius(0.5), radius(1.0)) + need

    own = [k for k, s in enumerate(spheres) if inside is not None and isinstance(s, Corridor)]
    corridors = [(k, s) for k, s in enumerate(spheres) if k in own and isinstance(s, Corridor)]
    solid = [s for k, s in enumerate(spheres) if k not in own]
    index = [k for k in range(len(spheres)) if k not in own]
    ca0, cb0 = clearance(a, solid)[0], clearance(b, solid)[0]  # the ends' own clearance, once
    corridor_ends = [(s.distance(a), s.distance(b)) for _, s in corridors]

    def required(p: np.ndarray, progress: float) -> float:
        # what the tube needs here; near an end at most what the end point itself has
        ca = ca0 + float(np.linalg.norm(p - a))
        cb = cb0 + float(np.linalg.norm(p - b))
        return min(radius(progress) + need, 0.95 * ca, 0.95 * cb)

    def margin_at(p: np.ndarray, progress: float) -> tuple[float, int]:
        """The least margin at ``p`` over the obstacles and corridors, and whose it is."""
        c, j = clearance(p, solid)
        worst, k = (c - required(p, progress), index[j]) if j >= 0 else (math.inf, -1)
        for (n, corridor), (da, db) in zip(corridors, corridor_ends, strict=True):
            da_p, db_p = da + float(np.linalg.norm(p - a)), db + float(np.linalg.norm(p - b))
            depth = corridor.distance(p) - min(float(inside or 0.0), 0.95 * da_p, 0.95 * db_p)
            if depth < worst:
                worst, k = depth, n
        return worst, k

    def check(path: GeometricPath) -> tuple[float, int]:
        worst, k = math.inf, -1
        pts = path.samples(0.05)
        for i, p in enumerate(pts):
            margin, j = margin_at(p, i / max(len(pts) - 1, 1))
            if margin < worst:
                worst, k = margin, j
            for w in walls:
                if float(np.dot(w.normal, p)) > w.offset + 1e-9:
                    return -math.inf, -1
        return worst, k

    line = GeometricPath.straight(a, b)
    margin, k = check(line)
    if margin >= 0.0 or not spheres:
        return LegPlan(line, margin, k, True)
    if length < 1e-9:
        return LegPlan(line, margin, k, True)
    around = _around_one(a, b, spheres, full, check)
    if around is not None:
        return around
    lo, hi = _search_box(a, b, spheres, walls, full)

    def validity(spare: float) -> Callable[[float, float, float], bool]:
        # planned with room to spare: rounding the corners cuts toward the obstacle
        def valid(x: float, y: float, z: float) -> bool:
            p = np.array([x, y, z])
            progress = min(1.0, float(np.linalg.norm(p - a)) / length)
            room = spare * min(1.0, progress * length, (1.0 - progress) * length)
            if margin_at(p, progress)[0] < room:
                return False
            return all(float(np.dot(w.normal, p)) <= w.offset for w in walls)

        return valid

    best: LegPlan | None = None
    best_cost = math.inf
    for spare in (0.25, 0.0):
        for seed in range(1, seeds + 1):
            poly = _ompl_path(a, b, validity(spare), lo, hi, seed, iterations)
            if poly is None:
                continue
            for corner in (2.0, 1.0, 0.5, 0.25, 0.1):
                path = _rounded(poly, corner)
                margin, k = check(path)
                if margin >= -0.02:
                    # the time a curve costs: its length, and its sharpest bend (speed <= sqrt(a / kappa))
                    cost = path.length + 2.0 * math.sqrt(path.max_curvature())
                    if cost < best_cost:
                        best, best_cost = LegPlan(path, margin, k, False), cost
                    break
        if best is not None:
            break
    if best is None:
        raise _no_path(a, b, spheres, full, need, where)
    return best


def _around_one(
    a: np.ndarray,
    b: np.ndarray,
    spheres: Sequence[Obstacle],
    full: float,
    check: Callable[[GeometricPath], tuple[float, int]],
) -> LegPlan | None:
    """One obstacle in the way: the exact shortest path around it (tangent, arc, tangent) on the
    ball inflated by the tube and clearance (and by room to spare for the spline), if it keeps
    clear of the others and inside the walls (``check``); else None."""
    blocking = [s for s in spheres if segment_clearance(a, b, s) < full]
    if len(blocking) != 1 or not isinstance(blocking[0], Sphere):
        return None
    ball = blocking[0]
    ends = min(math.dist(a, ball.center), math.dist(b, ball.center))
    reach = min(ball.radius + full + 0.1, 0.99 * ends)
    try:
        around = around_sphere(a, b, ball.center, reach) if reach > ball.radius else None
    except ValueError:  # degenerate geometry: leave it to the sampling planner
        around = None
    if around is None:
        return None
    for spacing in (1.0, 0.5, 0.25):
        path = _fitted(around, spacing)
        margin, k = check(path)
        if margin >= -0.02:
            return LegPlan(path, margin, k, False)
    return None


def _search_box(
    a: np.ndarray, b: np.ndarray, spheres: Sequence[Obstacle], walls: Sequence[Wall], full: float
) -> tuple[np.ndarray, np.ndarray]:
    """The sampling planner's bounds (world m): a box around the leg and the obstacles, cut by
    the axis-aligned walls and by a corridor (the search stays inside it)."""
    ext = np.vstack([a, b] + [np.asarray(s.center) for s in spheres])
    lo = ext.min(axis=0) - 10.0 - full - max(s.radius for s in spheres)
    hi = ext.max(axis=0) + 10.0 + full + max(s.radius for s in spheres)
    for w in walls:
        n = np.asarray(w.normal)
        axis = int(np.argmax(np.abs(n)))
        if abs(n[axis]) > 1 - 1e-9:
            bound = w.offset / n[axis]
            if n[axis] > 0:
                hi[axis] = min(hi[axis], bound)
            else:
                lo[axis] = max(lo[axis], bound)
    for s in spheres:  # a corridor bounds the search to itself
        if isinstance(s, Corridor):
            lo, hi = np.maximum(lo, s.lo), np.minimum(hi, s.hi)
    return np.minimum(lo, np.minimum(a, b)), np.maximum(hi, np.maximum(a, b))


def _no_path(
    a: np.ndarray, b: np.ndarray, spheres: Sequence[Obstacle], full: float, need: float, where: str
) -> PathError:
    """The refusal of a leg no path keeps clear: which obstacle (or corridor) is in the way."""
    _, j = clearance(a + 0.5 * (b - a), spheres)
    what = spheres[j].text if j >= 0 else "the walls"
    corridor = next((s for s in spheres if isinstance(s, Corridor)), None)
    if corridor is not None and (j < 0 or spheres[j] is corridor):
        return PathError(
            f"{where}: no path from {_point(a)} to {_point(b)} keeps the tube (radius up to "
            f"{full - need:.2f} m) {need:.2f} m inside the corridor '{corridor.text}': the tube must fit "
            f"in one box at every point ({full:.2f} m deep), so boxes that overlap by less than "
            f"{2 * full:.2f} m leave no room"
        )
    return PathError(
        f"{where}: no path from {_point(a)} to {_point(b)} keeps the tube "
        f"(radius up to {full - need:.2f} m) {need:.2f} m clear of '{what}' and inside the walls"
    )
