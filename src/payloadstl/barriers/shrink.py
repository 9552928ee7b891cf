"""A tube's shrink condition at its centre, and a radius law of time that meets it.

With the payload on a tube's centre, and following it, the tube's barrier is
``B(t) = Gamma(t) - eps`` (its fade-in adds ``-ln(w) / eta``, as in the smooth minimum of
:mod:`payloadstl.barriers.compose`), and there the gradient of ``b`` vanishes: the HOCBF
row involves the radius alone. With the linear class-K function the row flown is
``B'' + (k1 + k2) B' + k1 k2 B >= delta``; the condition here counts only
:data:`SHRINK_BUDGET` of ``k1 k2 B`` (the rest is for the payload's tracking error)::

    psi(t) = B'' + (k1 + k2) B' + SHRINK_BUDGET k1 k2 B - delta >= 0

With the paper's square class-K function (``alpha(s) = s^2``) it is the row itself:
``psi = B'' + 2 B B' + (B' + B^2)^2 - delta``. A radius that shrinks faster makes the row
infeasible wherever the payload is, and near the centre the QP answers with a large
acceleration in whatever direction the payload happens to lie (docs/controller.md).

The radius planned along the path (``terms.tube_radius`` in the progress ``s / L``) shrinks
with the time law: on a short leg, or with a large start radius, it shrinks too fast.
:func:`shrink_law` then builds the radius flown as a law of time: a third-order integrator
(constant jerk over :data:`LAW_STEP`) that follows the planned radius (a triple pole at
:data:`LAW_POLE`) and, where following it would break the condition, takes the smallest
jerk that keeps ``psi >= LAW_MARGIN`` at the next knot (exact there: ``psi`` is linear in
the jerk). The law is never thinner than needed to meet the row and never shrinks faster
than the row can follow; it lags the planned radius (a fatter tube) where the plan asked
too much. It is a :class:`~payloadstl.plan.timing.JerkProfile` of the drop
``radius_start - Gamma(t)``: exact ``Gamma, Gamma', Gamma''`` and C^2.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from payloadstl.barriers.compose import fade_weight
from payloadstl.barriers.terms import TubeTerm
from payloadstl.plan.timing import JerkProfile

#: Share of the barrier's value at the centre the shrink may use up (the rest: tracking error).
SHRINK_BUDGET = 0.5
#: Phase length of a radius law, and the grid its condition is checked on, s.
LAW_STEP = 0.01
#: What a radius law keeps of the row at its knots, m/s^2 (the cubic between them, the grid).
LAW_MARGIN = 0.02
#: The radius law's triple pole when it follows the planned radius, 1/s.
LAW_POLE = 6.0
#: How long a radius law may lag the end of the time law before the leg is refused, s.
LAW_TAIL = 30.0
#: The law ends when its radius is this close to the end radius (m) and at rest (m/s, m/s^2).
LAW_SETTLED = (1e-7, 1e-6, 1e-5)


@dataclass(frozen=True)
class RowGains:
    """The HOCBF row a tube is shaped for: the controller's gains (1/s), class-K function
    (``"linear"`` or ``"square"``), margin ``delta`` (m/s^2) and the smallest smooth-min
    sharpness ``eta`` (1/m) the tube's fade-in is judged with (None: the fade not counted)."""

    k1: float = 2.0
    k2: float = 2.0
    alpha: str = "linear"
    delta: float = 0.0
    eta: float | None = None


def _fade(tube: TubeTerm, t: float, eta: float | None) -> tuple[float, float, float] | None:
    """``(f, f', f'')`` of the fade's ``-ln(w) / eta`` at t; None where the term is off."""
    w, dw, ddw = fade_weight(tube, t)
    if w <= 0.0:
        return None
    if eta is None or w >= 1.0:
        return 0.0, 0.0, 0.0
    rw, rww = dw / w, ddw / w
    return -math.log(w) / eta, -rw / eta, -(rww - rw * rw) / eta


def centre_row(
    tube: TubeTerm, gains: RowGains, step: float = LAW_STEP, planned: bool = False, worst_fade: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """``(t, psi)`` of the condition (module docstring) every ``step`` s over the tube's motion,
    its radius law and its fade-in (s, m/s^2); psi is +inf where the term is off.

    ``planned`` judges the radius of the progress (what the path was planned for) instead of
    the one flown. ``worst_fade`` counts the fade-in's part of the linear row only where it is
    negative (it scales as ``1 / eta``: the worst over every sharpness >= ``gains.eta``), for a
    tube compiled before its composite's sharpness is chosen.
    """
    t0, t1 = tube.timing.t0, tube.timing.t1
    if tube.fade_in > 0.0:
        t0 = min(t0, tube.t_on)
    if tube.radius_law is not None and not planned:
        t0, t1 = min(t0, tube.radius_law.t0), max(t1, tube.radius_law.t1)
    n = max(2, math.ceil((t1 - t0) / step) + 1)
    ts = np.linspace(t0, t1, n)
    psi = np.full(n, math.inf)
    ksum, kprod = gains.k1 + gains.k2, gains.k1 * gains.k2
    for i, t in enumerate(ts):
        f = _fade(tube, float(t), gains.eta)
        if f is None:
            continue
        g, dg, ddg = tube.planned_radius(float(t)) if planned else tube.radius(float(t))
        b = g - tube.eps
        if gains.alpha == "square":  # not separable: the fade counted as it is
            b, db, ddb = b + f[0], dg + f[1], ddg + f[2]
            p1 = db + b * b
            psi[i] = ddb + 2.0 * b * db + p1 * p1 - gains.delta
            continue
        fade = f[2] + ksum * f[1] + SHRINK_BUDGET * kprod * f[0]
        fade = min(fade, 0.0) if worst_fade else fade
        psi[i] = ddg + ksum * dg + SHRINK_BUDGET * kprod * b - gains.delta + fade
    return ts, psi


def shrink_margin(tube: TubeTerm, gains: RowGains, planned: bool = False, worst_fade: bool = False) -> float:
    """The least margin of the condition over the tube (m/s^2): >= 0 when its radius shrinks
    slowly enough for the HOCBF row with the payload on the centre; negative, by how much the
    row cannot be met there (the reach risks it; the safety rows are rows of their own)."""
    _, psi = centre_row(tube, gains, planned=planned, worst_fade=worst_fade)
    return float(np.min(psi)) if psi.size else math.inf


def _fade_need(tube: TubeTerm, t: float, gains: RowGains) -> float:
    """What the fade-in takes from the row at t (>= 0, m/s^2): its own part of psi where that is
    negative, at the smallest sharpness (it scales as 1 / eta)."""
    f = _fade(tube, t, gains.eta)
    if f is None or gains.eta is None:
        return 0.0
    return max(0.0, -(f[2] + (gains.k1 + gains.k2) * f[1] + SHRINK_BUDGET * gains.k1 * gains.k2 * f[0]))


def shrink_law(tube: TubeTerm, gains: RowGains) -> JerkProfile | None:
    """The radius as a law of time that meets the condition (module docstring), or None when
    none settles on the end radius within :data:`LAW_TAIL` s of the time law's end (the end
    radius itself too small for the margin). Linear class-K only (the square one has no
    linear part to integrate; its condition is checked, :func:`shrink_margin`)."""
    h = LAW_STEP
    a, c = gains.k1 + gains.k2, SHRINK_BUDGET * gains.k1 * gains.k2
    gain = h + a * h * h / 2.0 + c * h**3 / 6.0  # d psi(t + h) / d jerk
    g0, g_end, eps = tube.radius_start, tube.radius_end, tube.eps
    lam = LAW_POLE
    t = tube.timing.t0
    y, y1, y2 = tube.planned_radius(t)
    knots, jerks, drops, rates, accels = [t], [], [], [], []
    t_last = tube.timing.t1 + LAW_TAIL
    d, d1, d2 = y, y1, y2
    tol_y, tol_v, tol_a = LAW_SETTLED
    while True:
        dn, dn1, dn2 = tube.planned_radius(t + h)
        d3 = (dn2 - d2) / h
        track = d3 + 3.0 * lam * (d2 - y2) + 3.0 * lam * lam * (d1 - y1) + lam**3 * (d - y)
        # psi at t + h under jerk j: base + gain j (exact for constant jerk over the phase)
        base = (
            y2 + a * (y1 + y2 * h) + c * (y + y1 * h + y2 * h * h / 2.0 - eps) - gains.delta
        )
        least = (LAW_MARGIN + _fade_need(tube, t + h, gains) - base) / gain
        j = max(track, least)
        jerks.append(j)
        drops.append(g0 - y)
        rates.append(-y1)
        accels.append(-y2)
        y, y1, y2 = (
            y + h * (y1 + h * (0.5 * y2 + h * j / 6.0)),
            y1 + h * (y2 + 0.5 * h * j),
            y2 + h * j,
        )
        t += h
        knots.append(t)
        d, d1, d2 = dn, dn1, dn2
        if t >= tube.timing.t1 and abs(y - g_end) < tol_y and abs(y1) < tol_v and abs(y2) < tol_a:
            break
        if t > t_last or not math.isfinite(y):
            return None
    jerk = tuple(-x for x in jerks)
    return JerkProfile(tuple(knots), jerk, tuple(drops), tuple(rates), tuple(accels), g0 - g_end)
