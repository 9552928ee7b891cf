"""Tubes: the timed path's and the tube term's derivatives against finite differences."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from payloadstl.barriers import CompositeBarrier, Constant
from payloadstl.barriers.synthesis import DeadlineError, SynthesisOptions, compile_spec
from payloadstl.barriers.terms import BallTerm, OutsideBallTerm, TubeTerm
from payloadstl.plan.path import GeometricPath, Sphere, around_sphere, plan_leg
from payloadstl.plan.timing import curve_speed_cap, minimum_time, rest_to_rest

pytest.importorskip("ruckig")

H = 1e-5


def _curve() -> GeometricPath:
    pts = np.array([[0.0, 0.0, 2.0], [3.0, 1.0, 2.5], [5.0, 4.0, 3.0], [8.0, 4.0, 2.0]])
    d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
    return GeometricPath.through(pts, d0 / np.linalg.norm(d0), d1 / np.linalg.norm(d1))


def _tube(eps: float = 0.2, shrink_end: float = math.nan) -> TubeTerm:
    path = _curve()
    timing = rest_to_rest(path.length, 2.0, 2.0, 1.5, 3.0, duration=8.0)
    end = tuple(path.eval(path.length)[0])
    return TubeTerm(path, timing, 1.2, 0.4, end, 0.7, 0.3, eps, "tube", t_on=1.0, shrink_end=shrink_end)


def test_profile_is_rest_to_rest_and_c2():
    prof = rest_to_rest(6.0, 1.0, 2.0, 1.5, 3.0, duration=7.0)
    assert prof.t0 == 1.0 and prof.t1 == pytest.approx(8.0)
    assert prof.eval(0.5) == (0.0, 0.0, 0.0) and prof.eval(9.0) == (6.0, 0.0, 0.0)
    s_end, v_end, a_end = prof.eval(prof.t1 - 1e-9)
    assert s_end == pytest.approx(6.0, abs=1e-6) and abs(v_end) < 1e-6 and abs(a_end) < 1e-6
    for t in np.linspace(1.05, 7.95, 41):
        _, v, a = prof.eval(t)
        sp, vp, _ = prof.eval(t + H)
        sm, vm, _ = prof.eval(t - H)
        assert v == pytest.approx((sp - sm) / (2 * H), abs=1e-6)
        assert a == pytest.approx((vp - vm) / (2 * H), abs=1e-5)
    vmax, amax = prof.peak()
    assert vmax <= 2.0 + 1e-9 and amax <= 1.5 + 1e-9


def test_minimum_time_beats_the_stretched_one():
    assert minimum_time(6.0, 2.0, 1.5, 3.0) < 7.0


def test_path_derivatives():
    path = _curve()
    for u in np.linspace(0.1, path.length - 0.1, 23):
        _, d, dd = path.eval(u)
        pp, dp, _ = path.eval(u + H)
        pm, dm, _ = path.eval(u - H)
        np.testing.assert_allclose(d, (np.array(pp) - pm) / (2 * H), atol=1e-6)
        np.testing.assert_allclose(dd, (np.array(dp) - dm) / (2 * H), atol=1e-5)
    np.testing.assert_allclose(path.eval(0.0)[0], [0, 0, 2])
    np.testing.assert_allclose(path.eval(path.length)[0], [8, 4, 2])


@pytest.mark.parametrize("shrink_end", [math.nan, 0.5])
@pytest.mark.parametrize("t", [0.5, 2.3, 4.0, 6.1, 8.5, 9.7, 12.0])
def test_tube_term_derivatives(t, shrink_end):
    term = _tube(shrink_end=shrink_end)
    r = (2.0, 1.5, 2.2)
    ev = term.eval(r, t)

    def b(rr, tt):
        return term.eval(tuple(rr), tt).b

    bt = (b(r, t + H) - b(r, t - H)) / (2 * H)
    btt = (b(r, t + 1e-4) - 2 * b(r, t) + b(r, t - 1e-4)) / 1e-8
    assert ev.b_t == pytest.approx(bt, abs=1e-6)
    assert ev.b_tt == pytest.approx(btt, abs=2e-3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = H
        rp, rm = np.array(r) + e, np.array(r) - e
        assert ev.grad[i] == pytest.approx((b(rp, t) - b(rm, t)) / (2 * H), abs=1e-6)
        gt = (term.eval(tuple(rp), t).b_t - term.eval(tuple(rm), t).b_t) / (2 * H)
        assert ev.grad_t[i] == pytest.approx(gt, abs=1e-6)


@pytest.mark.parametrize("t", [2.5, 4.4, 7.9])
def test_composite_with_a_tube_mixed_derivative(t):
    comp = CompositeBarrier(
        [
            _tube(),
            OutsideBallTerm((4.0, 0.0, 2.0), 1.0, "obstacle"),
            BallTerm((0.0, 0.0, 2.0), Constant(0.5), label="prev", t_off=3.0, fade_out=1.0),
        ],
        eta=2.0,
    )
    r = np.array([2.5, 1.0, 2.3])
    ev = comp.eval(r, t)
    for i in range(3):
        e = np.zeros(3)
        e[i] = H
        gt = (comp.eval(r + e, t).b_t - comp.eval(r - e, t).b_t) / (2 * H)
        assert ev.grad_t[i] == pytest.approx(gt, abs=1e-6)
    btt = (comp.eval(r, t + 1e-4).b - 2 * ev.b + comp.eval(r, t - 1e-4).b) / 1e-8
    assert ev.b_tt == pytest.approx(btt, abs=3e-3)


def test_plan_leg_keeps_the_clearance():
    ball = Sphere((10.0, 0.0, 3.0), 2.0, "dist(x, y, z, 10, 0, 3) >= 2")
    leg = plan_leg((0.0, 0.0, 3.0), (20.0, 0.0, 3.0), [ball], [], lambda s: 1.0, 0.3, "leg 1")
    assert not leg.straight
    pts = leg.path.samples(0.02)
    gap = np.linalg.norm(pts - np.array(ball.center), axis=1) - ball.radius
    assert gap.min() >= 1.0 + 0.3 - 0.02 - 1e-9
    np.testing.assert_allclose(pts[0], [0, 0, 3], atol=1e-9)
    np.testing.assert_allclose(pts[-1], [20, 0, 3], atol=1e-9)
    assert leg.path.length < 20.0 + 2 * math.pi  # a detour, not a tour
    again = plan_leg((0.0, 0.0, 3.0), (20.0, 0.0, 3.0), [ball], [], lambda s: 1.0, 0.3, "leg 1")
    assert again.path == leg.path  # seeded: the same mission compiles to the same barrier


def test_plan_leg_straight_when_clear():
    ball = Sphere((10.0, 5.0, 3.0), 2.0)
    leg = plan_leg((0.0, 0.0, 3.0), (20.0, 0.0, 3.0), [ball], [], lambda s: 1.0, 0.3, "leg 1")
    assert leg.straight and leg.path.length == pytest.approx(20.0)


@pytest.mark.parametrize("offset", [0.0, 0.7, -1.2])
def test_around_sphere_is_the_tangent_arc_tangent_path(offset):
    a, b, c, r = np.array([0.0, 0.0, 3.0]), np.array([12.0, 0.0, 3.0]), np.array([6.0, offset, 3.0]), 2.0
    pts = around_sphere(a, b, c, r, step=0.01)
    np.testing.assert_allclose(pts[0], a) and np.testing.assert_allclose(pts[-1], b)
    assert np.all(np.linalg.norm(pts - c, axis=1) >= r - 1e-9)  # never inside
    # length: two tangents and the arc between the tangent points (the shortest way around)
    length = float(np.sum(np.linalg.norm(np.diff(pts, axis=0), axis=1)))
    da, db = np.linalg.norm(a - c), np.linalg.norm(b - c)
    ta, tb = math.sqrt(da**2 - r**2), math.sqrt(db**2 - r**2)
    ang = math.acos(np.dot(a - c, b - c) / (da * db)) - math.acos(r / da) - math.acos(r / db)
    assert length == pytest.approx(ta + tb + r * ang, rel=1e-4)
    # on the side of the segment: the detour bulges away from the centre
    assert np.sign(np.mean(pts[:, 1])) == (-np.sign(offset) if offset else np.sign(np.mean(pts[:, 1])))


def test_around_sphere_with_the_ball_behind_the_start():
    # found by `payloadstl bench missions --seed 42`: the ball's centre projects before the
    # start, and a filter for "the far side" rejected both tangent paths (ValueError)
    a, b = np.array([9.053, -5.362, 2.491]), np.array([8.424, -1.809, 4.288])
    c, r = np.array([6.276, -5.147, 1.511]), 2.9231590369666867
    pts = around_sphere(a, b, c, r, step=0.01)
    np.testing.assert_allclose(pts[0], a) and np.testing.assert_allclose(pts[-1], b)
    assert np.all(np.linalg.norm(pts - c, axis=1) >= r - 1e-9)


def test_sample_matches_eval():
    prof = rest_to_rest(6.0, 1.0, 2.0, 1.5, 3.0, duration=7.0)
    ts = np.linspace(0.0, 9.0, 37)
    s, sd, sdd = prof.sample(ts)
    np.testing.assert_allclose(np.column_stack([s, sd, sdd]), [prof.eval(float(t)) for t in ts], atol=1e-12)


def _arc(radius: float, sweep: float) -> GeometricPath:
    """A circular arc of constant curvature 1 / radius (m) in the plane z = 2."""
    q = np.linspace(0.0, sweep, 80)
    pts = np.column_stack([radius * np.sin(q), radius * (1.0 - np.cos(q)), np.full(q.size, 2.0)])
    return GeometricPath.through(
        pts, np.array([1.0, 0.0, 0.0]), np.array([np.cos(sweep), np.sin(sweep), 0.0])
    )


def test_speed_cap_on_a_constant_bend_is_sqrt_a_over_kappa():
    # a 10 m arc of radius 2 m: the cruise runs on the bend, so the cap is the single one
    path = _arc(2.0, 5.0)
    u, kappa = path.curvature()
    cap = curve_speed_cap(u, kappa, 3.0, 1.0, 4.0)
    assert cap == pytest.approx(math.sqrt(1.0 * 2.0), rel=0.03)
    assert curve_speed_cap(*GeometricPath.straight((0, 0, 0), (9, 0, 0)).curvature(), 3.0, 1.0, 4.0) == 3.0


def test_speed_cap_ignores_a_sharp_bend_where_the_profile_is_slow():
    # a 0.1 m radius hook in the first 15 cm, then 8 m straight: the single cap would be
    # sqrt(a / 10) = 0.32 m/s for the whole leg
    hook = np.array([[0.1 * math.sin(q), 0.1 * (1 - math.cos(q)), 2.0] for q in np.linspace(0, 1.5, 12)])
    tail = hook[-1] + np.outer(np.linspace(0.05, 8.0, 40), [math.cos(1.5), math.sin(1.5), 0.0])
    pts = np.vstack([hook, tail])
    path = GeometricPath.through(
        pts, np.array([1.0, 0.0, 0.0]), np.array([math.cos(1.5), math.sin(1.5), 0.0])
    )
    u, kappa = path.curvature()
    single = math.sqrt(1.0 / kappa.max())
    cap = curve_speed_cap(u, kappa, 3.0, 1.0, 4.0)
    assert cap > 4 * single
    # and the cap's quickest profile keeps the averaged lateral acceleration in budget
    prof = rest_to_rest(path.length, 0.0, cap, 1.0, 4.0)
    ts = np.arange(0.0, prof.t1, 0.02)
    s, sd, _ = prof.sample(ts)
    lateral = np.interp(s, u, kappa) * sd**2
    c = np.concatenate([[0.0], np.cumsum(lateral)])
    assert ((c[25:] - c[:-25]) / 25).max() <= 1.0 + 1e-6


def _short_fast_tube() -> TubeTerm:
    """A 3 m straight leg flown in 3 s whose radius shrinks from 1.2 m to 0.5 m and to 0.2 m."""
    path = GeometricPath.straight((0.0, 0.0, 2.0), (3.0, 0.0, 2.0))
    timing = rest_to_rest(3.0, 0.0, 3.0, 2.0, 8.0, duration=3.0)
    return TubeTerm(path, timing, 1.2, 0.2, (3.0, 0.0, 2.0), 0.5, 0.25, 0.1, "fast")


def _row_on_centre(tube: TubeTerm, k1: float, k2: float, delta: float = 0.0) -> float:
    """Smallest b'' + (k1 + k2) b' + k1 k2 b / 2 - delta with the payload on the centre (and
    following it), by finite differences of the term's own value: independent of the radius's
    derivatives and of the condition's code. Over the motion and the radius law's tail."""
    t1 = tube.timing.t1 if tube.radius_law is None else max(tube.timing.t1, tube.radius_law.t1)
    worst = math.inf
    for t in np.linspace(tube.timing.t0 + 0.01, t1 - 0.01, 400):

        def b(tt: float) -> float:
            return tube.eval(tube.reference(tt)[0], tt).b

        d1 = (b(t + 1e-4) - b(t - 1e-4)) / 2e-4
        d2 = (b(t + 1e-3) - 2 * b(t) + b(t - 1e-3)) / 1e-6
        worst = min(worst, d2 + (k1 + k2) * d1 + 0.5 * k1 * k2 * b(t) - delta)
    return worst


def test_a_tube_the_row_cannot_follow_is_flown_with_a_radius_law_that_meets_the_row():
    from payloadstl.barriers.shrink import RowGains, shrink_margin
    from payloadstl.barriers.synthesis import shaped_tube
    from payloadstl.plan.fragment import Ball

    tube = _short_fast_tube()
    gains = RowGains(2.0, 2.0, "linear", 0.08)
    assert _row_on_centre(tube, 2.0, 2.0, 0.08) < -5.0  # 1 m of shrink in 3 s: far too quick
    lit = Ball((3.0, 0.0, 2.0), 0.6)
    shaped = shaped_tube(tube, gains, lit, need=8.0, where="'test'")
    assert shaped.radius_law is not None
    # met everywhere, with the finite-difference row (the law keeps 0.02 m/s^2 at its knots)
    assert _row_on_centre(shaped, 2.0, 2.0, 0.08) > 0.0
    assert shrink_margin(shaped, gains) > 0.0
    # the law starts at the planned radius and settles on the end radius, C^2 in between
    assert shaped.radius(0.0) == (1.2, 0.0, 0.0)
    assert shaped.radius(shaped.radius_law.t1 + 1.0)[0] == pytest.approx(0.2, abs=1e-6)
    for t in np.linspace(0.05, shaped.radius_law.t1 - 0.05, 50):
        _, dg, ddg = shaped.radius(t)
        ahead, behind = shaped.radius(t + 1e-5), shaped.radius(t - 1e-5)
        assert dg == pytest.approx((ahead[0] - behind[0]) / 2e-5, abs=1e-5)
        assert ddg == pytest.approx((ahead[1] - behind[1]) / 2e-5, abs=1e-3)
    # a deadline before the law has shrunk the ball inside 0.9 R is refused, saying why
    with pytest.raises(DeadlineError, match="shrinks too slowly"):
        shaped_tube(tube, gains, Ball((3.0, 0.0, 2.0), 0.45), need=3.0, where="'test'")  # 0.455 m at 3 s
    # an end radius the margin cannot hold has no law at all
    with pytest.raises(DeadlineError, match="cannot shrink to its end radius"):
        shaped_tube(tube, RowGains(2.0, 2.0, "linear", 0.5), lit, need=8.0, where="'test'")


def test_a_tube_the_row_follows_keeps_its_planned_radius():
    from payloadstl.barriers.shrink import RowGains
    from payloadstl.barriers.synthesis import shaped_tube, tube_shrink_shares
    from payloadstl.plan.fragment import Ball

    tube = _short_fast_tube()
    slow = TubeTerm(tube.path, rest_to_rest(3.0, 0.0, 1.0, 0.3, 1.2, duration=20.0), 0.6, 0.4,
                    (3.0, 0.0, 2.0), 0.5, 0.25, 0.1, "slow")  # fmt: skip
    assert _row_on_centre(slow, 2.0, 2.0) > 0
    gains = RowGains(2.0, 2.0)
    assert tube_shrink_shares(slow, gains) == slow
    assert shaped_tube(slow, gains, Ball((3.0, 0.0, 2.0), 1.0), 20.0, "'test'") == slow


def test_the_fade_in_is_counted_in_the_shrink_condition():
    """During a fade-in the smooth min adds -ln(w) / eta; the condition evaluates it exactly
    (against finite differences of that term) and, before eta is known, only where negative."""
    from payloadstl.barriers.compose import fade_weight
    from payloadstl.barriers.shrink import RowGains, centre_row

    tube = replace(_short_fast_tube(), t_on=0.0, fade_in=0.2)
    gains = RowGains(2.0, 2.0, "linear", 0.0, 1.0)
    ts, psi = centre_row(tube, gains)
    _, worst = centre_row(tube, gains, worst_fade=True)
    assert np.all(worst <= psi + 1e-12)

    def fade(tt: float) -> float:
        return -math.log(fade_weight(tube, tt)[0])

    for k in np.flatnonzero((ts > 0.05) & (ts < 0.15))[::3]:
        t = float(ts[k])
        g, dg, ddg = tube.radius(t)
        d1 = (fade(t + 1e-5) - fade(t - 1e-5)) / 2e-5
        d2 = (fade(t + 1e-4) - 2 * fade(t) + fade(t - 1e-4)) / 1e-8
        want = ddg + d2 + 4.0 * (dg + d1) + 2.0 * (g - tube.eps + fade(t))
        assert psi[k] == pytest.approx(want, rel=1e-4, abs=1e-3)


def _gap_spec(w: float):
    """6 m to a stop between two balls 1 m apart at their surfaces, within w seconds."""
    from payloadstl.stl.parse import parse

    stop = "dist(x, y, z, 6, 0, 2) <= 0.5"
    balls = " and ".join(f"always[0:{w + 5}](dist(x, y, z, 3, {y}, 2) >= 1.0)" for y in (1.5, -1.5))
    return parse(f"eventually[0:{w}]({stop}) and always[{w}:{w + 5}]({stop}) and {balls}")


def test_a_thinner_tube_through_a_gap_before_refusing(monkeypatch):
    import payloadstl.barriers.synthesis as synthesis

    opts = SynthesisOptions(accel_limit=2.0)
    compiled = compile_spec(_gap_spec(5.0), np.array([0.0, 0.0, 2.0]), 10.0, opts)
    (tube,) = compiled.tubes()
    assert tube.radius_cruise == pytest.approx(0.3)
    assert tube.path.length == pytest.approx(6.0, abs=1e-6)  # straight through the 1 m gap
    # the default tube (1.6 m wide with its clearance) goes around both balls: 8.2 m, too long
    monkeypatch.setattr(synthesis, "THIN_TUBES", ())
    with pytest.raises(DeadlineError, match=r"8\.2 m long"):
        compile_spec(_gap_spec(5.0), np.array([0.0, 0.0, 2.0]), 10.0, opts)
    # with room in the window the default tube is kept
    monkeypatch.undo()
    (wide,) = compile_spec(_gap_spec(8.0), np.array([0.0, 0.0, 2.0]), 13.0, opts).tubes()
    assert wide.radius_cruise == pytest.approx(0.5)


@settings(max_examples=25, deadline=None)
@given(
    g0=st.floats(0.3, 2.0),
    end=st.floats(0.1, 1.0),
    length=st.floats(0.5, 12.0),
    duration=st.floats(1.0, 10.0),
    delta=st.floats(0.0, 0.3),
    k=st.floats(0.8, 4.0),
)
def test_any_radius_law_meets_the_row_it_was_built_for(g0, end, length, duration, delta, k):
    """Property: for random tubes (start and end radii, path length, time law) and random rows
    (gains, margin), the radius law, when one exists, meets the row everywhere, checked by
    finite differences of the term's own value at its centre; when none exists, the end radius
    really is too small for the margin."""
    from payloadstl.barriers.shrink import LAW_MARGIN, RowGains, shrink_law

    # a start radius below what eps and the margin need starts with the row broken at rest
    # (the law repairs it in its first step): not a shrink; the synthesis' starts are above it
    assume(0.5 * k * k * (g0 - 0.5 * end) - delta >= LAW_MARGIN)
    path = GeometricPath.straight((0.0, 0.0, 2.0), (length, 0.0, 2.0))
    timing = rest_to_rest(length, 0.0, 3.0, 3.0, 12.0, duration=duration)
    tube = TubeTerm(path, timing, g0, end, (length, 0.0, 2.0), 0.5 * (g0 + end), 0.25, 0.5 * end, "p")
    gains = RowGains(k, k, "linear", delta)
    law = shrink_law(tube, gains)
    if law is None:  # the static row at the end radius: k^2 / 2 (r* - eps) - delta below the margin
        assert 0.5 * k * k * (end - tube.eps) - delta < LAW_MARGIN + 1e-9
        return
    shaped = replace(tube, radius_law=law)
    assert _row_on_centre(shaped, k, k, delta) > -1e-3  # FD error; the law keeps 0.02 at its knots
