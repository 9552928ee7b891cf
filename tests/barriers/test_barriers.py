"""Barrier terms, composition and synthesis: derivatives against finite differences."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadstl.barriers import (
    BallTerm,
    CompositeBarrier,
    Constant,
    Exponential,
    HalfSpaceTerm,
    Linear,
    SmoothStep,
    SynthesisOptions,
    compile_spec,
)
from payloadstl.barriers.compose import fade_weight
from payloadstl.barriers.synthesis import DeadlineError, FragmentError
from payloadstl.barriers.terms import OutsideBallTerm
from payloadstl.control.hocbf_qp import HOCBFOptions, hocbf_row
from payloadstl.plan.fragment import Ball, HalfSpace
from payloadstl.stl import parse

H = 1e-5


def fd_time(fn, t):
    """First and second central differences of a scalar function of t."""
    f0, fp, fm = fn(t), fn(t + H), fn(t - H)
    hh = 1e-4
    return (fp - fm) / (2 * H), (fn(t + hh) - 2 * f0 + fn(t - hh)) / hh**2


@pytest.mark.parametrize(
    "gamma",
    [
        Constant(2.0),
        Linear(50.1, -50 / 14),
        Exponential(347.93, 0.418, 2.0),
        SmoothStep(16.0, 0.5, 1.0, 16.0),
    ],
    ids=["constant", "linear", "exponential", "smoothstep"],
)
@pytest.mark.parametrize("t", [0.3, 3.0, 7.7, 12.5, 15.2])
def test_temporal_derivatives(gamma, t):
    d1, d2 = fd_time(lambda s: gamma.eval(s)[0], t)
    _, g1, g2 = gamma.eval(t)
    assert g1 == pytest.approx(d1, abs=1e-5, rel=1e-6)
    assert g2 == pytest.approx(d2, abs=2e-3, rel=1e-3)


def test_smoothstep_is_flat_at_both_ends():
    g = SmoothStep(10.0, 1.0, 2.0, 6.0)
    assert g.eval(2.0) == (10.0, 0.0, 0.0) and g.eval(6.0)[0] == pytest.approx(1.0)
    assert g.eval(6.0)[1:] == (0.0, 0.0) and g.eval(100.0) == (1.0, 0.0, 0.0)


@pytest.mark.parametrize("t", [2.2, 2.5, 2.9, 5.1, 5.5, 5.9])
def test_fade_weight_derivatives(t):
    term = BallTerm((0, 0, 0), Constant(1.0), t_on=2.0, t_off=5.0, fade_in=1.0, fade_out=1.0)
    d1, d2 = fd_time(lambda s: fade_weight(term, s)[0], t)
    _, w1, w2 = fade_weight(term, t)
    assert w1 == pytest.approx(d1, abs=1e-6)
    assert w2 == pytest.approx(d2, abs=2e-3)


def grad_hess_fd(fn, r):
    r = np.asarray(r, dtype=float)
    g = np.zeros(3)
    hmat = np.zeros((3, 3))
    h = 1e-5
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        g[i] = (fn(r + e) - fn(r - e)) / (2 * h)
        for j in range(3):
            f = np.zeros(3)
            f[j] = 1e-4
            hmat[i, j] = (fn(r + e + f) - fn(r + e - f) - fn(r - e + f) + fn(r - e - f)) / (4 * h * 1e-4)
    return g, hmat


def unpack(h):
    xx, yy, zz, xy, xz, yz = h
    return np.array([[xx, xy, xz], [xy, yy, yz], [xz, yz, zz]])


TERMS = [
    BallTerm((1.0, 2.0, 3.0), SmoothStep(8.0, 0.5, 0.0, 10.0)),
    BallTerm((1.0, 2.0, 3.0), Linear(5.0, -0.2), eps=0.3),
    OutsideBallTerm((0.0, -1.0, 0.5), 0.8),
    HalfSpaceTerm((0.6, 0.0, 0.8), Exponential(2.0, 0.3, 4.0)),
]


@pytest.mark.parametrize("term", TERMS, ids=["ball", "ball-eps", "outside", "half"])
def test_term_derivatives(term):
    rng = np.random.default_rng(1)
    for _ in range(5):
        r = rng.normal(size=3) * 2
        t = float(rng.uniform(0.5, 9.5))
        _, g, h, bt, btt, _ = term.eval(tuple(r), t)
        g_fd, h_fd = grad_hess_fd(lambda x, t=t: term.eval(tuple(x), t)[0], r)
        assert np.allclose(g, g_fd, atol=1e-6)
        assert np.allclose(unpack(h), h_fd, atol=1e-4)
        d1, d2 = fd_time(lambda s, r=r: term.eval(tuple(r), s)[0], t)
        assert bt == pytest.approx(d1, abs=1e-6) and btt == pytest.approx(d2, abs=2e-3)


def composite(eta: float = 1.0) -> CompositeBarrier:
    return CompositeBarrier(
        [
            BallTerm((10, 10, 5), SmoothStep(16.0, 0.5, 0.0, 16.0), t_off=30.0, fade_out=1.0, eps=0.25),
            BallTerm((25, 10, 5), SmoothStep(16.5, 0.5, 31.0, 46.0), t_on=30.0, fade_in=1.0, eps=0.25),
            HalfSpaceTerm((1.0, 0.0, 0.0), Constant(50.0)),
            HalfSpaceTerm((0.0, 0.0, -1.0), Constant(3.0)),
        ],
        eta=eta,
    )


@pytest.mark.parametrize("eta", [1.0, 0.5, 6.0])
@pytest.mark.parametrize("t", [5.0, 29.7, 30.3, 30.6, 31.2, 40.0])
def test_composite_derivatives_including_mixed_terms(t, eta):
    bar = composite(eta)
    rng = np.random.default_rng(2)
    for _ in range(4):
        r = np.array([10.0, 10.0, 5.0]) + rng.normal(size=3) * 3
        v = bar.eval(r, t)
        g_fd, h_fd = grad_hess_fd(lambda x: bar.eval(x, t).b, r)
        assert np.allclose(v.grad, g_fd, atol=1e-6)
        assert np.allclose(unpack(v.hess), h_fd, atol=1e-4)
        d1, d2 = fd_time(lambda s, r=r: bar.eval(r, s).b, t)
        assert v.b_t == pytest.approx(d1, abs=1e-5) and v.b_tt == pytest.approx(d2, abs=5e-3)
        # mixed derivative d/dt grad b
        gt_fd = (np.array(bar.eval(r, t + H).grad) - np.array(bar.eval(r, t - H).grad)) / (2 * H)
        assert np.allclose(v.grad_t, gt_fd, atol=1e-5)
    # during the hand-over the mixed term is really there (with eta = 1 both terms count)
    if 30.0 < t < 31.0 and eta == 1.0:
        assert np.linalg.norm(v.grad_t) > 1e-3


def test_sharpness_bounds_the_smooth_min_gap():
    r = (10.0, 10.0, 5.0)
    for eta in (1.0, 4.0, 20.0):
        bar = composite(eta)
        vals = [term.eval(r, 5.0)[0] for term in bar.terms if fade_weight(term, 5.0)[0] >= 1.0]
        b = bar.eval(r, 5.0).b
        assert min(vals) - np.log(len(vals)) / eta <= b <= min(vals)
    assert composite(20.0).eval(r, 5.0).b > composite(1.0).eval(r, 5.0).b


def test_smooth_min_is_below_every_term_and_never_jumps_down():
    bar = composite()
    r = (12.0, 10.0, 5.0)
    ts = np.arange(28.0, 33.0, 0.01)
    bs = np.array([bar.eval(r, t).b for t in ts])
    for t, b in zip(ts, bs, strict=True):
        active = [term.eval(r, t)[0] for term in bar.terms if fade_weight(term, t)[0] >= 1.0]
        if active:
            assert b <= min(active) + 1e-12
    assert np.min(np.diff(bs)) > -0.05  # fading in lowers b gradually; fading out may raise it fast


def test_hocbf_row_matches_finite_difference_bddot_along_a_trajectory():
    """b'' = r'^T H r' + grad b . r'' + 2 r' . grad b_t + b_tt along a smooth path."""
    bar = composite()
    opts = HOCBFOptions(mixed_terms=True)

    def path(t):
        s = t - 29.0
        return np.array([10 + 0.8 * s + 0.3 * s * s, 10 - 0.2 * s**3, 5 + np.sin(s)])

    def vel(t):
        s = t - 29.0
        return np.array([0.8 + 0.6 * s, -0.6 * s * s, np.cos(s)])

    def acc(t):
        s = t - 29.0
        return np.array([0.6, -1.2 * s, -np.sin(s)])

    for t in (29.5, 30.2, 30.5, 30.8, 31.5):
        b_of_t = lambda s: bar.eval(path(s), s).b  # noqa: E731
        hh = 1e-4
        bddot_fd = (b_of_t(t + hh) - 2 * b_of_t(t) + b_of_t(t - hh)) / hh**2
        bv = bar.eval(path(t), t)
        grad, rhs, _ = hocbf_row(bv, tuple(vel(t)), HOCBFOptions(margin=0.0, k1=0.0, k2=0.0))
        # with k = 0 and margin 0, rhs = -(b'' - grad b . v): so b'' = grad . a - rhs
        bddot = float(np.dot(grad, acc(t))) - rhs
        assert bddot == pytest.approx(bddot_fd, abs=2e-3, rel=1e-4)
        # dropping the mixed term (the paper's H) gives a different, wrong value in the hand-over
        _, rhs_paper, _ = hocbf_row(
            bv, tuple(vel(t)), HOCBFOptions(margin=0.0, k1=0.0, k2=0.0, mixed_terms=False)
        )
        if 30.0 < t < 31.0:
            assert abs((float(np.dot(grad, acc(t))) - rhs_paper) - bddot_fd) > 1e-3
    assert opts.mixed_terms


# ----------------------------------------------------------------------- synthesis

DELIVERY = parse(
    "(eventually[0:18](dist(x, y, z, 10, 10, 5) <= 1.0) and always[17:30](dist(x, y, z, 10, 10, 5) <= 1.0))"
    " and (eventually[30:48](dist(x, y, z, 25, 10, 5) <= 1.0)"
    " and always[47:60](dist(x, y, z, 25, 10, 5) <= 1.0))"
    " and always[0:90](norminf(x, y, z) <= 50)"
)


def test_delivery_synthesis_plan():
    compiled = compile_spec(DELIVERY, np.zeros(3), 90.0, SynthesisOptions(accel_limit=4.0))
    balls = [p for p in compiled.plans if isinstance(p.literal, Ball)]
    halves = [p for p in compiled.plans if isinstance(p.literal, HalfSpace)]
    assert len(balls) == 2 and len(halves) == 6
    first, second = balls
    assert (first.t_on, first.t_star, first.t_end, first.target) == (0.0, 16.0, 30.0, 0.5)
    assert first.gamma0 == pytest.approx(15.0 + 1.0)
    assert (second.t_on, second.t_shrink, second.t_star, second.t_end) == (30.0, 31.0, 46.0, 60.0)
    assert second.gamma0 == pytest.approx(15.0 + 0.5 + 1.0)  # from the first mailbox, plus its r*
    # b >= 0 at the planned times implies the predicates
    bar = compiled.barrier
    assert bar.eval((10.2, 10.0, 5.0), 20.0).b > 0
    assert bar.eval((10.0, 11.2, 5.0), 20.0).b < 0
    assert bar.eval((0.0, 0.0, 0.0), 0.0).b > 0.9  # starts safe with the margin


def test_deadline_that_acceleration_cannot_meet_is_reported():
    # neither the funnel nor a timed tube: the message says what the leg needs and what it has
    with pytest.raises(DeadlineError, match=r"needs [\d.]+ s, the window gives [\d.]+ s"):
        compile_spec(DELIVERY, np.zeros(3), 90.0, SynthesisOptions(accel_limit=0.1))
    with pytest.raises(DeadlineError, match=r"needs .* m/s\^2"):  # the funnel's reason without tubes
        compile_spec(DELIVERY, np.zeros(3), 90.0, SynthesisOptions(accel_limit=0.2, tubes=False))


def test_a_deadline_the_funnel_cannot_meet_becomes_a_timed_tube():
    compiled = compile_spec(DELIVERY, np.zeros(3), 90.0, SynthesisOptions(accel_limit=0.5))
    tubes = compiled.tubes()
    assert tubes, "the funnel needs more than 80 % of 0.5 m/s^2: a tube instead"
    for tube in tubes:
        _, amax = tube.timing.peak()
        assert amax <= 0.8 * 0.5 + 1e-9
        assert tube.reference(tube.timing.t1)[0] == pytest.approx(tube.center)


def test_hold_from_start_must_hold_at_start():
    with pytest.raises(DeadlineError, match="violates it"):
        compile_spec(parse("always[0:5](dist(x, y, z, 5, 0, 0) <= 1)"), np.zeros(3), 10.0)


@pytest.mark.parametrize(
    "text,fragment",
    [
        ("eventually[0:5](x <= 1) or always[0:5](y <= 1)", "outside the barrier fragment"),
        ("always[0:5](eventually[0:1](x <= 1))", "inside 'always"),
        ("always[0:5](vx <= 1)", "signal 'vx'"),
        ("always[0:5](x * y <= 1)", "not in the barrier fragment"),
        ("always[0:5](not (x <= 1 and y <= 1))", "bounded axis-aligned box"),
        ("x <= 1", "outside the barrier fragment"),
    ],
)
def test_fragment_errors_name_the_subformula(text, fragment):
    with pytest.raises(FragmentError, match=fragment):
        compile_spec(parse(text), np.zeros(3), 10.0)


def test_until_and_half_space_reach():
    spec = parse("(z >= -1) until[0:10] (z >= 3)")
    compiled = compile_spec(spec, np.zeros(3), 20.0)
    reach = next(p for p in compiled.plans if "3" in p.literal.text)
    hold = next(p for p in compiled.plans if "-1" in p.literal.text)
    assert reach.t_star == pytest.approx(9.0)
    assert hold.t_end == pytest.approx(reach.t_star)
    bar = compiled.barrier
    assert bar.eval((0.0, 0.0, 3.3), 9.5).b > 0 > bar.eval((0.0, 0.0, 2.5), 9.5).b
    assert math.isfinite(bar.eval((0.0, 0.0, 0.0), 0.0).b)


def test_mission_shorter_than_the_spec_still_compiles():
    """Flying only the first 30 s of the delivery: later windows are kept, not clipped."""
    compiled = compile_spec(DELIVERY, np.zeros(3), 30.0)
    second = [p for p in compiled.plans if isinstance(p.literal, Ball)][1]
    assert (second.t_on, second.t_star) == (30.0, 46.0)
