"""The HOCBF row robustified by the observer's error bound keeps b >= 0 under a drifting disturbance."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadstl.barriers import BallTerm, CompositeBarrier, Constant
from payloadstl.control.acceleration import AccelerationController
from payloadstl.control.hocbf_qp import HOCBFQP, HOCBFOptions, hocbf_row
from payloadstl.control.mission import CommandLimits
from payloadstl.control.nominal import NominalOptions
from payloadstl.model.payload import PayloadState
from payloadstl.params import SystemParams


class _Direct:
    """Allocation stub: one 'UAV' whose force is the asked acceleration (records it)."""

    def __init__(self) -> None:
        self.sent = (0.0, 0.0, 0.0)

    def forces(self, state, v):
        self.sent = v
        return np.array([v], dtype=float)


def _fly(robust: float, rate: float = 1.0, tau: float = 1.0, seconds: float = 14.0) -> float:
    """Double integrator r'' = sent + d(t), d_x = rate t (m/s^2): the lowest b over the flight."""
    bar = CompositeBarrier([BallTerm((0.0, 0.0, 0.0), Constant(1.0))])
    qp = HOCBFQP(HOCBFOptions(margin=0.2, robust=robust), accel_limit=40.0)
    alloc = _Direct()
    ctl = AccelerationController(
        bar, qp, alloc, NominalOptions(kind="zero"), 1, limits=CommandLimits(observer_time=tau)
    )
    state = PayloadState.hover(SystemParams.paper(), (0.0, 0.0, 0.0))
    r, v = np.zeros(3), np.zeros(3)
    dt, low = 0.02, math.inf
    for k in range(int(seconds / dt)):
        t = k * dt
        ctl.step(t, state.replace_trusted(position=r.copy(), velocity=v.copy()))
        a = np.array(alloc.sent) + np.array([rate * (t + 0.5 * dt), 0.0, 0.0])  # d at the step's middle
        r, v = r + v * dt + 0.5 * a * dt * dt, v + a * dt
        low = min(low, bar.eval(tuple(r), t + dt).b)
    return low


def test_the_row_is_tightened_by_the_bound_times_the_gradient_norm():
    bar = CompositeBarrier([BallTerm((1.0, 2.0, 0.0), Constant(2.0))])
    bv = bar.eval((0.3, 0.1, 0.4), 0.0)
    _, plain, _ = hocbf_row(bv, (0.2, -0.1, 0.0), HOCBFOptions())
    _, tight, _ = hocbf_row(bv, (0.2, -0.1, 0.0), HOCBFOptions(robust=0.7))
    assert tight - plain == pytest.approx(0.7 * math.sqrt(sum(g * g for g in bv.grad)))


def test_the_observer_bound_keeps_the_payload_inside_where_the_plain_row_does_not():
    """Ramp disturbance of rate L = 1 m/s^3, observer tau = 1 s: the error tends to tau L = 1 m/s^2.

    Plain row: b settles near (delta - tau L) / (k1 k2) = -0.2; robustified by tau L: >= 0.
    """
    assert _fly(robust=0.0) < -0.1
    assert _fly(robust=1.0) >= -1e-3


def test_a_reset_controller_starts_level_again():
    from payloadstl.control.allocation import make_allocation
    from payloadstl.model.payload import PayloadModel

    params = SystemParams.paper()
    alloc = make_allocation(PayloadModel(params), "6dof", lean_time=1.0)
    bar = CompositeBarrier([BallTerm((0.0, 0.0, 0.0), Constant(1.0))])
    ctl = AccelerationController(bar, HOCBFQP(HOCBFOptions(), 4.0), alloc, NominalOptions(), 4)
    state = PayloadState.hover(params, (0.0, 0.0, 0.0))
    uneven = np.array([[0.0, 0.0, 14.0], [0.0, 0.0, 14.0], [0.0, 0.0, 4.0], [0.0, 0.0, 4.0]])
    alloc.adapt(state, uneven, 0.5)  # a thrust differential: the reference leans
    assert alloc.lean != (0.0, 0.0) and not np.allclose(alloc.r_ref, alloc.level)
    ctl.reset()
    assert alloc.lean == (0.0, 0.0) and np.array_equal(alloc.r_ref, alloc.level)
