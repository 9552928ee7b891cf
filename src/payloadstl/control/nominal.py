"""Nominal accelerations ``v_nom`` (world, m/s^2) that the HOCBF QP stays closest to.

Each nominal is a function ``(options, state, barrier, dominant) -> (ax, ay, az)``
registered in :data:`NOMINALS` under the name a scenario writes in
``controller.nominal``:

- ``"zero"``: ``v_nom = 0``, the paper's cost ``v^T Q v``;
- ``"damped"``: ``v_nom = -kd r'``;
- ``"pd"``: ``kp (c - r) - kd r'`` toward the centre ``c`` of the dominant active
  waypoint term (damped when there is none), the pull capped at ``max_accel``; for a tube
  (a centre moving along a timed path) ``c'' + kp (c - r) + kd (c' - r')``, which tracks
  the moving centre with its exact velocity and acceleration as feed-forward.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from payloadstl.barriers.compose import CompositeBarrier
from payloadstl.barriers.terms import BallTerm, TubeTerm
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


#: Least PD gains (1/s^2, 1/s) while a tube's centre moves: tracking a moving point with its
#: feed-forward, not approaching a fixed one; critically damped (kd^2 = 4 kp).
TUBE_KP = 1.0
TUBE_KD = 2.0

#: ``(options, state, barrier, dominant term index, t) -> v_nom`` (t in s)
NominalFn = Callable[[NominalOptions, PayloadState, CompositeBarrier, int, float], Vec3]

#: Nominal controllers by name.
NOMINALS: Registry[NominalFn] = Registry("nominal")


def zero_nominal(
    n: NominalOptions, state: PayloadState, barrier: CompositeBarrier, dominant: int, t: float = 0.0
) -> Vec3:
    """v_nom = 0 (the paper's cost)."""
    return (0.0, 0.0, 0.0)


def damped_nominal(
    n: NominalOptions, state: PayloadState, barrier: CompositeBarrier, dominant: int, t: float = 0.0
) -> Vec3:
    """v_nom = -kd r' (a damper)."""
    vx, vy, vz = state.velocity.tolist()
    return (-n.kd * vx, -n.kd * vy, -n.kd * vz)


def pd_nominal(
    n: NominalOptions, state: PayloadState, barrier: CompositeBarrier, dominant: int, t: float = 0.0
) -> Vec3:
    """PD toward the dominant waypoint's centre (a tube's moving centre), the pull capped at ``max_accel``."""
    term = moving_tube(barrier, t) or (barrier.terms[dominant] if dominant >= 0 else None)
    kp = n.kp
    if isinstance(term, TubeTerm):
        (cx, cy, cz), (dx, dy, dz), (ax, ay, az) = term.reference(t)
        vx, vy, vz = state.velocity.tolist()
        kd = max(n.kd, TUBE_KD)  # a moving centre is tracked, not approached
        kp = max(kp, TUBE_KP)
        damp = (ax + kd * (dx - vx), ay + kd * (dy - vy), az + kd * (dz - vz))
    elif isinstance(term, BallTerm):
        damp = damped_nominal(n, state, barrier, dominant)
        cx, cy, cz = term.center
    else:
        return damped_nominal(n, state, barrier, dominant)
    rx, ry, rz = state.position.tolist()
    px, py, pz = kp * (cx - rx), kp * (cy - ry), kp * (cz - rz)
    norm = math.sqrt(px * px + py * py + pz * pz)
    if norm > n.max_accel:
        f = n.max_accel / norm
        px, py, pz = px * f, py * f, pz * f
    return (damp[0] + px, damp[1] + py, damp[2] + pz)


def moving_tube(barrier: CompositeBarrier, t: float) -> TubeTerm | None:
    """The tube whose centre is moving at t (the latest to start), if any: the nominal tracks it
    rather than the stop it leaves, whose term may still dominate while it fades out."""
    best = None
    for term in barrier.tube_terms:
        moving = term.t_on <= t <= term.t_off and term.timing.t0 <= t
        if moving and (best is None or term.timing.t0 > best.timing.t0):
            best = term
    return best


def circulate(
    v_nom: Vec3,
    r: Vec3,
    obstacles: list[tuple[Vec3, float]],
    reach: float,
    gain: float,
) -> Vec3:
    """Add a circulating component around obstacles the nominal pulls into (CBF-QP deadlock).

    A nominal that pulls straight through an obstacle (an outside-ball term) stops on its
    surface: an undesired equilibrium of the CBF-QP (Reis, Aguiar, Tabuada, IEEE L-CSS 2021).
    As gyroscopic avoidance does (Chang, Marsden, 2003), a force tangent to the obstacle is
    added within ``reach`` (m) of its surface, growing to ``gain`` (m/s^2) at the surface: along
    the part of the pull tangent to the surface, plus a fixed turn about world z (about x if the
    normal is vertical) so that a goal exactly behind the obstacle still has one side.

    Parameters
    ----------
    v_nom : (3,) m/s^2
    r : (3,) payload position, world m
    obstacles : list of (centre (3,), radius m)
    """
    vx, vy, vz = v_nom
    for (cx, cy, cz), radius in obstacles:
        dx, dy, dz = r[0] - cx, r[1] - cy, r[2] - cz
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dist <= 1e-9:
            continue
        gap = dist - radius
        if gap >= reach:
            continue
        nx, ny, nz = dx / dist, dy / dist, dz / dist
        into = vx * nx + vy * ny + vz * nz
        if into >= 0.0:
            continue  # not pulled into this obstacle
        # tangent part of the pull, and the fixed turn n x e_z (n x e_x when n is vertical)
        tx, ty, tz = vx - into * nx, vy - into * ny, vz - into * nz
        if abs(nz) < 0.9:
            ux, uy, uz = ny, -nx, 0.0
        else:
            ux, uy, uz = 0.0, nz, -ny
        un = math.sqrt(ux * ux + uy * uy + uz * uz)
        ref = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-9)  # tangent share of the pull, not normalised
        sx = tx / ref + 0.5 * ux / un
        sy = ty / ref + 0.5 * uy / un
        sz = tz / ref + 0.5 * uz / un
        sn = math.sqrt(sx * sx + sy * sy + sz * sz)
        w = gain * min(1.0, max(0.0, 1.0 - gap / reach)) * min(1.0, -into / max(gain, 1e-9) + 0.5)
        vx, vy, vz = vx + w * sx / sn, vy + w * sy / sn, vz + w * sz / sn
    return (vx, vy, vz)


NOMINALS.register("zero", zero_nominal, "v_nom = 0 (the paper's cost v^T Q v)")
NOMINALS.register("damped", damped_nominal, "v_nom = -kd r'")
NOMINALS.register("pd", pd_nominal, "PD toward the dominant active waypoint, capped at max_nominal_accel")
