"""Time-weighted smooth minimum of barrier terms, with exact derivatives.

``b(r, t) = -(1/eta) ln sum_j w_j(t) exp(-eta b_j(r, t))`` where ``w_j`` fades term j in
after ``t_on`` and out after ``t_off`` with the quintic smoothstep (or switches at once
when the fade time is 0), and ``eta > 0`` is the sharpness (``eta = 1`` is the paper's
``-ln sum exp(-b_j)``). A term fading in lowers b continuously; one fading out raises it,
so b never jumps down. ``min_j b_j - ln(M)/eta <= b <= min_j b_j`` for M fully active
terms (the smooth min is conservative, and the gap shrinks as eta grows).

Derivatives (with ``p_j = w_j e^{-eta b_j} / S``, ``rw_j = w_j'/w_j``, ``rww_j = w_j''/w_j``
and ``g_j``, ``H_j`` the terms' gradient and Hessian in r)::

    grad b   = sum p_j g_j
    H        = sum p_j (H_j - eta g_j g_j^T) + eta grad b grad b^T
    b_t      = -sum q_j,          q_j = (rw_j / eta - b_j,t) p_j
    b_tt     = -(1/eta) sum (rww_j - 2 eta rw_j b_j,t - eta b_j,tt + eta^2 b_j,t^2) p_j
               + eta b_t^2
    grad b_t = eta (sum q_j g_j + b_t grad b) + sum p_j G_j
               (non-zero: the mixed term the paper drops; G_j = grad_r b_j,t, non-zero for a tube)

Computed with the usual log-sum-exp shift by the smallest active term.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from payloadstl.barriers.kernels import NEGLIGIBLE, OUT_SIZE, PackedTerms, composite_eval, pack
from payloadstl.barriers.temporal import smoothstep
from payloadstl.barriers.terms import ZERO3, Term, TubeTerm
from payloadstl.jit import AVAILABLE as JIT_AVAILABLE


class BarrierValue(NamedTuple):
    """b and its derivatives at one (r, t); position in world m, time in s.

    ``hess`` is packed (xx, yy, zz, xy, xz, yz). ``active`` is False when no term is
    active (no constraint; ``b`` is then +inf). An immutable typed record built once per
    control step: a NamedTuple, not a frozen dataclass, because the dataclass's ``__init__``
    costs about 1 us of the step and a NamedTuple's 0.2 us (docs/controller.md, Speed).
    """

    b: float
    grad: tuple[float, float, float]
    hess: tuple[float, float, float, float, float, float]
    b_t: float
    b_tt: float
    grad_t: tuple[float, float, float]
    active: bool
    dominant: int  # index of the waypoint (target) term with the largest weight p_j, -1 if none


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
    eta : float
        Sharpness of the smooth min, 1/m (1: the paper's).
    """

    def __init__(self, terms: Sequence[Term], eta: float = 1.0, compiled: bool | None = None) -> None:
        if not (eta > 0 and math.isfinite(eta)):
            raise ValueError(f"smooth-min sharpness eta must be positive, got {eta!r}")
        self.terms = tuple(terms)
        self.eta = float(eta)
        # (index, term, fully-on interval start, end, is a waypoint) for a cheap weight test
        self._plan = tuple(
            (k, term, term.t_on + term.fade_in, term.t_off, getattr(term, "target", False))
            for k, term in enumerate(self.terms)
        )
        #: the tubes (moving centres) among the terms, for the nominal and the tilt preview
        self.tube_terms = tuple(term for term in self.terms if isinstance(term, TubeTerm))
        # all terms at once in compiled code (barriers/kernels.py) when numba is installed and
        # every term is of a kind it knows; else term by term (eval_reference)
        use = JIT_AVAILABLE if compiled is None else bool(compiled and JIT_AVAILABLE)
        self._packed = pack(self.terms) if use and self.terms else None
        if self._packed is not None:
            self._r = np.zeros(3)
            self._scratch = np.zeros((len(self.terms), 20))
            self._out = np.zeros(OUT_SIZE)

    @property
    def packed(self) -> PackedTerms | None:
        """The terms as the compiled kernels read them (``kernels.pack``), None on the reference."""
        return self._packed

    @property
    def compiled(self) -> bool:
        """Whether :meth:`eval` runs the compiled kernel (else :meth:`eval_reference`)."""
        return self._packed is not None

    def __len__(self) -> int:
        return len(self.terms)

    def eval(self, r: Sequence[float], t: float) -> BarrierValue:
        """Value and derivatives at position ``r`` (3,) and time ``t``."""
        pk = self._packed
        if pk is None:
            return self.eval_reference(r, t)
        rr = self._r
        rr[0], rr[1], rr[2] = float(r[0]), float(r[1]), float(r[2])
        out = self._out
        composite_eval(pk.terms, pk.knots, pk.coef, pk.profiles, self.eta, rr, float(t), self._scratch, out)
        o = out.tolist()
        if o[15] == 0.0:
            return INACTIVE
        return BarrierValue(
            o[0], (o[1], o[2], o[3]), (o[4], o[5], o[6], o[7], o[8], o[9]), o[10], o[11],
            (o[12], o[13], o[14]), True, int(o[16]),
        )  # fmt: skip

    def eval_reference(self, r: Sequence[float], t: float) -> BarrierValue:
        """:meth:`eval` term by term in Python (the reference of the compiled kernel)."""
        rr = (float(r[0]), float(r[1]), float(r[2]))
        eta = self.eta
        vals = []
        for k, term, full_from, full_to, target in self._plan:
            if full_from <= t <= full_to:  # fully on: w = 1, no fade derivatives
                ev = term.eval(rr, t)
                vals.append((k, 1.0, 0.0, 0.0, ev, eta * ev[0], target))
                continue
            w, dw, ddw = fade_weight(term, t)
            if w <= 1e-300:
                continue
            ev = term.eval(rr, t)
            vals.append((k, w, dw, ddw, ev, eta * ev[0] - math.log(w), target))
        if not vals:
            return INACTIVE
        # shift by the smallest effective term eta b_j - ln w_j (log-sum-exp)
        m = min(v[5] for v in vals)
        exps = [math.exp(-(v[5] - m)) for v in vals]  # = w_j exp(-(eta b_j - m))
        s_sum = sum(exps)
        gx = gy = gz = 0.0
        hxx = hyy = hzz = hxy = hxz = hyz = 0.0
        bt = 0.0
        stt = 0.0
        qgx = qgy = qgz = 0.0
        pgx = pgy = pgz = 0.0
        best, best_p = -1, -1.0
        for (k, w, dw, ddw, (_, gj, hj, btj, bttj, gtj), _, target), e in zip(vals, exps, strict=True):
            if e < NEGLIGIBLE:
                continue  # p_j < 1e-16: below double precision next to the dominant term (p ~ 1)
            p = e / s_sum
            if target and p > best_p:
                best, best_p = k, p
            g0, g1, g2 = gj
            gx += p * g0
            gy += p * g1
            gz += p * g2
            e0, e1, e2 = eta * g0, eta * g1, eta * g2
            hxx += p * (hj[0] - e0 * g0)
            hyy += p * (hj[1] - e1 * g1)
            hzz += p * (hj[2] - e2 * g2)
            hxy += p * (hj[3] - e0 * g1)
            hxz += p * (hj[4] - e0 * g2)
            hyz += p * (hj[5] - e1 * g2)
            rw, rww = dw / w, ddw / w
            q = (rw / eta - btj) * p
            bt -= q
            qgx += q * g0
            qgy += q * g1
            qgz += q * g2
            stt += (rww - 2.0 * eta * rw * btj - eta * bttj + eta * eta * btj * btj) * p
            if gtj is not ZERO3:
                pgx += p * gtj[0]
                pgy += p * gtj[1]
                pgz += p * gtj[2]
        b = (m - math.log(s_sum)) / eta
        ex, ey, ez = eta * gx, eta * gy, eta * gz
        return BarrierValue(
            b=b,
            grad=(gx, gy, gz),
            hess=(hxx + ex * gx, hyy + ey * gy, hzz + ez * gz, hxy + ex * gy, hxz + ex * gz, hyz + ey * gz),
            b_t=bt,
            b_tt=-stt / eta + eta * bt * bt,
            grad_t=(eta * (qgx + bt * gx) + pgx, eta * (qgy + bt * gy) + pgy, eta * (qgz + bt * gz) + pgz),
            active=True,
            dominant=best,
        )
