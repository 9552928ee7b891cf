"""The composite barrier over all its terms in one compiled call (numba, :mod:`payloadstl.jit`).

:meth:`payloadstl.barriers.compose.CompositeBarrier.eval_reference` evaluates the smooth
minimum term by term in Python (the readable reference); :func:`pack` writes the terms as
arrays once (:class:`PackedTerms`) and :func:`composite_eval` evaluates value, gradient,
Hessian, time derivatives and the mixed derivative over all of them at once, with the same
equations in the same order (tested to rounding, ``tests/barriers/test_kernels.py``). A
term kind or temporal template this file does not know (a user's own) leaves the barrier on
the reference.

Row of ``terms`` (one per term, :data:`WIDTH` floats): 0 kind (0 ball, 1 outside ball,
2 half-space, 3 tube), 1 t_on, 2 t_off, 3 fade_in, 4 fade_out, 5 t_on + fade_in, 6 target,
7-9 centre or normal, 10 eps (ball, tube) or radius (outside), 11 Gamma kind (0 constant,
1 linear, 2 exponential, 3 smoothstep), 12-15 its parameters; a tube's 16 radius at the
start, 17 cruise, 18 end, 19 start share, 20 end share, 21 length of its time law, 22 first
knot in ``knots``, 23 pieces, 24 first entry in ``profiles``, 25 phases, 26 first
coefficient in ``coef``, 27 first entry of its radius law in ``profiles`` and 28 its phases
(0: the radius of the progress, ``TubeTerm.radius_law``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from payloadstl.barriers.temporal import Constant, Exponential, Linear, SmoothStep
from payloadstl.barriers.terms import EPS, BallTerm, HalfSpaceTerm, OutsideBallTerm, Term, TubeTerm
from payloadstl.jit import njit

#: Modules whose code or constants this module's cached kernels bake in (payloadstl.jit.sources_digest).
CALLEE_MODULES = ("payloadstl.barriers.terms", "payloadstl.barriers.temporal", "payloadstl.jit")
CALLEES_DIGEST = "75be104f5d9a09e6"

WIDTH = 29
#: ``out`` of :func:`composite_eval`: b, grad (3), hess (6), b_t, b_tt, grad_t (3), active, dominant.
OUT_SIZE = 17
#: Terms whose weight exp(-(b_j - ln w_j - min)) is below this add nothing in double precision.
NEGLIGIBLE = 1e-16


@dataclass(frozen=True)
class PackedTerms:
    """The terms of a composite as arrays (module docstring)."""

    terms: np.ndarray
    knots: np.ndarray
    coef: np.ndarray
    profiles: np.ndarray


def _gamma_row(g: object) -> list[float] | None:
    if isinstance(g, Constant) and type(g) is Constant:
        return [0.0, g.value, 0.0, 0.0, 0.0]
    if isinstance(g, Linear) and type(g) is Linear:
        return [1.0, g.offset, g.slope, 0.0, 0.0]
    if isinstance(g, Exponential) and type(g) is Exponential:
        return [2.0, g.amplitude, g.rate, g.offset, 0.0]
    if isinstance(g, SmoothStep) and type(g) is SmoothStep:
        return [3.0, g.start, g.end, g.t0, g.t1]
    return None


def pack(terms: tuple[Term, ...]) -> PackedTerms | None:
    """The terms as arrays, or None when one of them is of a kind this module does not know."""
    rows: list[list[float]] = []
    knots: list[float] = []
    coef: list[float] = []
    profiles: list[float] = []
    for term in terms:
        row = [0.0] * WIDTH
        kind = type(term)
        if isinstance(term, BallTerm) and kind is BallTerm:
            gam = _gamma_row(term.gamma)
            if gam is None:
                return None
            row[0], row[10] = 0.0, term.eps
            row[7:10] = term.center
            row[11:16] = gam
        elif isinstance(term, OutsideBallTerm) and kind is OutsideBallTerm:
            row[0], row[10] = 1.0, term.radius
            row[7:10] = term.center
        elif isinstance(term, HalfSpaceTerm) and kind is HalfSpaceTerm:
            gam = _gamma_row(term.gamma)
            if gam is None:
                return None
            row[0] = 2.0
            row[7:10] = term.normal
            row[11:16] = gam
        elif isinstance(term, TubeTerm) and kind is TubeTerm:
            row[0], row[10] = 3.0, term.eps
            row[7:10] = term.center
            se = term.shrink if math.isnan(term.shrink_end) else term.shrink_end
            radii = [term.radius_start, term.cruise(), term.radius_end]
            row[16:22] = [*radii, term.shrink, se, term.timing.length]
            row[22], row[23], row[26] = float(len(knots)), float(len(term.path.coef)), float(len(coef))
            knots.extend(term.path.knots)
            for piece in term.path.coef:
                for axis in piece:
                    coef.extend(axis)
            tm = term.timing
            row[24], row[25] = float(len(profiles)), float(len(tm.j))
            profiles.extend([*tm.t, *tm.j, *tm.p, *tm.v, *tm.a])
            law = term.radius_law
            if law is not None:
                row[27], row[28] = float(len(profiles)), float(len(law.j))
                profiles.extend([*law.t, *law.j, *law.p, *law.v, *law.a])
        else:
            return None
        row[1:7] = [term.t_on, term.t_off, term.fade_in, term.fade_out, term.t_on + term.fade_in,
                    1.0 if getattr(term, "target", False) else 0.0]  # fmt: skip
        rows.append(row)
    return PackedTerms(
        np.array(rows, dtype=float).reshape(-1, WIDTH),
        np.array([*knots, 0.0], dtype=float),
        np.array([*coef, 0.0], dtype=float),
        np.array([*profiles, 0.0], dtype=float),
    )


@njit(cache=True, inline="always")
def _smoothstep(tau: float) -> tuple[float, float, float]:
    if tau <= 0.0:
        return 0.0, 0.0, 0.0
    if tau >= 1.0:
        return 1.0, 0.0, 0.0
    t2 = tau * tau
    return (
        t2 * tau * (10.0 - 15.0 * tau + 6.0 * t2),
        30.0 * t2 * (1.0 - tau) ** 2,
        60.0 * tau * (1.0 - tau) * (1.0 - 2.0 * tau),
    )


@njit(cache=True)
def _gamma(row: np.ndarray, t: float) -> tuple[float, float, float]:
    kind = row[11]
    if kind == 0.0:
        return row[12], 0.0, 0.0
    if kind == 1.0:
        return row[12] + row[13] * t, row[13], 0.0
    if kind == 2.0:
        e = row[12] * math.exp(-row[13] * t)
        return e + row[14], -row[13] * e, row[13] * row[13] * e
    span = row[15] - row[14]
    s, ds, dds = _smoothstep((t - row[14]) / span)
    delta = row[13] - row[12]
    return row[12] + delta * s, delta * ds / span, delta * dds / (span * span)


@njit(cache=True)
def fade_window(row: np.ndarray, t: float) -> tuple[float, float, float]:
    """``(w, w', w'')`` of a term's activity window at t (compose.fade_weight) from its row."""
    t_on, t_off, fade_in, fade_out = row[1], row[2], row[3], row[4]
    if t < t_on:
        return 0.0, 0.0, 0.0
    if fade_in > 0.0:
        a, da, dda = _smoothstep((t - t_on) / fade_in)
        da /= fade_in
        dda /= fade_in * fade_in
    else:
        a, da, dda = 1.0, 0.0, 0.0
    if t <= t_off:
        return a, da, dda
    if fade_out <= 0.0:
        return 0.0, 0.0, 0.0
    s, ds, dds = _smoothstep((t - t_off) / fade_out)
    c, dc, ddc = 1.0 - s, -ds / fade_out, -dds / (fade_out * fade_out)
    return a * c, da * c + a * dc, dda * c + 2.0 * da * dc + a * ddc


@njit(cache=True)
def _law(prof: np.ndarray, base: int, phases: int, length: float, t: float) -> tuple[float, float, float]:
    """A JerkProfile's (s, s', s'') at t (timing.JerkProfile.eval)."""
    tt = prof[base : base + phases + 1]
    if t <= tt[0]:
        return 0.0, 0.0, 0.0
    if t >= tt[phases]:
        return length, 0.0, 0.0
    k = int(np.searchsorted(tt, t, side="right")) - 1
    k = min(max(k, 0), phases - 1)
    h = t - tt[k]
    j = prof[base + phases + 1 + k]
    p = prof[base + 2 * phases + 1 + k]
    v = prof[base + 3 * phases + 1 + k]
    a = prof[base + 4 * phases + 1 + k]
    return p + h * (v + h * (0.5 * a + h * j / 6.0)), v + h * (a + 0.5 * h * j), a + h * j


@njit(cache=True)
def tube_centre(row: np.ndarray, knots: np.ndarray, coef: np.ndarray, prof: np.ndarray, t: float,
                c: np.ndarray, cd: np.ndarray, cdd: np.ndarray) -> tuple[float, float, float]:  # fmt: skip
    """A tube's centre at t (TubeTerm.reference) into ``c, c', c''`` (world m, m/s, m/s^2); returns
    its time law ``(s, s', s'')``. ``row`` is the tube's row of :func:`pack`."""
    s, sd, sdd = _law(prof, int(row[24]), int(row[25]), row[21], t)
    # the path at s (GeometricPath.eval)
    k0, pieces = int(row[22]), int(row[23])
    kn = knots[k0 : k0 + pieces + 1]
    u = min(max(s, 0.0), kn[pieces])
    k = int(np.searchsorted(kn, u, side="right")) - 1
    k = min(max(k, 0), pieces - 1)
    h = u - kn[k]
    off = int(row[26]) + 12 * k
    for d in range(3):
        q = off + 4 * d
        c3, c2, c1, c0 = coef[q], coef[q + 1], coef[q + 2], coef[q + 3]
        p = c0 + h * (c1 + h * (c2 + h * c3))
        pu = c1 + h * (2.0 * c2 + 3.0 * h * c3)
        puu = 2.0 * c2 + 6.0 * h * c3
        c[d] = p
        cd[d] = pu * sd
        cdd[d] = puu * sd * sd + pu * sdd
    return s, sd, sdd


@njit(cache=True)
def _tube(row: np.ndarray, knots: np.ndarray, coef: np.ndarray, prof: np.ndarray, r: np.ndarray, t: float,
          out: np.ndarray) -> None:  # fmt: skip
    """A TubeTerm's value and derivatives into out[0:15] (b, grad, hess, b_t, b_tt, grad_t)."""
    length = row[21]
    c = np.empty(3)
    cd = np.empty(3)
    cdd = np.empty(3)
    s, sd, sdd = tube_centre(row, knots, coef, prof, t, c, cd, cdd)
    # radius (TubeTerm._radius)
    if row[28] > 0.0:  # a law of time: the drop from the start radius
        drop, ddrop, dddrop = _law(prof, int(row[27]), int(row[28]), row[16] - row[18], t)
        g, dg, ddg = row[16] - drop, -ddrop, -dddrop
    elif length <= 0.0:
        g, dg, ddg = row[18], 0.0, 0.0
    else:
        x = s / length
        start, cruise, end, shrink, se = row[16], row[17], row[18], row[19], row[20]
        a, da, dda = _smoothstep(x / shrink)
        b, db, ddb = _smoothstep((x - 1.0 + se) / se)
        ki, ke = 1.0 / shrink, 1.0 / se
        gg = start + (cruise - start) * a + (end - cruise) * b
        gx = (cruise - start) * da * ki + (end - cruise) * db * ke
        gxx = (cruise - start) * dda * ki * ki + (end - cruise) * ddb * ke * ke
        g, dg, ddg = gg, gx * sd / length, (gxx * sd * sd / length + gx * sdd) / length
    eps = row[10]
    dx, dy, dz = r[0] - c[0], r[1] - c[1], r[2] - c[2]
    dist = math.sqrt(dx * dx + dy * dy + dz * dz + eps * eps)
    if dist < EPS:
        dist = EPS
    inv = 1.0 / dist
    ux, uy, uz = dx * inv, dy * inv, dz * inv
    vx, vy, vz = cd[0], cd[1], cd[2]
    uc = ux * vx + uy * vy + uz * vz
    out[0] = g - dist
    out[1], out[2], out[3] = -ux, -uy, -uz
    out[4] = -(1.0 - ux * ux) * inv
    out[5] = -(1.0 - uy * uy) * inv
    out[6] = -(1.0 - uz * uz) * inv
    out[7] = ux * uy * inv
    out[8] = ux * uz * inv
    out[9] = uy * uz * inv
    out[10] = dg + uc
    out[11] = ddg + ux * cdd[0] + uy * cdd[1] + uz * cdd[2] + (uc * uc - (vx * vx + vy * vy + vz * vz)) * inv
    out[12] = (vx - ux * uc) * inv
    out[13] = (vy - uy * uc) * inv
    out[14] = (vz - uz * uc) * inv


@njit(cache=True)
def _term(row: np.ndarray, knots: np.ndarray, coef: np.ndarray, prof: np.ndarray, r: np.ndarray, t: float,
          out: np.ndarray) -> None:  # fmt: skip
    """One term's value and derivatives into out[0:15] (terms.py, each kind's eval)."""
    kind = row[0]
    if kind == 3.0:
        _tube(row, knots, coef, prof, r, t, out)
        return
    for i in range(15):
        out[i] = 0.0
    if kind == 2.0:
        g, dg, ddg = _gamma(row, t)
        out[0] = g - (row[7] * r[0] + row[8] * r[1] + row[9] * r[2])
        out[1], out[2], out[3] = -row[7], -row[8], -row[9]
        out[10], out[11] = dg, ddg
        return
    dx, dy, dz = r[0] - row[7], r[1] - row[8], r[2] - row[9]
    if kind == 1.0:
        d = max(math.sqrt(dx * dx + dy * dy + dz * dz), EPS)
        ux, uy, uz = dx / d, dy / d, dz / d
        inv = 1.0 / d
        out[0] = d - row[10]
        out[1], out[2], out[3] = ux, uy, uz
        out[4], out[5], out[6] = (1.0 - ux * ux) * inv, (1.0 - uy * uy) * inv, (1.0 - uz * uz) * inv
        out[7], out[8], out[9] = -ux * uy * inv, -ux * uz * inv, -uy * uz * inv
        return
    eps = row[10]
    d = math.sqrt(dx * dx + dy * dy + dz * dz + eps * eps)
    if d < EPS:
        d = EPS
    ux, uy, uz = dx / d, dy / d, dz / d
    g, dg, ddg = _gamma(row, t)
    inv = 1.0 / d
    out[0] = g - d
    out[1], out[2], out[3] = -ux, -uy, -uz
    out[4], out[5], out[6] = -(1.0 - ux * ux) * inv, -(1.0 - uy * uy) * inv, -(1.0 - uz * uz) * inv
    out[7], out[8], out[9] = ux * uy * inv, ux * uz * inv, uy * uz * inv
    out[10], out[11] = dg, ddg


# One compiled call per step (numba): split, each part is typed and compiled on its own and
# called across a dispatcher boundary; kept whole on purpose (docs/architecture.md, Kernels).
@njit(cache=True)
def composite_eval(terms: np.ndarray, knots: np.ndarray, coef: np.ndarray, prof: np.ndarray, eta: float,  # noqa: PLR0915
                   r: np.ndarray, t: float, scratch: np.ndarray, out: np.ndarray) -> None:  # fmt: skip
    """The smooth minimum and its derivatives (compose.CompositeBarrier.eval_reference) into ``out``.

    ``scratch`` (M, 20): per term its value and derivatives (0-14), w, w', w'' (15-17), the
    effective value eta b - ln w (18) and whether it is active (19).
    """
    m_terms = terms.shape[0]
    n_on = 0
    m = math.inf
    for k in range(m_terms):
        row = terms[k]
        sc = scratch[k]
        sc[19] = 0.0
        if row[5] <= t <= row[2]:  # fully on: w = 1, no fade derivatives
            _term(row, knots, coef, prof, r, t, sc)
            sc[15], sc[16], sc[17] = 1.0, 0.0, 0.0
            sc[18] = eta * sc[0]
        else:
            w, dw, ddw = fade_window(row, t)
            if w <= 1e-300:
                continue
            _term(row, knots, coef, prof, r, t, sc)
            sc[15], sc[16], sc[17] = w, dw, ddw
            sc[18] = eta * sc[0] - math.log(w)
        sc[19] = 1.0
        n_on += 1
        m = min(m, sc[18])
    for i in range(OUT_SIZE):
        out[i] = 0.0
    if n_on == 0:
        out[0] = math.inf
        out[16] = -1.0
        return
    s_sum = 0.0
    for k in range(m_terms):
        if scratch[k, 19] > 0.0:
            s_sum += math.exp(-(scratch[k, 18] - m))
    gx = gy = gz = 0.0
    hxx = hyy = hzz = hxy = hxz = hyz = 0.0
    bt = 0.0
    stt = 0.0
    qgx = qgy = qgz = 0.0
    pgx = pgy = pgz = 0.0
    best, best_p = -1, -1.0
    for k in range(m_terms):
        sc = scratch[k]
        if sc[19] == 0.0:
            continue
        e = math.exp(-(sc[18] - m))
        if e < NEGLIGIBLE:
            continue
        p = e / s_sum
        if terms[k, 6] > 0.0 and p > best_p:
            best, best_p = k, p
        g0, g1, g2 = sc[1], sc[2], sc[3]
        gx += p * g0
        gy += p * g1
        gz += p * g2
        e0, e1, e2 = eta * g0, eta * g1, eta * g2
        hxx += p * (sc[4] - e0 * g0)
        hyy += p * (sc[5] - e1 * g1)
        hzz += p * (sc[6] - e2 * g2)
        hxy += p * (sc[7] - e0 * g1)
        hxz += p * (sc[8] - e0 * g2)
        hyz += p * (sc[9] - e1 * g2)
        w = sc[15]
        rw, rww = sc[16] / w, sc[17] / w
        btj, bttj = sc[10], sc[11]
        q = (rw / eta - btj) * p
        bt -= q
        qgx += q * g0
        qgy += q * g1
        qgz += q * g2
        stt += (rww - 2.0 * eta * rw * btj - eta * bttj + eta * eta * btj * btj) * p
        pgx += p * sc[12]
        pgy += p * sc[13]
        pgz += p * sc[14]
    ex, ey, ez = eta * gx, eta * gy, eta * gz
    out[0] = (m - math.log(s_sum)) / eta
    out[1], out[2], out[3] = gx, gy, gz
    out[4], out[5], out[6] = hxx + ex * gx, hyy + ey * gy, hzz + ez * gz
    out[7], out[8], out[9] = hxy + ex * gy, hxz + ex * gz, hyz + ey * gz
    out[10] = bt
    out[11] = -stt / eta + eta * bt * bt
    out[12] = eta * (qgx + bt * gx) + pgx
    out[13] = eta * (qgy + bt * gy) + pgy
    out[14] = eta * (qgz + bt * gz) + pgz
    out[15] = 1.0
    out[16] = float(best)
