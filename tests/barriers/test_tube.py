"""Tubes: the timed path's and the tube term's derivatives against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadstl.barriers import CompositeBarrier, Constant
from payloadstl.barriers.path import GeometricPath, Sphere, around_sphere, plan_leg
from payloadstl.barriers.terms import BallTerm, OutsideBallTerm, TubeTerm
from payloadstl.barriers.timing import minimum_time, rest_to_rest

pytest.importorskip("ruckig")

H = 1e-5


def _curve() -> GeometricPath:
    pts = np.array([[0.0, 0.0, 2.0], [3.0, 1.0, 2.5], [5.0, 4.0, 3.0], [8.0, 4.0, 2.0]])
    d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
    return GeometricPath.through(pts, d0 / np.linalg.norm(d0), d1 / np.linalg.norm(d1))


def _tube(eps: float = 0.2) -> TubeTerm:
    path = _curve()
    timing = rest_to_rest(path.length, 2.0, 2.0, 1.5, 3.0, duration=8.0)
    return TubeTerm(path, timing, 1.2, 0.4, tuple(path.eval(path.length)[0]), 0.7, 0.3, eps, "tube", t_on=1.0)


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


@pytest.mark.parametrize("t", [0.5, 2.3, 4.0, 6.1, 9.7, 12.0])
def test_tube_term_derivatives(t):
    term = _tube()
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
