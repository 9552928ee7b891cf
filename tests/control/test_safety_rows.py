"""Safety rows: exact barriers of their own, met exactly whenever the hard limits allow."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from payloadstl.barriers.compose import INACTIVE
from payloadstl.control.allocation import AttitudeGains, SixDofAllocation
from payloadstl.control.force_qp import ForceLimits, ForceQP, SafetyRow
from payloadstl.control.hocbf_qp import HOCBFOptions
from payloadstl.jit import AVAILABLE as JIT_AVAILABLE
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.params import SystemParams
from payloadstl.plan.fragment import safety_conjuncts
from payloadstl.stl import parse

pytest.importorskip("daqp")

PARAMS = SystemParams.paper()
MODEL = PayloadModel(PARAMS)
SHARE = PARAMS.total_mass * PARAMS.gravity / PARAMS.n_uavs
LIMITS = ForceLimits(0.25 * SHARE, tuple(0.9 * u.max_thrust for u in PARAMS.uavs))
COMPILED = [False, True] if JIT_AVAILABLE else [False]


@pytest.mark.parametrize("inside", [False, True])
def test_a_ball_row_is_the_exact_second_order_barrier(inside):
    """The tangent-plane row with the curvature folded in equals h'' + (k1 + k2) h' + k1 k2 h of
    the ball's distance, for any acceleration: checked by finite differences along r(t)."""
    k1, k2 = 2.0, 3.0
    qp = ForceQP(MODEL, HOCBFOptions(k1=k1, k2=k2), LIMITS, (), dt=0.02)
    rng = np.random.default_rng(7 + inside)
    c, radius = np.array([1.0, -2.0, 3.0]), 2.5
    row = SafetyRow((0.0, 0.0, 1.0), 0.0, "ball", center=tuple(c), radius=radius, inside=inside)
    qp.safety = (row,)
    qp._dynamic = (0,)
    normals, offsets = np.zeros((1, 3)), np.zeros(1)

    def h(r):
        d = float(np.linalg.norm(r - c))
        return radius - d if inside else d - radius

    for _ in range(20):
        r = c + rng.normal(size=3) * 2.0
        v, a = rng.normal(size=3), rng.normal(size=3)
        qp.update_rows(0.0, r, v, normals, offsets)
        n, off = normals[0], offsets[0]
        # the row as the kernel writes it: -n . a >= (k1 + k2) n . v - k1 k2 (off - n . r)
        row_value = -n @ a - (k1 + k2) * (n @ v) + k1 * k2 * (off - n @ r)
        e = 1e-4
        traj = [h(r + v * s + 0.5 * a * s * s) for s in (-e, 0.0, e)]
        hd = (traj[2] - traj[0]) / (2 * e)
        hdd = (traj[2] - 2 * traj[1] + traj[0]) / (e * e)
        exact = hdd + (k1 + k2) * hd + k1 * k2 * traj[1]
        assert row_value == pytest.approx(exact, abs=2e-5 * max(1.0, abs(exact)))


def test_a_row_whose_window_ended_is_inactive():
    wall = SafetyRow((1.0, 0.0, 0.0), 2.0, "wall", until=5.0)
    qp = ForceQP(MODEL, HOCBFOptions(), LIMITS, (wall,), dt=0.02)
    pos, vel = np.array([1.0, 0.0, 3.0]), np.zeros(3)
    qp.update_rows(4.0, pos, vel)
    assert qp._offsets[0] == 2.0
    qp.update_rows(5.5, pos, vel)
    assert qp._offsets[0] - pos[0] > 1e5  # h huge: the row cannot bind


def _toward_the_wall(compiled, speed):
    """A payload 0.8 m from the wall x <= 2 at ``speed`` toward it, already braking, with a
    nominal that pushes on into the wall: the row needs -a_x >= 4 speed - 3.2."""
    wall = SafetyRow((1.0, 0.0, 0.0), 2.0, "wall")
    qp = ForceQP(MODEL, HOCBFOptions(), LIMITS, (wall,), dt=0.02, accel_box=0.3, compiled=compiled)
    alloc = SixDofAllocation(MODEL, AttitudeGains())
    s = PayloadState.hover(PARAMS, (1.2, 0.0, 3.0))
    s = dataclasses.replace(s, velocity=np.array([speed, 0.0, 0.0]))
    v_nom = (1.5, 0.0, 0.0)
    prev = alloc.forces(s, (-1.0, 0.0, 0.0))
    return qp, s, v_nom, prev, alloc.forces(s, v_nom)


@pytest.mark.parametrize("compiled", COMPILED)
def test_a_feasible_safety_row_is_met_with_zero_slack(compiled):
    qp, s, v_nom, prev, f_ref = _toward_the_wall(compiled, 1.0)
    weighted = qp.solve_weighted(s, INACTIVE, v_nom, (0, 0, 0), prev, f_ref)
    assert weighted.safety_slack > 0.05  # the weights alone trade the wall for the trust region
    res = qp.solve(s, INACTIVE, v_nom, (0, 0, 0), prev, f_ref)
    assert res.safety_slack == 0.0 and res.status >= 0
    assert -res.accel[0] >= 4.0 * 1.0 - 3.2 - 1e-6  # the row, met by the forces' acceleration
    assert (qp.hard_solves, qp.hard_failed) == (1, 0)
    qp.lexicographic = False  # the weights-only ranking, for comparison
    again = qp.solve(s, INACTIVE, v_nom, (0, 0, 0), prev, f_ref)
    assert again.safety_slack == pytest.approx(weighted.safety_slack)


@pytest.mark.parametrize("compiled", COMPILED)
def test_an_infeasible_safety_row_keeps_the_weighted_solve_and_says_so(compiled):
    qp, s, v_nom, prev, f_ref = _toward_the_wall(compiled, 1.2)  # needs 1.6 m/s^2, the rate allows 1.39
    res = qp.solve(s, INACTIVE, v_nom, (0, 0, 0), prev, f_ref)
    assert res.safety_slack > 0.0 and (qp.hard_solves, qp.hard_failed) == (1, 1)
    assert res.accel[0] < -1.3  # braking as hard as the rate bound allows


@pytest.mark.parametrize("compiled", COMPILED)
def test_a_non_finite_row_is_a_failed_step_not_met(compiled):
    qp, s, _, prev, _ = _toward_the_wall(compiled, 0.0)
    hover = prev.copy()
    qp._offsets[0] = math.nan
    res = qp.solve(s, INACTIVE, (0.0, 0.0, 0.0), (0, 0, 0), hover, hover)
    assert res.status < 0 and math.isnan(res.slack) and math.isnan(res.safety_slack)
    assert np.all(np.isfinite(res.forces))  # the fallback: the allocation clipped to the bounds


def test_safety_conjuncts_are_the_always_from_zero_the_start_is_inside():
    spec = parse(
        "always[0:20](dist(x, y, z, 5, 0, 3) >= 1) and always[0:20](z >= 0.5 and z <= 6)"
        " and eventually[0:10](dist(x, y, z, 9, 0, 3) <= 1) and always[10:20](dist(x, y, z, 9, 0, 3) <= 1)"
        " and always[0:20](x <= -1)"  # the start breaks it: not a safety conjunct (it asks a reach)
    )
    got = [str(f) for f in safety_conjuncts(spec, np.array([0.0, 0.0, 3.0]))]
    assert got == ["always[0:20] dist(x, y, z, 5, 0, 3) >= 1", "always[0:20] (z >= 0.5 and z <= 6)"]
