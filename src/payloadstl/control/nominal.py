"""Nominal accelerations ``v_nom`` (world, m/s^2) that the HOCBF QP stays closest to.

Each nominal is a function ``(options, state, barrier, dominant) -> (ax, ay, az)``
registered in :data:`NOMINALS` under the name a scenario writes in
``controller.nominal``:

- ``"zero"``: ``v_nom = 0``, the paper's cost ``v^T Q v``;
- ``"damped"``: ``v_nom = -kd r'``;
- ``"pd"``: ``kp (c - r) - kd r'`` toward the centre ``c`` of the dominant active
  waypoint term (damped when there is none), the pull capped at ``max_accel``.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from payloadstl.barriers.compose import CompositeBarrier
from payloadstl.barriers.terms import BallTerm
from payloadstl.errors import ScenarioError
from payloadstl.model.payload import PayloadState
from payloadstl.registry import Registry

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class NominalOptions:
    """Which nominal and its gains (kp in 1/s^2, kd in 1/s, max_accel in m/s^2)."""

    kind: str = "pd"
    kp: float = 0.5
    kd: float = 1.5
    max_accel: float = 2.0

    def __post_init__(self) -> None:
        if self.kind not in NOMINALS:
            raise ScenarioError(f"controller.nominal must be {NOMINALS.describe()}, got {self.kind!r}")


NominalFn = Callable[[NominalOptions, PayloadState, CompositeBarrier, int], Vec3]

#: Nominal controllers by name.
NOMINALS: Registry[NominalFn] = Registry("nominal")


def zero_nominal(n: NominalOptions, state: PayloadState, barrier: CompositeBarrier, dominant: int) -> Vec3:
    """v_nom = 0 (the paper's cost)."""
    return (0.0, 0.0, 0.0)


def damped_nominal(n: NominalOptions, state: PayloadState, barrier: CompositeBarrier, dominant: int) -> Vec3:
    """v_nom = -kd r' (a damper)."""
    vx, vy, vz = state.velocity.tolist()
    return (-n.kd * vx, -n.kd * vy, -n.kd * vz)


def pd_nominal(n: NominalOptions, state: PayloadState, barrier: CompositeBarrier, dominant: int) -> Vec3:
    """PD toward the dominant waypoint's centre, the pull capped at ``max_accel``."""
    damp = damped_nominal(n, state, barrier, dominant)
    term = barrier.terms[dominant] if dominant >= 0 else None
    if not isinstance(term, BallTerm):
        return damp
    rx, ry, rz = state.position.tolist()
    cx, cy, cz = term.center
    px, py, pz = n.kp * (cx - rx), n.kp * (cy - ry), n.kp * (cz - rz)
    norm = math.sqrt(px * px + py * py + pz * pz)
    if norm > n.max_accel:
        f = n.max_accel / norm
        px, py, pz = px * f, py * f, pz * f
    return (damp[0] + px, damp[1] + py, damp[2] + pz)


NOMINALS.register("zero", zero_nominal, "v_nom = 0 (the paper's cost v^T Q v)")
NOMINALS.register("damped", damped_nominal, "v_nom = -kd r'")
NOMINALS.register("pd", pd_nominal, "PD toward the dominant active waypoint, capped at max_nominal_accel")
