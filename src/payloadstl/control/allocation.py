"""Allocations: a desired payload acceleration ``v`` (world, m/s^2) -> UAV forces (world, N).

Both implement :class:`Allocation` and are registered in :data:`ALLOCATIONS`:

- ``"translational"`` (:class:`TranslationalAllocation`), the paper's:
  ``ubar = pinv(Delta) (v - d)`` (the paper prints ``pinv(Delta) v - d``, a slip). The
  payload attitude is then zero dynamics, undamped.
- ``"6dof"`` (:class:`SixDofAllocation`), the default:
  ``ubar = pinv(B) (M [R0^T v; w'_des] - b0)``, which also tracks an angular acceleration
  from an attitude PD (level, yaw hold). Needs rank B = 6 (N >= 3 attachments not on one
  line).

``ubar_i = R0^T F_i`` are the UAV forces in payload axes; ``d``, ``Delta``, ``M``, ``B``
and ``b0`` come from :mod:`payloadstl.model` (docs/model.md).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from payloadstl.control.kernels import model_constants, six_dof_forces
from payloadstl.errors import ParameterError
from payloadstl.jit import AVAILABLE as JIT_AVAILABLE
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.model.rigid_body import euler_zyx_to_matrix, vee
from payloadstl.registry import Registry

#: A desired payload acceleration, world frame, m/s^2: an array (3,) or a 3-tuple.
Vector3 = np.ndarray | tuple[float, float, float]


class Allocation(Protocol):
    """Maps a desired payload acceleration to UAV forces."""

    name: str

    def forces(self, state: PayloadState, v: Vector3) -> np.ndarray:
        """UAV forces, world frame, N, shape (N, 3), for desired ``r0'' = v`` (world, (3,))."""
        ...


class TranslationalAllocation:
    """The paper's allocation ``ubar = pinv(Delta(x)) (v - d(x))``: min-norm forces."""

    name = "translational"

    def __init__(self, model: PayloadModel) -> None:
        self.model = model
        minv_top = model.mass_matrix_inv[:3]
        self._d0 = minv_top @ model.B  # Delta = R0 D0, pinv(Delta) = pinv(D0) R0^T
        self._d0_pinv = np.linalg.pinv(self._d0)
        self._minv_top = minv_top

    def forces(self, state: PayloadState, v: Vector3) -> np.ndarray:
        r = state.rotation
        d_body = self._minv_top @ self.model.b0(state)
        ubar = self._d0_pinv @ (r.T @ np.asarray(v, dtype=float) - d_body)
        return ubar.reshape(-1, 3) @ r.T


@dataclass(frozen=True)
class AttitudeGains:
    """Payload attitude PD of the 6-DOF allocation: ``w'_des = -kp e_R - kd w`` (1/s^2, 1/s).

    ``lean_time`` (s, 0: off) lets the attitude reference lean so that the UAVs' thrust
    differential torque goes to zero, at rate ``1 / lean_time``; ``max_lean`` (rad) caps
    the lean (see :meth:`SixDofAllocation.adapt`).
    """

    kp: float = 4.0
    kd: float = 4.0
    lean_time: float = 0.0
    max_lean: float = math.radians(20.0)  # controller.max_lean (deg) in scenarios
    #: time constant (s, 0: off) of the reference's tilt toward the direction of the UAVs'
    #: total force (see :meth:`SixDofAllocation.follow`)
    tilt_time: float = 0.0


@dataclass(frozen=True)
class SixDofArrays:
    """The arrays the compiled allocation reads (``kernels.six_dof_forces``; the fused step
    copies them into its arena): the mass matrix ``M`` (6, 6), the model's constants, ``B``'s
    pseudo-inverse (3N, 6), each UAV's attachment (x, y) in the payload frame (N, 2; m), the
    attitude reference R_ref (3, 3; updated in place, shared) and the lean stiffness (N m/rad)."""

    mass: np.ndarray
    model: np.ndarray
    b_pinv: np.ndarray
    xy: np.ndarray
    r_ref: np.ndarray
    lean_stiffness: float


class SixDofAllocation:
    """``ubar = pinv(B) (M [R0^T v; w'_des] - b0(x))``: tracks v and levels the payload.

    Parameters
    ----------
    model : PayloadModel
    gains : AttitudeGains
        PD toward the level attitude with yaw ``yaw_ref``.
    yaw_ref : float
        Payload yaw to hold, rad.

    The 50 Hz hot path is scalar Python for the 3-vector algebra (numpy's per-call cost
    on 3-vectors exceeds the arithmetic) and one numpy product with the constant pinv(B).
    """

    name = "6dof"

    def __init__(self, model: PayloadModel, gains: AttitudeGains | None = None, yaw_ref: float = 0.0) -> None:
        rank = np.linalg.matrix_rank(model.B)
        if rank < 6:
            raise ParameterError(
                f"6-DOF allocation needs rank(B) = 6 but the {model.n} attachment(s) give "
                f"rank {rank}: the forces along the rods cannot turn the payload about the line "
                f"through its attachments; use N >= 3 UAVs not on one line"
            )
        self.model = model
        self.gains = gains or AttitudeGains()
        self.level = euler_zyx_to_matrix(0.0, 0.0, yaw_ref)
        self._b_pinv = np.linalg.pinv(model.B)
        self._m = tuple(tuple(float(v) for v in row) for row in model.mass_matrix)
        # the compiled forces() (control/kernels.py) when numba is installed
        self.compiled = JIT_AVAILABLE
        self._mass_a = np.ascontiguousarray(model.mass_matrix, dtype=float)
        self._b_pinv_c = np.ascontiguousarray(self._b_pinv)
        self._v_a = np.zeros(3)
        self._mconst = model_constants(model)
        p = model.params
        self._xy_list = [(float(u.attachment[0]), float(u.attachment[1])) for u in p.uavs]
        height = float(np.mean([u.lever_arm[2] for u in p.uavs]))
        # restoring torque per radian of lean when the UAVs lift the payload's weight
        # from above: m_payload g h (N m / rad)
        self._lean_stiffness = max(p.payload.mass * p.gravity * height, 1e-9)
        #: world tilts of the reference about x and y (rad), in one array that the fused
        #: controller step (control/fused.py) updates in place: the part that leans against
        #: unmodelled torques (0, 1), the part that follows the force direction (2, 3), their
        #: capped sum, the lean (4, 5)
        self.lean_state = np.zeros(6)
        self._rref_a = np.array(self.level, dtype=float)  # the reference, updated in place
        self.reset()

    def reset(self) -> None:
        """Back to the level reference (start of a flight)."""
        self.lean_state[:] = 0.0
        self._set_reference(self.level)

    @property
    def lean(self) -> tuple[float, float]:
        """World tilt of the attitude reference about x and y, rad (adaptive part and tilt, capped)."""
        s = self.lean_state
        return (float(s[4]), float(s[5]))

    def follow(self, accel: tuple[float, float, float], dt: float) -> None:
        """Tilt the reference toward the direction of the UAVs' total force.

        The UAV forces act along the rods, above the composite CoM: their horizontal part
        has a lever arm, so accelerating a level payload sideways needs a thrust
        differential (about 6.6 N m per m/s^2 for 4.7 kg on the paper's 3.2 m rods, more
        than a 0.5 m spread of UAVs can give near their limits). Tilted so that its z axis
        lies along the total force ``m_T (a - g)``, the system accelerates with equal forces
        along the rods and no torque, as a quadrotor does. ``accel`` is the payload
        acceleration the forces give without the disturbance (world, m/s^2); the tilt
        follows it with time constant ``tilt_time`` and is capped, with the lean, at
        ``max_lean``. No-op with ``tilt_time = 0``.
        """
        if self.gains.tilt_time <= 0.0 or dt <= 0.0:
            return
        g = self.model.params.gravity
        nx, ny, nz = accel[0], accel[1], accel[2] + g
        sin_t = math.hypot(nx, ny)
        if sin_t > 1e-12 and nz > 0.0:
            angle = math.atan2(sin_t, nz)
            wx, wy = -ny / sin_t * angle, nx / sin_t * angle  # axis e_z x n, times the angle
        else:
            wx = wy = 0.0
        k = min(1.0, dt / self.gains.tilt_time)
        st = self.lean_state
        tx, ty = float(st[2]), float(st[3])
        st[2], st[3] = tx + k * (wx - tx), ty + k * (wy - ty)
        self._combine()

    def _combine(self) -> None:
        st = self.lean_state
        lx, ly = float(st[0]) + float(st[2]), float(st[1]) + float(st[3])
        n = math.hypot(lx, ly)
        if n > self.gains.max_lean:
            lx, ly = lx * self.gains.max_lean / n, ly * self.gains.max_lean / n
        st[4], st[5] = lx, ly
        self._stale = True  # the reference is built when next used (adapt and follow both move it)

    def _fresh(self) -> None:
        if self._stale:
            lx, ly = self.lean
            self._set_reference(rotation_vector_to_matrix((lx, ly, 0.0)) @ self.level)

    @property
    def r_ref(self) -> np.ndarray:
        """The attitude reference (payload body -> world)."""
        self._fresh()
        return self._rref_a.copy()

    def kernel_arrays(self) -> SixDofArrays:
        """The arrays the compiled allocation reads (R_ref shared, the others copies)."""
        return SixDofArrays(
            self._mass_a.copy(), self._mconst.copy(), self._b_pinv_c.copy(),
            np.array(self._xy_list, dtype=float).reshape(-1, 2), self._rref_a, self._lean_stiffness,
        )  # fmt: skip

    def reference_current(self) -> None:
        """Mark the attitude reference as up to date (the fused step keeps R_ref itself)."""
        self._stale = False

    def _set_reference(self, r_ref: np.ndarray) -> None:
        self._stale = False
        self._rref_a[:] = r_ref

    def adapt(self, state: PayloadState, forces: np.ndarray, dt: float) -> None:
        """Lean the attitude reference against the torque of the UAVs' thrust differential.

        A torque the controller does not model (drag on the rods and frame, a CoM offset)
        is met by the attitude PD with a thrust differential across the attachments,
        ``tau = sum rho_i x (F_i . b3) b3``, which a 0.5 m spread makes costly. UAVs above
        the payload lifting its weight give a restoring torque ``m_payload g h theta`` when
        the whole system leans by theta, so leaning at rate
        ``theta' = -tau / (m_payload g h lean_time)`` (world x, y) drives the differential
        to zero; the lean is capped at ``max_lean``. No-op with ``lean_time = 0``.
        """
        if self.gains.lean_time <= 0.0 or dt <= 0.0:
            return
        (r00, r01, r02), (r10, r11, r12), (_, _, r22) = state.rotation.tolist()
        tbx = tby = 0.0
        for (fx, fy, fz), (x, y) in zip(forces.tolist(), self._xy_list, strict=True):
            along = fx * r02 + fy * r12 + fz * r22  # along the payload's z
            tbx += y * along
            tby -= x * along
        k = dt / (self._lean_stiffness * self.gains.lean_time)
        st = self.lean_state
        lx = float(st[0]) - k * (r00 * tbx + r01 * tby)  # world x, y of the body torque
        ly = float(st[1]) - k * (r10 * tbx + r11 * tby)
        n = math.hypot(lx, ly)
        if n > self.gains.max_lean:
            lx, ly = lx * self.gains.max_lean / n, ly * self.gains.max_lean / n
        st[0], st[1] = lx, ly
        self._combine()

    def angular_acceleration(self, state: PayloadState) -> np.ndarray:
        """Desired payload angular acceleration, body frame, rad/s^2 (3,)."""
        r = state.rotation
        e_r = 0.5 * vee(self.r_ref.T @ r - r.T @ self.r_ref)  # = theta * axis for small angles
        return -self.gains.kp * e_r - self.gains.kd * state.angular_velocity

    def forces(self, state: PayloadState, v: Vector3) -> np.ndarray:
        self._fresh()
        if not self.compiled:
            return self.forces_reference(state, v)
        va = self._v_a
        va[0], va[1], va[2] = v[0], v[1], v[2]
        out = np.empty((self.model.n, 3))
        six_dof_forces(state.rotation, state.angular_velocity, va, self._rref_a, self._mass_a, self._mconst,
                       self._b_pinv_c, self.gains.kp, self.gains.kd, out)  # fmt: skip
        return out

    def forces_reference(self, state: PayloadState, v: Vector3) -> np.ndarray:
        """:meth:`forces` in Python (the reference of the compiled kernel)."""
        self._fresh()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = state.rotation.tolist()
        p, q, rr = state.angular_velocity.tolist()
        vx, vy, vz = (float(c) for c in v)
        # attitude error e_R = vee(Rref^T R - R^T Rref) / 2 (only the needed entries)
        (f00, f01, f02), (f10, f11, f12), (f20, f21, f22) = self._rref_a.tolist()
        m01 = f00 * r01 + f10 * r11 + f20 * r21
        m02 = f00 * r02 + f10 * r12 + f20 * r22
        m10 = f01 * r00 + f11 * r10 + f21 * r20
        m12 = f01 * r02 + f11 * r12 + f21 * r22
        m20 = f02 * r00 + f12 * r10 + f22 * r20
        m21 = f02 * r01 + f12 * r11 + f22 * r21
        kp, kd = self.gains.kp, self.gains.kd
        wdx = -kp * 0.5 * (m21 - m12) - kd * p
        wdy = -kp * 0.5 * (m02 - m20) - kd * q
        wdz = -kp * 0.5 * (m10 - m01) - kd * rr
        # a_des in payload axes
        ax = r00 * vx + r10 * vy + r20 * vz
        ay = r01 * vx + r11 * vy + r21 * vz
        az = r02 * vx + r12 * vy + r22 * vz
        a = (ax, ay, az, wdx, wdy, wdz)
        ma = [
            row[0] * a[0] + row[1] * a[1] + row[2] * a[2] + row[3] * a[3] + row[4] * a[4] + row[5] * a[5]
            for row in self._m
        ]
        b0 = self.model.b0_terms(r20, r21, r22, p, q, rr)
        rhs = np.array([ma[k] - b0[k] for k in range(6)])
        ubar = (self._b_pinv @ rhs).reshape(-1, 3)
        return ubar @ state.rotation.T


#: Allocation builders ``(model, yaw_ref=..., kp=..., kd=...) -> Allocation`` by name.
ALLOCATIONS: Registry[Callable[..., Allocation]] = Registry("allocation")


def rotation_vector_to_matrix(w: tuple[float, float, float]) -> np.ndarray:
    """Rodrigues: the rotation by angle |w| (rad) about w / |w| (scalar code: a 50 Hz path)."""
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    theta = math.sqrt(wx * wx + wy * wy + wz * wz)
    if theta < 1e-12:
        return np.array([[1.0, -wz, wy], [wz, 1.0, -wx], [-wy, wx, 1.0]])
    kx, ky, kz = wx / theta, wy / theta, wz / theta
    s, c = math.sin(theta), 1.0 - math.cos(theta)
    return np.array([
        [1.0 - c * (ky * ky + kz * kz), -s * kz + c * kx * ky, s * ky + c * kx * kz],
        [s * kz + c * kx * ky, 1.0 - c * (kx * kx + kz * kz), -s * kx + c * ky * kz],
        [-s * ky + c * kx * kz, s * kx + c * ky * kz, 1.0 - c * (kx * kx + ky * ky)],
    ])  # fmt: skip


def _six_dof(model: PayloadModel, **kwargs: float) -> SixDofAllocation:
    keys = ("kp", "kd", "lean_time", "max_lean", "tilt_time")
    gains = AttitudeGains(**{k: kwargs[k] for k in keys if k in kwargs})
    return SixDofAllocation(model, gains, yaw_ref=kwargs.get("yaw_ref", 0.0))


def _translational(model: PayloadModel, **kwargs: float) -> TranslationalAllocation:
    return TranslationalAllocation(model)


ALLOCATIONS.register("6dof", _six_dof, "tracks v and levels the payload (attitude PD, yaw hold)")
ALLOCATIONS.register("translational", _translational, "the paper's min-norm pinv(Delta) (v - d)")


def make_allocation(model: PayloadModel, name: str = "6dof", **kwargs: float) -> Allocation:
    """Allocation by registered name (:data:`ALLOCATIONS`): ``"6dof"`` or ``"translational"``."""
    if name not in ALLOCATIONS:
        raise ParameterError(f"allocation must be {ALLOCATIONS.describe()}, got {name!r}")
    return ALLOCATIONS.get(name)(model, **kwargs)
