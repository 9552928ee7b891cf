"""Time-weighted smooth minimum of barrier terms, with exact derivatives.

``b(r, t) = -ln sum_j w_j(t) exp(-b_j(r, t))`` where ``w_j`` fades term j in after
``t_on`` and out after ``t_off`` with the quintic smoothstep (or switches at once when
the fade time is 0). A term fading in lowers b continuously; one fading out raises it,
so b never jumps down. ``b <= min_j b_j`` always (the smooth min is conservative).

Derivatives (with ``p_j = w_j e^{-b_j} / S`` and ``g_j``, ``H_j`` the terms' gradient
and Hessian in r)::

    grad b   = sum p_j g_j
    H        = sum p_j (H_j - g_j g_j^T) + grad b grad b^T
    b_t      = -sum q_j,          q_j = (w_j' - w_j b_j,t) e^{-b_j} / S
    b_tt     = -sum (w_j'' - 2 w_j' b_j,t - w_j b_j,tt + w_j b_j,t^2) e^{-b_j} / S + b_t^2
    grad b_t = sum q_j g_j + b_t grad b          (non-zero: the mixed term the paper drops)

Computed with the usual log-sum-exp shift by the smallest active term.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from payloadstl.barriers.temporal import smoothstep
from payloadstl.barriers.terms import Term


@dataclass(frozen=True)
class BarrierValue:
    """b and its derivatives at one (r, t); position in world m, time in s.

    ``hess`` is packed (xx, yy, zz, xy, xz, yz). ``active`` is False when no term is
    active (no constraint; ``b`` is then +inf).
    """

    b: float
    grad: tuple[float, float, float]
    hess: tuple[float, float, float, float, float, float]
    b_t: float
    b_tt: float
    grad_t: tuple[float, float, float]
    active: bool
    dominant: int  # index of the waypoint (target) term with the largest weight p_j, -1 if none


#: Terms whose weight exp(-(b_j - ln w_j - min)) is below this add nothing in double precision.
NEGLIGIBLE = 1e-16

INACTIVE = BarrierValue(math.inf, (0.0, 0.0, 0.0), (0.0,) * 6, 0.0, 0.0, (0.0, 0.0, 0.0), False, -1)


def fade_weight(term: Term, t: float) -> tuple[float, float, float]:
    """``(w, w', w'')`` of a term's activity window at time t (s)."""
    if t < term.t_on:
        return 0.0, 0.0, 0.0
    if term.fade_in > 0.0:
        a, da, dda = smoothstep((t - term.t_on) / term.fade_in)
        da /= term.fade_in
        dda /= term.fade_in * term.fade_in
    else:
        a, da, dda = 1.0, 0.0, 0.0
    if t <= term.t_off:
        return a, da, dda
    if term.fade_out <= 0.0:
        return 0.0, 0.0, 0.0
    s, ds, dds = smoothstep((t - term.t_off) / term.fade_out)
    c, dc, ddc = 1.0 - s, -ds / term.fade_out, -dds / (term.fade_out * term.fade_out)
    return a * c, da * c + a * dc, dda * c + 2.0 * da * dc + a * ddc


class CompositeBarrier:
    """The mission barrier b(r, t) of a list of terms (see module docstring).

    Parameters
    ----------
    terms : sequence of Term
    """

    def __init__(self, terms: Sequence[Term]) -> None:
        self.terms = tuple(terms)
        # (index, term, fully-on interval start, end, is a waypoint) for a cheap weight test
        self._plan = tuple(
            (k, term, term.t_on + term.fade_in, term.t_off, getattr(term, "target", False))
            for k, term in enumerate(self.terms)
        )

    def __len__(self) -> int:
        return len(self.terms)

    def eval(self, r: Sequence[float], t: float) -> BarrierValue:
        """Value and derivatives at position ``r`` (3,) and time ``t``."""
        rr = (float(r[0]), float(r[1]), float(r[2]))
        vals = []
        for k, term, full_from, full_to, target in self._plan:
            if full_from <= t <= full_to:  # fully on: w = 1, no fade derivatives
                ev = term.eval(rr, t)
                vals.append((k, 1.0, 0.0, 0.0, ev, ev[0], target))
                continue
            w, dw, ddw = fade_weight(term, t)
            if w <= 1e-300:
                continue
            ev = term.eval(rr, t)
            vals.append((k, w, dw, ddw, ev, ev[0] - math.log(w), target))
        if not vals:
            return INACTIVE
        # shift by the smallest effective term b_j - ln w_j (log-sum-exp)
        m = min(v[5] for v in vals)
        exps = [math.exp(-(v[5] - m)) for v in vals]  # = w_j exp(-(b_j - m))
        s_sum = sum(exps)
        gx = gy = gz = 0.0
        hxx = hyy = hzz = hxy = hxz = hyz = 0.0
        bt = 0.0
        stt = 0.0
        qgx = qgy = qgz = 0.0
        best, best_p = -1, -1.0
        for (k, w, dw, ddw, (_, gj, hj, btj, bttj), _, target), e in zip(vals, exps, strict=True):
            if e < NEGLIGIBLE:
                continue  # p_j < 1e-16: below double precision next to the dominant term (p ~ 1)
            p = e / s_sum
            if target and p > best_p:
                best, best_p = k, p
            g0, g1, g2 = gj
            gx += p * g0
            gy += p * g1
            gz += p * g2
            hxx += p * (hj[0] - g0 * g0)
            hyy += p * (hj[1] - g1 * g1)
            hzz += p * (hj[2] - g2 * g2)
            hxy += p * (hj[3] - g0 * g1)
            hxz += p * (hj[4] - g0 * g2)
            hyz += p * (hj[5] - g1 * g2)
            rw, rww = dw / w, ddw / w
            q = (rw - btj) * p
            bt -= q
            qgx += q * g0
            qgy += q * g1
            qgz += q * g2
            stt += (rww - 2.0 * rw * btj - bttj + btj * btj) * p
        b = m - math.log(s_sum)
        return BarrierValue(
            b=b,
            grad=(gx, gy, gz),
            hess=(hxx + gx * gx, hyy + gy * gy, hzz + gz * gz, hxy + gx * gy, hxz + gx * gz, hyz + gy * gz),
            b_t=bt,
            b_tt=-stt + bt * bt,
            grad_t=(qgx + bt * gx, qgy + bt * gy, qgz + bt * gz),
            active=True,
            dominant=best,
        )
