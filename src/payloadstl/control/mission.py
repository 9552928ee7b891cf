"""The 50 Hz mission controller: state -> barrier -> QP -> allocation -> UAV commands."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from payloadstl.barriers.compose import CompositeBarrier
from payloadstl.barriers.terms import BallTerm
from payloadstl.control.hocbf_qp import HOCBFQP, QPResult
from payloadstl.errors import ScenarioError
from payloadstl.model.linearization import Allocation
from payloadstl.model.payload import PayloadState
from payloadstl.sim.backend import UAVCommand


@dataclass(frozen=True)
class NominalOptions:
    """Nominal acceleration the QP stays closest to.

    ``kind``: ``"zero"`` (the paper's cost ``v^T Q v``), ``"damped"`` (``-kd r'``) or
    ``"pd"`` (``kp (c - r) - kd r'`` toward the centre c of the dominant active waypoint
    term; damped when there is none). Gains in 1/s^2 and 1/s; the PD's pull is capped at
    ``max_accel`` m/s^2.
    """

    kind: str = "pd"
    kp: float = 0.5
    kd: float = 1.5
    max_accel: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in ("zero", "damped", "pd"):
            raise ScenarioError(f"controller.nominal must be 'zero', 'damped' or 'pd', got {self.kind!r}")


@dataclass(frozen=True)
class ControlRecord:
    """What one controller step decided (world frame, SI)."""

    t: float
    b: float
    psi1: float
    v: tuple[float, float, float]
    v_nom: tuple[float, float, float]
    slack: float
    status: int
    solve_us: float
    step_us: float


class MissionController:
    """One control step at a time; holds no state but the QP workspace.

    Parameters
    ----------
    barrier : CompositeBarrier
    qp : HOCBFQP
    allocation : Allocation
        Desired payload acceleration -> UAV forces (world).
    nominal : NominalOptions
    yaw : float
        Yaw the UAVs hold, rad.
    """

    def __init__(
        self,
        barrier: CompositeBarrier,
        qp: HOCBFQP,
        allocation: Allocation,
        nominal: NominalOptions,
        n_uavs: int,
        yaw: float = 0.0,
    ) -> None:
        self.barrier = barrier
        self.qp = qp
        self.allocation = allocation
        self.nominal = nominal
        self.yaw = np.full(n_uavs, float(yaw))

    def nominal_accel(self, state: PayloadState, dominant: int) -> tuple[float, float, float]:
        """v_nom (world, m/s^2) for the current state."""
        n = self.nominal
        if n.kind == "zero":
            return (0.0, 0.0, 0.0)
        vx, vy, vz = state.velocity.tolist()
        damp = (-n.kd * vx, -n.kd * vy, -n.kd * vz)
        term = self.barrier.terms[dominant] if dominant >= 0 else None
        if n.kind == "damped" or not isinstance(term, BallTerm):
            return damp
        rx, ry, rz = state.position.tolist()
        cx, cy, cz = term.center
        px, py, pz = n.kp * (cx - rx), n.kp * (cy - ry), n.kp * (cz - rz)
        norm = math.sqrt(px * px + py * py + pz * pz)
        if norm > n.max_accel:
            f = n.max_accel / norm
            px, py, pz = px * f, py * f, pz * f
        return (damp[0] + px, damp[1] + py, damp[2] + pz)

    def step(self, t: float, state: PayloadState) -> tuple[UAVCommand, ControlRecord, QPResult]:
        """Barrier, QP and allocation at time ``t`` (s) for the estimated ``state``."""
        t0 = time.perf_counter()
        rx, ry, rz = state.position.tolist()
        bv = self.barrier.eval((rx, ry, rz), t)
        vel = state.velocity.tolist()
        v_nom = self.nominal_accel(state, bv.dominant)
        res = self.qp.solve(bv, (vel[0], vel[1], vel[2]), v_nom)
        forces = self.allocation.forces(state, res.v)
        step_us = (time.perf_counter() - t0) * 1e6
        rec = ControlRecord(t, bv.b, res.psi1, res.v, v_nom, res.slack, res.status, res.solve_us, step_us)
        return UAVCommand(forces, self.yaw), rec, res
