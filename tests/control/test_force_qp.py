"""The force QP: exact where nothing binds, every limit kept where the mission asks too much."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from payloadstl.barriers import BallTerm, CompositeBarrier, Constant
from payloadstl.barriers.compose import INACTIVE
from payloadstl.control.allocation import AttitudeGains, SixDofAllocation
from payloadstl.control.force_qp import ForceLimits, ForceQP, SafetyRow, capability
from payloadstl.control.hocbf_qp import HOCBFOptions
from payloadstl.jit import AVAILABLE as JIT_AVAILABLE
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.model.rigid_body import euler_zyx_to_matrix
from payloadstl.params import SystemParams

pytest.importorskip("daqp")

PARAMS = SystemParams.paper()
MODEL = PayloadModel(PARAMS)
SHARE = PARAMS.total_mass * PARAMS.gravity / PARAMS.n_uavs
LIMITS = ForceLimits(0.25 * SHARE, tuple(0.9 * u.max_thrust for u in PARAMS.uavs), turn_thrust=SHARE)


def _turn_step(lim, fz_prev, dt=0.02):
    """The largest horizontal change per step (N): max_turn dt F min(1, F / turn_thrust)."""
    f = np.maximum(fz_prev, lim.min_lift)
    return lim.max_turn * dt * f * (np.minimum(1.0, f / lim.turn_thrust) if lim.turn_thrust > 0 else 1.0)


def _qp(safety=()):
    return ForceQP(MODEL, HOCBFOptions(), LIMITS, safety, dt=0.02, accel_box=4.0)


def _state(rng, tilt=0.15, yaw=1.0):
    s = PayloadState.hover(PARAMS, (0.0, 0.0, 3.0))
    rot = euler_zyx_to_matrix(*rng.uniform(-tilt, tilt, 2), rng.uniform(-yaw, yaw))
    return dataclasses.replace(
        s, rotation=rot, velocity=rng.normal(size=3), angular_velocity=0.2 * rng.normal(size=3)
    )


def _wanting(direction, t=0.0):
    """A barrier whose row asks for a large acceleration along ``direction`` (a far, shrinking ball)."""
    c = tuple(3.0 + 20.0 * np.asarray(direction, dtype=float))
    return CompositeBarrier([BallTerm(c, Constant(0.5))]).eval((0.0, 0.0, 3.0), t)


def test_unconstrained_equals_the_six_dof_allocation():
    alloc = SixDofAllocation(MODEL, AttitudeGains())
    rng = np.random.default_rng(3)
    for _ in range(5):
        # away from every limit: small tilt and yaw errors, a small acceleration
        state = _state(rng, 0.05, 0.05)
        state = dataclasses.replace(state, velocity=np.zeros(3), angular_velocity=np.zeros(3))
        v = tuple(0.3 * rng.normal(size=3))
        f_ref = alloc.forces(state, v)
        res = _qp().solve(state, INACTIVE, v, (0, 0, 0), f_ref, f_ref)
        np.testing.assert_allclose(res.forces, f_ref, atol=1e-6)
        a, _ = MODEL.accelerations(state, res.forces)
        np.testing.assert_allclose(a, v, atol=1e-6)  # the model gives the payload what was asked


def test_every_limit_holds_when_the_row_asks_too_much():
    alloc = SixDofAllocation(MODEL, AttitudeGains())
    rng = np.random.default_rng(7)
    qp = _qp()
    prev = None
    lim = LIMITS
    for k in range(60):
        state = _state(rng)
        bv = _wanting(rng.normal(size=3), t=float(k))
        f_ref = alloc.forces(state, (0.0, 0.0, 0.0))
        f_prev = f_ref if prev is None else prev
        res = qp.solve(state, bv, (0.0, 0.0, 0.0), (0.5, -0.3, 0.2), f_prev, f_ref)
        f = res.forces
        norms = np.linalg.norm(f, axis=1)
        tilt = np.degrees(np.arccos(f[:, 2] / norms))
        assert np.all(norms <= np.array(lim.max_force) + 1e-6)
        assert np.all(f[:, 2] >= lim.min_lift - 1e-6)
        assert np.all(tilt <= math.degrees(lim.max_tilt) + 1e-6)
        if prev is not None:
            # z within the rate, the horizontal within the turn rate (or the static bounds when
            # the previous force lies outside them, which a solve never leaves)
            assert np.all(np.abs(f[:, 2] - f_prev[:, 2]) <= lim.max_rate * 0.02 + 1e-6)
            turn = np.minimum(lim.max_rate * 0.02, _turn_step(lim, f_prev[:, 2]))
            assert np.all(np.abs(f[:, :2] - f_prev[:, :2]) <= turn[:, None] + 1e-6)
        assert res.status >= 1 and res.slack > 0  # the row gives way, the limits do not
        prev = f


@pytest.mark.parametrize("compiled", [False, True] if JIT_AVAILABLE else [False])
def test_a_uav_near_its_minimum_lift_turns_its_force_slower(compiled):
    """Below ``turn_thrust`` the direction turns in proportion to the force (a UAV's torque room
    is a share of its thrust): at 0.3 of the hover share, 0.3 of the turn it has at hover."""
    alloc = SixDofAllocation(MODEL, AttitudeGains())
    rng = np.random.default_rng(5)
    state = _state(rng, 0.02, 0.02)
    f_ref = alloc.forces(state, (0.0, 0.0, 0.0))
    prev = f_ref.copy()
    prev[:, 2] = 0.3 * SHARE  # every UAV light: the allocation's direction far from the previous
    prev[:, :2] = 0.0
    bv = _wanting((1.0, 0.0, 0.0))
    moves = {}
    for turn_thrust in (0.0, SHARE):
        lim = dataclasses.replace(LIMITS, turn_thrust=turn_thrust)
        qp = ForceQP(MODEL, HOCBFOptions(), lim, (), dt=0.02, accel_box=4.0, compiled=compiled)
        f = qp.solve(state, bv, (3.0, 0.0, 0.0), (0.0, 0.0, 0.0), prev, f_ref).forces
        step = np.abs(f[:, :2] - prev[:, :2])
        assert np.all(step <= _turn_step(lim, prev[:, 2])[:, None] + 1e-6)
        moves[turn_thrust] = step.max()
    full = LIMITS.max_turn * 0.02 * 0.3 * SHARE
    assert moves[0.0] == pytest.approx(full, rel=1e-6)  # the old bound binds
    assert moves[SHARE] == pytest.approx(0.3 * full, rel=1e-6)  # the new one, 0.3 of it


def test_forces_are_continuous_in_the_disturbance_estimate():
    alloc = SixDofAllocation(MODEL, AttitudeGains())
    rng = np.random.default_rng(11)
    state = _state(rng)
    bv = _wanting((1.0, 0.2, -0.1))
    f_ref = alloc.forces(state, (0.0, 0.0, 0.0))
    base = _qp().solve(state, bv, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0), f_ref, f_ref).forces
    moved = _qp().solve(state, bv, (0.0, 0.0, 0.0), (1.0 + 1e-15, 0.0, 0.0), f_ref, f_ref).forces
    assert np.max(np.abs(moved - base)) < 1e-6  # before: up to 25 N for a 1e-15 change


def test_the_ground_row_outranks_the_mission_row():
    ground = SafetyRow((0.0, 0.0, -1.0), -0.3, "ground")
    state = PayloadState.hover(PARAMS, (0.0, 0.0, 0.6))
    state = dataclasses.replace(state, velocity=np.array([0.0, 0.0, -1.5]))
    alloc = SixDofAllocation(MODEL, AttitudeGains())
    bv = _wanting((0.0, 0.0, -1.0))  # the mission pulls into the ground
    f_ref = alloc.forces(state, (0.0, 0.0, -2.0))
    hover = np.tile([0.0, 0.0, SHARE], (4, 1))
    res = _qp((ground,)).solve(state, bv, (0.0, 0.0, -2.0), (0, 0, 0), hover, f_ref)
    # h = z - 0.3 = 0.3, h' = -1.5: the row needs h'' >= 4 * 1.5 - 4 * 0.3 = 4.8 m/s^2 up; within
    # one step the rate bound allows 4 x 1.2 N more than hover: up at the bound, not down
    assert res.accel[2] == pytest.approx(4 * LIMITS.max_rate * 0.02 / PARAMS.total_mass, rel=1e-3)
    assert res.slack > 0 and res.safety_slack > 0  # neither row can be met at once; the ground wins
    without = _qp().solve(state, bv, (0.0, 0.0, -2.0), (0, 0, 0), hover, f_ref)
    assert without.accel[2] < 0.0  # without the row the mission pulls it down


def test_level_capability_by_the_torque_balance():
    cap = capability(MODEL, LIMITS, headings=1)  # along +x
    # a level payload accelerating sideways: the horizontal force's torque about the composite
    # CoM, F_h (h_uav - c_z), is held by a thrust differential across the 0.5 m spread
    cz = float(MODEL.c[2])
    h = float(MODEL.s[0, 2]) - cz
    f_zmax = LIMITS.max_force[0] * math.cos(LIMITS.max_tilt)
    diff = min(f_zmax - SHARE, SHARE - LIMITS.min_lift)  # per UAV, up on one side, down on the other
    torque = 4 * diff * 0.25
    estimate = torque / h / PARAMS.total_mass
    assert cap.horizontal == pytest.approx(estimate, rel=1e-6)
    # diagonally only two UAVs hold the torque, at 0.35 m: the smallest over headings is lower
    assert capability(MODEL, LIMITS).horizontal < cap.horizontal < 4.39  # 4.39: the total thrust alone
    assert cap.up > cap.horizontal and cap.down == pytest.approx(0.75 * PARAMS.gravity, rel=1e-6)
    heavy = dataclasses.replace(PARAMS, payload=dataclasses.replace(PARAMS.payload, mass=2.0))
    share = heavy.total_mass * heavy.gravity / 4
    cap_heavy = capability(PayloadModel(heavy), dataclasses.replace(LIMITS, min_lift=0.25 * share))
    assert cap_heavy.horizontal < cap.horizontal


@pytest.mark.skipif(not JIT_AVAILABLE, reason="numba not installed: the reference runs")
@pytest.mark.parametrize("case", ["normal", "saturated", "inactive", "outside"])
def test_compiled_setup_equals_the_reference(case):
    """The compiled set-up writes the reference's matrices and bounds, and takes its decisions."""
    alloc = SixDofAllocation(MODEL, AttitudeGains())
    rows = (SafetyRow((0.0, 0.0, -1.0), -0.3, "ground"), SafetyRow((1.0, 0.0, 0.0), 10.0, "wall"))
    fast = ForceQP(MODEL, HOCBFOptions(), LIMITS, rows, dt=0.02, accel_box=1.5, compiled=True)
    ref = ForceQP(MODEL, HOCBFOptions(), LIMITS, rows, dt=0.02, accel_box=1.5, compiled=False)
    # compiled, in world form (daqp.Model): the kernel writes H too
    world = ForceQP(MODEL, HOCBFOptions(), LIMITS, rows, dt=0.02, accel_box=1.5, compiled=True,
                    least_distance=False)  # fmt: skip
    assert fast.compiled and not ref.compiled and world._ldp is None
    assert fast._ldp is not None  # the least-distance form through daqp's C API
    rng = np.random.default_rng({"normal": 1, "saturated": 2, "inactive": 3, "outside": 4}[case])
    prev = None
    shortcuts = 0
    statuses: list[int] = []
    for k in range(40):
        if case == "normal":  # level flight, a small request, the row satisfied: mostly no solve
            state = dataclasses.replace(_state(rng, 0.02, 0.02), velocity=0.1 * rng.normal(size=3))
            bv = CompositeBarrier([BallTerm((0.1, 0.0, 3.0), Constant(2.0))]).eval((0.0, 0.0, 3.0), 0.0)
            v = tuple(0.2 * rng.normal(size=3))
        else:
            state = _state(rng)
            bv = INACTIVE if case == "inactive" else _wanting(rng.normal(size=3), t=float(k))
            v = tuple(2.0 * rng.normal(size=3))
        d = tuple(0.3 * rng.normal(size=3))
        f_ref = alloc.forces(state, (v[0] - d[0], v[1] - d[1], v[2] - d[2]))
        f_prev = f_ref if prev is None else prev
        if case == "outside":  # a previous force beyond the static limits
            f_prev = f_prev * np.array([3.0, 3.0, 2.5])
        a = fast.solve(state, bv, v, d, f_prev, f_ref)
        b = ref.solve(state, bv, v, d, f_prev, f_ref)
        c = world.solve(state, bv, v, d, f_prev, f_ref)
        assert a.exact == b.exact == c.exact
        shortcuts += a.exact
        for name in ("_f", "_a", "_bl", "_bu"):  # the least-distance form does not form H
            np.testing.assert_allclose(getattr(fast, name), getattr(ref, name), rtol=1e-11, atol=1e-9)
        for name in ("_h", "_f", "_a", "_bl", "_bu"):
            np.testing.assert_allclose(getattr(world, name), getattr(ref, name), rtol=1e-11, atol=1e-9)
        np.testing.assert_allclose(c.forces, b.forces, atol=1e-6)
        # the same QP to rounding; its solution moves by ~1e-8 N with that rounding (weights span 1e5)
        np.testing.assert_allclose(a.forces, b.forces, atol=1e-6)
        np.testing.assert_allclose(a.accel, b.accel, atol=1e-6)
        assert (a.status, a.at_rate, a.at_cone, a.at_thrust) == (b.status, b.at_rate, b.at_cone, b.at_thrust)
        assert a.slack == pytest.approx(b.slack, abs=1e-6, nan_ok=True)
        statuses.append(a.status)
        prev = a.forces
    if case == "normal":
        assert shortcuts > 0  # the allocation itself was returned without a solve
    if case != "outside":  # there the bounds and cones may leave nothing: both clip alike
        assert statuses.count(1) >= 30, str(statuses)  # solved (or exact), not the clipped fallback


@pytest.mark.skipif(not JIT_AVAILABLE, reason="numba not installed: the reference runs")
@pytest.mark.parametrize("params", [PARAMS, SystemParams.regular(3, 0.4), SystemParams.regular(6, 0.45)])
def test_compiled_allocation_equals_the_reference(params):
    model = PayloadModel(params)
    alloc = SixDofAllocation(model, AttitudeGains(tilt_time=0.2), yaw_ref=0.3)
    assert alloc.compiled
    rng = np.random.default_rng(5)
    for k in range(30):
        s = PayloadState.hover(params, (0.0, 0.0, 3.0))
        rot = euler_zyx_to_matrix(*rng.uniform(-0.3, 0.3, 2), rng.uniform(-1.0, 1.0))
        state = dataclasses.replace(s, rotation=rot, angular_velocity=0.5 * rng.normal(size=3))
        if k % 3 == 0:
            alloc.follow(tuple(rng.normal(size=3)), 0.02)  # a tilted reference
        v = tuple(2.0 * rng.normal(size=3))
        fast, ref = alloc.forces(state, v), alloc.forces_reference(state, v)
        np.testing.assert_allclose(fast, ref, rtol=1e-12, atol=1e-12)


def _random_steps(qp_list, params, seed, steps=30):
    """Fly the same random (state, request) sequence through each QP; their results."""
    model = PayloadModel(params)
    alloc = SixDofAllocation(model, AttitudeGains())
    rng = np.random.default_rng(seed)
    prev: list = [None] * len(qp_list)
    out: list[list] = [[] for _ in qp_list]
    for k in range(steps):
        s = PayloadState.hover(params, (0.0, 0.0, 3.0))
        rot = euler_zyx_to_matrix(*rng.uniform(-0.2, 0.2, 2), rng.uniform(-1.0, 1.0))
        state = dataclasses.replace(s, rotation=rot, velocity=rng.normal(size=3),
                                    angular_velocity=0.2 * rng.normal(size=3))  # fmt: skip
        # every third step a far ball pulls hard (saturated), else a small request (unsaturated)
        bv = _wanting(rng.normal(size=3), t=float(k)) if k % 3 == 0 else INACTIVE
        v = tuple((2.0 if k % 3 == 0 else 0.3) * rng.normal(size=3))
        d = tuple(0.2 * rng.normal(size=3))
        f_ref = alloc.forces(state, (v[0] - d[0], v[1] - d[1], v[2] - d[2]))
        for j, qp in enumerate(qp_list):
            res = qp.solve(state, bv, v, d, f_ref if prev[j] is None else prev[j], f_ref)
            out[j].append(res)
            prev[j] = res.forces
    return out


@pytest.mark.skipif(not JIT_AVAILABLE, reason="numba not installed: the reference runs")
@pytest.mark.parametrize("params", [PARAMS, SystemParams.regular(3, 0.4), SystemParams.regular(6, 0.45)])
@pytest.mark.parametrize("rows", [(), (SafetyRow((0.0, 0.0, -1.0), -0.3, "ground"),)])
def test_least_distance_form_equals_the_qp(params, rows):
    """daqp's C API on the least-distance form (constant Hessian in payload axes) gives the
    optimum of the world-frame QP that daqp.Model solves (the numpy reference set-up)."""
    model = PayloadModel(params)
    share = params.total_mass * params.gravity / params.n_uavs
    limits = ForceLimits(0.25 * share, tuple(0.9 * u.max_thrust for u in params.uavs))
    fast = ForceQP(model, HOCBFOptions(), limits, rows, dt=0.02, accel_box=3.0)
    ref = ForceQP(model, HOCBFOptions(), limits, rows, dt=0.02, accel_box=3.0, compiled=False)
    assert fast._ldp is not None
    a, b = _random_steps([fast, ref], params, seed=params.n_uavs + len(rows))
    solved = 0
    for ra, rb in zip(a, b, strict=True):
        assert ra.status == rb.status and ra.exact == rb.exact
        np.testing.assert_allclose(ra.forces, rb.forces, atol=2e-6)
        np.testing.assert_allclose(ra.accel, rb.accel, atol=2e-6)
        assert ra.slack == pytest.approx(rb.slack, abs=2e-6, nan_ok=True)
        assert ra.safety_slack == pytest.approx(rb.safety_slack, abs=2e-6, nan_ok=True)
        assert (ra.at_rate, ra.at_cone, ra.at_thrust) == (rb.at_rate, rb.at_cone, rb.at_thrust)
        solved += not ra.exact
    assert solved >= 10 and any(r.slack > 0.01 for r in a)  # the solver ran, rows gave way


@pytest.mark.skipif(not JIT_AVAILABLE, reason="numba not installed: the reference runs")
def test_an_unknown_daqp_layout_falls_back_to_the_wrapper(monkeypatch):
    from payloadstl.control import daqp_c

    monkeypatch.setattr(daqp_c.DaqpLdp, "setup", lambda self: -100)
    fast = ForceQP(MODEL, HOCBFOptions(), LIMITS, (), dt=0.02, accel_box=3.0)
    ref = ForceQP(MODEL, HOCBFOptions(), LIMITS, (), dt=0.02, accel_box=3.0, compiled=False)
    a, b = _random_steps([fast, ref], PARAMS, seed=5, steps=12)
    assert fast._ldp is None and fast._model is not None  # daqp.Model from the first solve on
    for ra, rb in zip(a, b, strict=True):
        np.testing.assert_allclose(ra.forces, rb.forces, atol=2e-6)


@pytest.mark.skipif(not JIT_AVAILABLE, reason="numba not installed: the reference runs")
def test_a_failed_daqp_setup_keeps_the_limits_and_is_retried(monkeypatch):
    from payloadstl.control import daqp_c

    real = daqp_c.DaqpLdp.setup
    calls = []

    def failing_once(self):
        calls.append(1)
        return -3 if len(calls) == 1 else real(self)

    monkeypatch.setattr(daqp_c.DaqpLdp, "setup", failing_once)
    qp = ForceQP(MODEL, HOCBFOptions(), LIMITS, (), dt=0.02, accel_box=3.0)
    results = _random_steps([qp], PARAMS, seed=9, steps=9)[0]
    first = next(r for r in results if not r.exact)
    assert first.status == -3 and math.isnan(first.slack)  # a failure, said so
    fz = first.forces[:, 2]  # the allocation clipped to the step's bounds: within the thrust interval
    assert np.all(fz >= LIMITS.min_lift - 1e-12) and np.all(fz <= np.array(LIMITS.max_force) + 1e-12)
    later = [r for r in results if not r.exact and r is not first]
    assert len(calls) == 2 and any(r.status >= 1 for r in later)  # set up again, solving


def test_many_force_qps_are_freed():
    """Each daqp workspace is freed with its QP (no crash, no double free)."""
    import gc

    for k in range(50):
        qp = ForceQP(MODEL, HOCBFOptions(), LIMITS, (), dt=0.02, accel_box=3.0)
        _random_steps([qp], PARAMS, seed=k, steps=2)
        del qp
    gc.collect()


@pytest.mark.parametrize("compiled", [True, False])
def test_a_failed_step_does_not_cascade(compiled):
    """A previous force outside the tilt cone (the allocation's on a first step) leaves the step
    infeasible; its fallback is inside the cone, so the next steps solve again."""
    qp = ForceQP(MODEL, HOCBFOptions(), LIMITS, (), dt=0.02, accel_box=3.0, compiled=compiled)
    results = _random_steps([qp], PARAMS, seed=3, steps=10)[0]
    assert results[0].status < 0  # the case this test is about
    f = results[0].forces
    tilt = np.arctan2(np.hypot(f[:, 0], f[:, 1]), f[:, 2])
    assert np.all(tilt <= LIMITS.max_tilt + 1e-9) and np.all(f[:, 2] >= LIMITS.min_lift - 1e-12)
    assert all(r.status >= 1 for r in results[1:])  # before: -1 at every step after the first
