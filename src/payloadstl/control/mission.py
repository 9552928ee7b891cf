"""The 50 Hz mission controller: state -> barrier -> QP -> allocation -> UAV commands."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from payloadstl.barriers.compose import CompositeBarrier
from payloadstl.control.allocation import Allocation
from payloadstl.control.command import UAVCommand
from payloadstl.control.hocbf_qp import HOCBFQP, QPResult
from payloadstl.control.nominal import NOMINALS, NominalOptions
from payloadstl.model.payload import PayloadState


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
        self._nominal = NOMINALS.get(nominal.kind)
        self.yaw = np.full(n_uavs, float(yaw))

    def nominal_accel(self, state: PayloadState, dominant: int) -> tuple[float, float, float]:
        """v_nom (world, m/s^2) for the current state."""
        return self._nominal(self.nominal, state, self.barrier, dominant)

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
