"""Payload dynamics: equilibria, invariants, derivatives, allocation, closed loops."""

from __future__ import annotations

import math

import numpy as np
import pytest

from payloadstl.control.allocation import SixDofAllocation, TranslationalAllocation, make_allocation
from payloadstl.errors import ParameterError
from payloadstl.model import PayloadModel, PayloadState
from payloadstl.model.linearization import drift_and_gain
from payloadstl.model.rigid_body import euler_zyx_to_matrix, matrix_to_quat, quat_to_matrix
from payloadstl.params import SystemParams

PAPER = SystemParams.paper()


def random_state(params: SystemParams, rng: np.random.Generator, spin: float = 1.0) -> PayloadState:
    def rot() -> np.ndarray:
        q = rng.normal(size=4)
        return quat_to_matrix(q / np.linalg.norm(q))

    n = params.n_uavs
    return PayloadState(
        position=rng.normal(size=3),
        rotation=rot(),
        velocity=rng.normal(size=3),
        angular_velocity=spin * rng.normal(size=3),
        uav_rotations=np.array([rot() for _ in range(n)]),
        uav_angular_velocities=spin * rng.normal(size=(n, 3)),
    )


def test_rotation_helpers_round_trip():
    rng = np.random.default_rng(1)
    for _ in range(20):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        r = quat_to_matrix(q)
        assert np.allclose(quat_to_matrix(matrix_to_quat(r)), r, atol=1e-12)
    r = euler_zyx_to_matrix(0.1, -0.2, 0.3)
    s = PayloadState.hover(PAPER).replace(rotation=r)
    assert np.allclose(s.euler, (0.1, -0.2, 0.3))


def test_hover_equilibrium():
    model = PayloadModel(PAPER)
    state = PayloadState.hover(PAPER, (1.0, 2.0, 3.0))
    share = PAPER.hover_thrust() / 4
    forces = np.tile([0.0, 0.0, share], (4, 1))
    assert forces[:, 2].sum() == pytest.approx(PAPER.total_mass * 9.81)
    acc, wdot = model.accelerations(state, forces)
    assert np.allclose(acc, 0, atol=1e-13) and np.allclose(wdot, 0, atol=1e-13)
    for _ in range(500):
        state = model.step(state, forces, np.zeros((4, 3)), 2e-3)
    assert np.allclose(state.position, (1, 2, 3), atol=1e-12)
    assert np.allclose(state.rotation, np.eye(3), atol=1e-12)


def test_allocation_at_hover_gives_weight_and_zero_torque():
    model = PayloadModel(PAPER)
    state = PayloadState.hover(PAPER)
    for alloc in (SixDofAllocation(model), TranslationalAllocation(model)):
        forces = alloc.forces(state, np.zeros(3))
        assert forces.sum(axis=0) == pytest.approx([0, 0, PAPER.total_mass * 9.81])
        torque = np.cross(model.s, forces).sum(axis=0) + np.cross(model.c * model.m_total, [0, 0, -9.81])
        assert np.allclose(torque, 0, atol=1e-9)


def test_energy_conserved_with_gravity_only():
    model = PayloadModel(PAPER)
    state = random_state(PAPER, np.random.default_rng(2))
    e0 = model.energy(state)
    zeros = np.zeros((4, 3))
    for _ in range(2000):
        state = model.step(state, zeros, zeros, 1e-3)
    assert abs(model.energy(state) - e0) < 1e-8 * max(1.0, abs(e0))
    assert state.position[2] < 0  # it did fall: the test moved something


def test_momentum_conserved_without_forces():
    params = PAPER.with_gravity(0.0)
    model = PayloadModel(params)
    state = random_state(params, np.random.default_rng(3), spin=2.0)
    p0, h0 = model.linear_momentum(state), model.angular_momentum(state)
    zeros = np.zeros((4, 3))
    for _ in range(2000):
        state = model.step(state, zeros, zeros, 1e-3)
    assert np.allclose(model.linear_momentum(state), p0, atol=1e-9)
    assert np.allclose(model.angular_momentum(state), h0, atol=1e-7)


@pytest.mark.parametrize(
    "params", [PAPER, SystemParams.regular(3), SystemParams.regular(6)], ids=["N4", "N3", "N6"]
)
def test_drift_and_gain_against_finite_differences(params):
    """r0'' = d + Delta ubar, with r0'' from a central difference of the integrated velocity."""
    model = PayloadModel(params)
    rng = np.random.default_rng(4)
    for _ in range(5):
        state = random_state(params, rng)
        forces = rng.normal(size=(params.n_uavs, 3)) * 5
        d, delta = drift_and_gain(model, state)
        ubar = (forces @ state.rotation).reshape(-1)
        h = 1e-5
        fwd = model.step(state, forces, np.zeros_like(forces), h)
        bwd = model.step(state, forces, np.zeros_like(forces), -h)
        acc_fd = (fwd.velocity - bwd.velocity) / (2 * h)
        assert np.allclose(d + delta @ ubar, acc_fd, atol=1e-6)
        # the derivative of the attitude too: w' from the same difference
        wdot_fd = (fwd.angular_velocity - bwd.angular_velocity) / (2 * h)
        assert np.allclose(model.accelerations(state, forces)[1], wdot_fd, atol=1e-6)


@pytest.mark.parametrize("name", ["6dof", "translational"])
def test_allocation_linearises_exactly(name):
    model = PayloadModel(PAPER)
    alloc = make_allocation(model, name)
    rng = np.random.default_rng(5)
    for _ in range(50):
        state = random_state(PAPER, rng)
        v = rng.normal(size=3) * 3
        acc, _ = model.accelerations(state, alloc.forces(state, v))
        assert np.allclose(acc, v, atol=1e-9)


def test_six_dof_tracks_desired_angular_acceleration():
    model = PayloadModel(PAPER)
    alloc = SixDofAllocation(model)
    rng = np.random.default_rng(6)
    for _ in range(20):
        state = random_state(PAPER, rng)
        _, wdot = model.accelerations(state, alloc.forces(state, rng.normal(size=3)))
        assert np.allclose(wdot, alloc.angular_acceleration(state), atol=1e-9)


def test_six_dof_needs_full_rank():
    with pytest.raises(ParameterError, match="rank"):
        SixDofAllocation(PayloadModel(SystemParams.regular(2)))
    TranslationalAllocation(PayloadModel(SystemParams.regular(1)))  # fine with N = 1


def test_paper_lever_arm_is_a_different_model():
    rng = np.random.default_rng(7)
    state = random_state(PAPER, rng)
    forces = rng.normal(size=(4, 3))
    a1 = PayloadModel(PAPER).accelerations(state, forces)[1]
    a2 = PayloadModel(PAPER, lever_arm="paper").accelerations(state, forces)[1]
    assert not np.allclose(a1, a2)


def test_uav_positions_follow_payload_pose():
    model = PayloadModel(PAPER)
    r = euler_zyx_to_matrix(0.0, 0.0, math.pi / 2)
    state = PayloadState.hover(PAPER, (1.0, 0.0, 0.0)).replace(rotation=r)
    pos = model.uav_positions(state)
    assert np.allclose(pos[0], (1 - 0.25, 0.25, 3.075))


def test_state_validation():
    good = PayloadState.hover(PAPER)
    with pytest.raises(ValueError, match="rotation"):
        good.replace(rotation=np.ones((3, 3)))
    with pytest.raises(ValueError, match="position"):
        good.replace(position=[0.0, 1.0])
    with pytest.raises(dataclasses_frozen_error()):
        good.position = np.zeros(3)  # type: ignore[misc]


def dataclasses_frozen_error() -> type[Exception]:
    import dataclasses

    return dataclasses.FrozenInstanceError
