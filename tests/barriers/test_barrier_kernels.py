"""The compiled composite barrier equals the term-by-term reference, for every kind of term."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from payloadstl.barriers import BallTerm, CompositeBarrier, Constant, SmoothStep
from payloadstl.barriers.shrink import RowGains, shrink_law
from payloadstl.barriers.temporal import Exponential, Linear
from payloadstl.barriers.terms import HalfSpaceTerm, OutsideBallTerm, TubeTerm
from payloadstl.jit import AVAILABLE
from payloadstl.plan.path import GeometricPath
from payloadstl.plan.timing import rest_to_rest

pytestmark = pytest.mark.skipif(not AVAILABLE, reason="numba not installed: the reference runs")
pytest.importorskip("ruckig")


def _tube(rng: np.random.Generator, k: int) -> TubeTerm:
    pts = np.cumsum(rng.normal(size=(5, 3)), axis=0) + np.array([0.0, 0.0, 3.0])
    d0, d1 = pts[1] - pts[0], pts[-1] - pts[-2]
    path = GeometricPath.through(pts, d0 / np.linalg.norm(d0), d1 / np.linalg.norm(d1))
    t0 = float(rng.uniform(0, 5))
    timing = rest_to_rest(path.length, t0, 1.5, 1.0, 4.0, duration=float(rng.uniform(6, 12)))
    end = tuple(path.eval(path.length)[0])
    se = math.nan if k % 2 else float(rng.uniform(0.3, 0.5))
    return TubeTerm(path, timing, 1.2, 0.3, end, 0.6, 0.25, 0.15, "tube", t_on=t0 - 1.0, t_off=t0 + 15.0,
                    fade_in=1.0, fade_out=1.0, shrink_end=se)  # fmt: skip


def _terms(rng: np.random.Generator) -> list:
    c = lambda: tuple(float(v) for v in rng.uniform(-4, 4, 3))  # noqa: E731
    gammas = [Constant(1.5), Linear(6.0, -0.2), Exponential(5.0, 0.3, 0.5), SmoothStep(6.0, 0.5, 2.0, 12.0)]
    out = []
    for k, g in enumerate(gammas):
        out.append(BallTerm(c(), g, eps=0.2 * (k % 2), label=f"ball{k}", t_on=float(k), t_off=10.0 + k,
                            fade_in=1.0 * (k % 3 > 0), fade_out=1.0))  # fmt: skip
    out.append(OutsideBallTerm(c(), 1.0, "obstacle"))
    out.append(HalfSpaceTerm((0.0, 0.0, -1.0), Constant(-0.2), "floor"))
    out.append(HalfSpaceTerm((0.6, 0.8, 0.0), Linear(8.0, -0.1), "wall", t_on=2.0, fade_in=0.5))
    out.append(_tube(rng, 0))
    out.append(_tube(rng, 1))
    fast = _tube(rng, 0)  # its radius as a law of time (barriers.shrink): the kernel reads the law
    law = shrink_law(fast, RowGains(2.0, 2.0, "linear", 0.1))
    assert law is not None
    out.append(replace(fast, radius_law=law))
    return out


def _same(a, b) -> None:
    assert a.active == b.active and a.dominant == b.dominant
    for name in ("b", "b_t", "b_tt"):
        x, y = getattr(a, name), getattr(b, name)
        assert x == pytest.approx(y, rel=1e-12, abs=1e-12), name
    for name in ("grad", "hess", "grad_t"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12, atol=1e-12, err_msg=name)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("eta", [1.0, 8.0])
def test_compiled_equals_reference(seed, eta):
    rng = np.random.default_rng(seed)
    bar = CompositeBarrier(_terms(rng), eta)
    assert bar.compiled
    for t in [-1.0, 0.0, 0.5, 1.3, 2.2, 4.9, 7.0, 10.5, 11.2, 13.7, 16.0, 30.0, 1e6]:
        for _ in range(6):
            r = rng.uniform(-5, 5, 3) + np.array([0.0, 0.0, 3.0])
            _same(bar.eval(r, t), bar.eval_reference(r, t))


def test_inactive_and_single_terms():
    late = CompositeBarrier([BallTerm((0.0, 0.0, 1.0), Constant(1.0), t_on=5.0)])
    assert late.compiled
    _same(late.eval((0.0, 0.0, 0.0), 1.0), late.eval_reference((0.0, 0.0, 0.0), 1.0))
    assert not late.eval((0.0, 0.0, 0.0), 1.0).active
    on = CompositeBarrier([BallTerm((0.0, 0.0, 1.0), Constant(1.0))])
    _same(on.eval((0.0, 0.0, 1.0), 2.0), on.eval_reference((0.0, 0.0, 1.0), 2.0))  # at the centre, eps 0


def test_unknown_term_kinds_stay_on_the_reference():
    class Custom(BallTerm):
        pass

    bar = CompositeBarrier([Custom((0.0, 0.0, 1.0), Constant(1.0))])
    assert not bar.compiled
    assert bar.eval((0.0, 0.0, 0.0), 0.0) == bar.eval_reference((0.0, 0.0, 0.0), 0.0)
    assert not CompositeBarrier([BallTerm((0, 0, 1), Constant(1.0))], compiled=False).compiled
