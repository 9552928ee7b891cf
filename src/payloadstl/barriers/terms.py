"""Barrier terms b_j(r, t) = Gamma_j(t) + phi_j(r) over the payload position r (world, m).

Every term returns its value, gradient and Hessian in r, and its time derivatives. For a
ball, box wall or obstacle the spatial and temporal parts separate, so the mixed
derivative ``grad_r b_t`` is zero; for a tube (a ball whose centre moves along a timed
path, :class:`TubeTerm`) it is not, and the term returns it (the composition in
:mod:`payloadstl.barriers.compose` adds its own).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, NamedTuple, Protocol

from payloadstl.barriers.temporal import TemporalFunction, smoothstep, temporal_to_dict
from payloadstl.plan.path import GeometricPath
from payloadstl.plan.timing import JerkProfile

#: Distances below this are treated as this (NaN guard at a ball centre only).
EPS = 1e-9


Vec3 = tuple[float, float, float]
#: A symmetric 3x3 matrix packed as (xx, yy, zz, xy, xz, yz).
Hess6 = tuple[float, float, float, float, float, float]


ZERO3: Vec3 = (0.0, 0.0, 0.0)


class TermValue(NamedTuple):
    """One term's value and derivatives at (r, t): m, 1, 1/m, m/s, m/s^2, 1/s (``grad_t``)."""

    b: float
    grad: Vec3
    hess: Hess6
    b_t: float
    b_tt: float
    grad_t: Vec3 = ZERO3


class Term(Protocol):
    """One barrier term with an activity window (read-only attributes, times in s)."""

    @property
    def label(self) -> str: ...
    @property
    def t_on(self) -> float:
        """Fades in from here."""
        ...

    @property
    def t_off(self) -> float:
        """Fades out from here; inf = never."""
        ...

    @property
    def fade_in(self) -> float:
        """Fade-in time; 0 = switches on at once."""
        ...

    @property
    def fade_out(self) -> float: ...
    @property
    def target(self) -> bool:
        """A waypoint a nominal PD may steer to."""
        ...

    def eval(self, r: Vec3, t: float) -> TermValue:
        """Value, gradient, Hessian in r and time derivatives at position r, time t."""
        ...

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready description (kind, geometry, Gamma, window)."""
        ...


def _window(term: Term) -> dict[str, Any]:
    return {
        "label": term.label,
        "t_on": term.t_on,
        "t_off": term.t_off,
        "fade_in": term.fade_in,
        "fade_out": term.fade_out,
    }


@dataclass(frozen=True)
class BallTerm:
    """``b = Gamma(t) - sqrt(||r - center||^2 + eps^2)``: stay inside a ball of radius Gamma(t).

    ``eps`` (m) regularises the distance at the centre, where the gradient of the plain
    norm is singular and its Hessian unbounded; since ``sqrt(d^2 + eps^2) >= d``, b >= 0
    still implies ``d <= Gamma``. 0 is the paper's plain norm (with a NaN guard).
    """

    center: tuple[float, float, float]
    gamma: TemporalFunction
    eps: float = 0.0
    label: str = ""
    t_on: float = 0.0
    t_off: float = math.inf
    fade_in: float = 0.0
    fade_out: float = 0.0
    target: bool = field(default=True)  # a waypoint a nominal PD may steer to

    def eval(self, r: Vec3, t: float) -> TermValue:
        dx, dy, dz = r[0] - self.center[0], r[1] - self.center[1], r[2] - self.center[2]
        d = math.sqrt(dx * dx + dy * dy + dz * dz + self.eps * self.eps)
        if d < EPS:
            d = EPS
        ux, uy, uz = dx / d, dy / d, dz / d
        g, dg, ddg = self.gamma.eval(t)
        inv = 1.0 / d
        # Hessian of -sqrt(|r - c|^2 + eps^2) = -(I - u u^T) / d with u = (r - c) / d
        hess = (
            -(1.0 - ux * ux) * inv,
            -(1.0 - uy * uy) * inv,
            -(1.0 - uz * uz) * inv,
            ux * uy * inv,
            ux * uz * inv,
            uy * uz * inv,
        )
        return TermValue(g - d, (-ux, -uy, -uz), hess, dg, ddg)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "ball",
            "center": list(self.center),
            "gamma": temporal_to_dict(self.gamma),
            "eps": self.eps,
            **_window(self),
        }


@dataclass(frozen=True)
class OutsideBallTerm:
    """``b = ||r - center|| - radius``: stay outside a ball (a negated ball predicate)."""

    center: tuple[float, float, float]
    radius: float
    label: str = ""
    t_on: float = 0.0
    t_off: float = math.inf
    fade_in: float = 0.0
    fade_out: float = 0.0
    target: bool = field(default=False)

    def eval(self, r: Vec3, t: float) -> TermValue:
        dx, dy, dz = r[0] - self.center[0], r[1] - self.center[1], r[2] - self.center[2]
        d = max(math.sqrt(dx * dx + dy * dy + dz * dz), EPS)
        ux, uy, uz = dx / d, dy / d, dz / d
        inv = 1.0 / d
        hess = (
            (1.0 - ux * ux) * inv,
            (1.0 - uy * uy) * inv,
            (1.0 - uz * uz) * inv,
            -ux * uy * inv,
            -ux * uz * inv,
            -uy * uz * inv,
        )
        return TermValue(d - self.radius, (ux, uy, uz), hess, 0.0, 0.0)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "outside", "center": list(self.center), "radius": self.radius, **_window(self)}


@dataclass(frozen=True)
class HalfSpaceTerm:
    """``b = Gamma(t) - normal . r`` with a unit normal: stay on one side of a moving plane."""

    normal: tuple[float, float, float]
    gamma: TemporalFunction
    label: str = ""
    t_on: float = 0.0
    t_off: float = math.inf
    fade_in: float = 0.0
    fade_out: float = 0.0
    target: bool = field(default=False)

    def eval(self, r: Vec3, t: float) -> TermValue:
        nx, ny, nz = self.normal
        g, dg, ddg = self.gamma.eval(t)
        b = g - (nx * r[0] + ny * r[1] + nz * r[2])
        return TermValue(b, (-nx, -ny, -nz), (0.0, 0.0, 0.0, 0.0, 0.0, 0.0), dg, ddg)

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "half",
            "normal": list(self.normal),
            "gamma": temporal_to_dict(self.gamma),
            **_window(self),
        }


def tube_radius(
    x: float, start: float, cruise: float, end: float, shrink: float, shrink_end: float | None = None
) -> tuple[float, float, float]:
    """A tube's radius and its first two derivatives in the progress x in [0, 1] (m, m, m).

    ``start -> cruise`` over ``[0, shrink]``, ``cruise -> end`` over ``[1 - shrink_end, 1]``
    (``shrink_end`` None: ``shrink``), each along the quintic smoothstep; each share in
    (0, 1]. Where the two overlap the changes add (still C^2, and monotone when both shrink).
    """
    se = shrink if shrink_end is None else shrink_end
    a, da, dda = smoothstep(x / shrink)
    b, db, ddb = smoothstep((x - 1.0 + se) / se)
    k, ke = 1.0 / shrink, 1.0 / se
    return (
        start + (cruise - start) * a + (end - cruise) * b,
        (cruise - start) * da * k + (end - cruise) * db * ke,
        (cruise - start) * dda * k * k + (end - cruise) * ddb * ke * ke,
    )


@dataclass(frozen=True)
class TubeTerm:
    """``b = Gamma(t) - sqrt(||r - c(t)||^2 + eps^2)``: a ball whose centre moves along a timed path.

    The centre ``c(t) = path(s(t))`` follows the planned curve (:class:`GeometricPath`)
    with the jerk-limited time law ``s(t)`` (:class:`JerkProfile`): at the path's start
    before the profile begins, at its end (the stop, ``center``) after. The radius shrinks
    with the progress, ``Gamma = radius_start + (radius_end - radius_start) s / L``. Exact
    derivatives, with ``u = (r - c) / d`` and ``d = sqrt(||r - c||^2 + eps^2)``::

        b_t      = Gamma' + u . c'
        b_tt     = Gamma'' + u . c'' + ((u . c')^2 - |c'|^2) / d
        grad b_t = (c' - u (u . c')) / d
    """

    path: GeometricPath
    timing: JerkProfile
    radius_start: float
    radius_end: float
    center: tuple[float, float, float]  # the stop: the path's end
    radius_cruise: float = math.nan  # nan: the mean of the start and end radii
    shrink: float = 0.25
    eps: float = 0.0
    label: str = ""
    t_on: float = 0.0
    t_off: float = math.inf
    fade_in: float = 0.0
    fade_out: float = 0.0
    target: bool = field(default=True)
    #: share of the path over which the radius shrinks to its end value (nan: ``shrink``)
    shrink_end: float = math.nan
    #: the radius as a law of time, when the one in the progress shrinks faster than the HOCBF
    #: row can follow at the centre (``barriers.synthesis.shrink_law``): its ``s(t)`` is the
    #: drop ``radius_start - Gamma(t)`` (m), exact and C^2; None: the radius of the progress
    radius_law: JerkProfile | None = None

    def reference(self, t: float) -> tuple[Vec3, Vec3, Vec3]:
        """``(c, c', c'')`` of the centre at time t: world m, m/s, m/s^2."""
        return self._centre(self.timing.eval(t))

    def _centre(self, law: tuple[float, float, float]) -> tuple[Vec3, Vec3, Vec3]:
        s, sd, sdd = law
        p, pu, puu = self.path.eval(s)
        sd2 = sd * sd
        return (
            p,
            (pu[0] * sd, pu[1] * sd, pu[2] * sd),
            (puu[0] * sd2 + pu[0] * sdd, puu[1] * sd2 + pu[1] * sdd, puu[2] * sd2 + pu[2] * sdd),
        )

    def cruise(self) -> float:
        """The radius between the two shrinks, m."""
        c = self.radius_cruise
        return 0.5 * (self.radius_start + self.radius_end) if math.isnan(c) else c

    def radius(self, t: float) -> tuple[float, float, float]:
        """``(Gamma, Gamma', Gamma'')`` at time t: m, m/s, m/s^2."""
        return self._radius(self.timing.eval(t), t)

    def planned_radius(self, t: float) -> tuple[float, float, float]:
        """The radius of the progress alone (:func:`tube_radius` along the time law; what the
        path was planned for), ``(Gamma, Gamma', Gamma'')`` at time t: m, m/s, m/s^2."""
        return self._radius(self.timing.eval(t), t, planned=True)

    def _radius(
        self, law: tuple[float, float, float], t: float, planned: bool = False
    ) -> tuple[float, float, float]:
        if self.radius_law is not None and not planned:
            drop, ddrop, dddrop = self.radius_law.eval(t)
            return self.radius_start - drop, -ddrop, -dddrop
        length = self.timing.length
        if length <= 0.0:
            return self.radius_end, 0.0, 0.0
        s, sd, sdd = law
        se = self.shrink if math.isnan(self.shrink_end) else self.shrink_end
        start, end = self.radius_start, self.radius_end
        g, gx, gxx = tube_radius(s / length, start, self.cruise(), end, self.shrink, se)
        # chain rule with x = s / L
        return g, gx * sd / length, (gxx * sd * sd / length + gx * sdd) / length

    def eval(self, r: Vec3, t: float) -> TermValue:
        law = self.timing.eval(t)  # s(t) once for the centre and the radius
        (cx, cy, cz), (vx, vy, vz), (ax, ay, az) = self._centre(law)
        g, dg, ddg = self._radius(law, t)
        dx, dy, dz = r[0] - cx, r[1] - cy, r[2] - cz
        d = math.sqrt(dx * dx + dy * dy + dz * dz + self.eps * self.eps)
        if d < EPS:
            d = EPS
        inv = 1.0 / d
        ux, uy, uz = dx * inv, dy * inv, dz * inv
        hess = (
            -(1.0 - ux * ux) * inv,
            -(1.0 - uy * uy) * inv,
            -(1.0 - uz * uz) * inv,
            ux * uy * inv,
            ux * uz * inv,
            uy * uz * inv,
        )
        uc = ux * vx + uy * vy + uz * vz
        b_t = dg + uc
        b_tt = ddg + ux * ax + uy * ay + uz * az + (uc * uc - (vx * vx + vy * vy + vz * vz)) * inv
        grad_t = ((vx - ux * uc) * inv, (vy - uy * uc) * inv, (vz - uz * uc) * inv)
        return TermValue(g - d, (-ux, -uy, -uz), hess, b_t, b_tt, grad_t)

    def samples(self, step: float = 0.25) -> dict[str, list[float]]:
        """The centre and radius every ``step`` s over the motion and the radius's shrink (for
        reports and plots)."""
        t0, t1 = self.timing.t0, self.timing.t1
        if self.radius_law is not None:
            t0, t1 = min(t0, self.radius_law.t0), max(t1, self.radius_law.t1)
        n = max(2, math.ceil((t1 - t0) / step) + 1)
        ts = [t0 + (t1 - t0) * k / (n - 1) for k in range(n)]
        cs = [self.reference(t)[0] for t in ts]
        return {
            "t": ts,
            "x": [c[0] for c in cs],
            "y": [c[1] for c in cs],
            "z": [c[2] for c in cs],
            "gamma": [self.radius(t)[0] for t in ts],
        }

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": "tube",
            "center": list(self.center),
            "start": list(self.path.eval(0.0)[0]),
            "radius_start": self.radius_start,
            "radius_cruise": self.cruise(),
            "radius_end": self.radius_end,
            "length": self.path.length,
            "moves": [self.timing.t0, self.timing.t1],
            "eps": self.eps,
            "radius_in_time": self.radius_law is not None,
            "samples": self.samples(),
            **_window(self),
        }
