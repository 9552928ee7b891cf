"""Rigid-body dynamics of N UAVs on rigid vertical rods carrying a payload.

The paper's equations (v_0), (w_0), (w_i), in the z-up world frame, with the lever arm
corrected to ``s_i = rho_i + l_i e_z`` (docs/model.md). Each UAV is
joined to its rod by a ball joint at its centre of mass, so for the payload it is a
point mass ``m_i`` rigidly at ``s_i`` whose force ``F_i`` (world frame) acts there; its
attitude is decoupled: ``J_i w_i' + w_i x J_i w_i = tau_i``.

With ``a = R0^T r0''`` (world acceleration in payload axes) and ``w`` the payload's body
angular velocity, Newton-Euler about the payload CoM reads ::

    M [a; w'] = b0(x) + B ubar,      ubar_i = R0^T F_i,
    M  = [[m_T I, -m_T hat(c)], [m_T hat(c), Jbar]],      c = sum m_i s_i / m_T,
    b0 = [m_T g_b - m_T w x (w x c);  m_T c x g_b - w x Jbar w],   g_b = R0^T g,
    B  = [I ... I; hat(s_1) ... hat(s_N)],    Jbar = J0 - sum m_i hat(s_i)^2.

M and B are constant. The hot path (RK4 at 1 kHz) is written in scalar Python: numpy's
per-call overhead on 3-vectors costs more than the arithmetic (measured: docs/model.md).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from payloadstl.errors import ParameterError
from payloadstl.model.rigid_body import (
    euler_zyx_to_matrix,
    hat,
    matrix_to_euler_zyx,
    matrix_to_quat,
    quat_entries,
    quat_entries_unnormalised,
)
from payloadstl.params import SystemParams


def _readonly(a: object, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(a, dtype=float)
    if arr.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite")
    arr.setflags(write=False)
    return arr


_FIELDS = ("position", "rotation", "velocity", "angular_velocity", "uav_rotations", "uav_angular_velocities")


@dataclass(frozen=True, eq=False)
class PayloadState:
    """State of the payload and its N UAVs.

    Attributes
    ----------
    position : ndarray (3,)
        Payload CoM in the world frame (z up), m.
    rotation : ndarray (3, 3)
        Payload attitude, body -> world.
    velocity : ndarray (3,)
        Payload CoM velocity, world frame, m/s.
    angular_velocity : ndarray (3,)
        Payload angular velocity, payload body frame, rad/s.
    uav_rotations : ndarray (N, 3, 3)
        UAV attitudes, UAV body -> world.
    uav_angular_velocities : ndarray (N, 3)
        UAV angular velocities, each in its body frame, rad/s.
    """

    position: np.ndarray
    rotation: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray
    uav_rotations: np.ndarray
    uav_angular_velocities: np.ndarray

    def __post_init__(self) -> None:
        rot = np.asarray(self.uav_rotations, dtype=float)
        n = rot.shape[0] if rot.ndim == 3 else -1
        object.__setattr__(self, "position", _readonly(self.position, (3,), "position"))
        object.__setattr__(self, "rotation", _readonly(self.rotation, (3, 3), "rotation"))
        object.__setattr__(self, "velocity", _readonly(self.velocity, (3,), "velocity"))
        object.__setattr__(
            self, "angular_velocity", _readonly(self.angular_velocity, (3,), "angular_velocity")
        )
        object.__setattr__(
            self, "uav_rotations", _readonly(self.uav_rotations, (max(n, 0), 3, 3), "uav_rotations")
        )
        object.__setattr__(
            self,
            "uav_angular_velocities",
            _readonly(self.uav_angular_velocities, (max(n, 0), 3), "uav_angular_velocities"),
        )
        if n < 1:
            raise ValueError("uav_rotations must have shape (N, 3, 3) with N >= 1")
        # all rotations at once: R^T R = I and det R = +1 (one vectorised check, 50 Hz path)
        stack = np.concatenate([self.rotation[None], self.uav_rotations])
        gram = np.einsum("kji,kjl->kil", stack, stack) - np.eye(3)
        bad = np.flatnonzero((np.abs(gram).max(axis=(1, 2)) > 1e-6) | (np.linalg.det(stack) < 0))
        if bad.size:
            k = int(bad[0])
            which = "rotation" if k == 0 else f"uav_rotations[{k - 1}]"
            raise ValueError(f"{which} is not a rotation matrix")

    @classmethod
    def hover(
        cls, params: SystemParams, position: Sequence[float] = (0.0, 0.0, 1.0), yaw: float = 0.0
    ) -> PayloadState:
        """At rest, level, at ``position`` (m, world) with payload and UAV yaw ``yaw`` (rad)."""
        n = params.n_uavs
        r = euler_zyx_to_matrix(0.0, 0.0, yaw)
        return cls(
            position=np.asarray(position, dtype=float),
            rotation=r,
            velocity=np.zeros(3),
            angular_velocity=np.zeros(3),
            uav_rotations=np.repeat(r[None], n, axis=0),
            uav_angular_velocities=np.zeros((n, 3)),
        )

    @property
    def n_uavs(self) -> int:
        """Number of UAVs N."""
        return int(self.uav_rotations.shape[0])

    @property
    def euler(self) -> tuple[float, float, float]:
        """Payload (roll, pitch, yaw), Euler ZYX, rad."""
        return matrix_to_euler_zyx(self.rotation)

    def replace(self, **changes: object) -> PayloadState:
        """Copy with some fields changed."""
        fields_: dict[str, object] = {
            "position": self.position,
            "rotation": self.rotation,
            "velocity": self.velocity,
            "angular_velocity": self.angular_velocity,
            "uav_rotations": self.uav_rotations,
            "uav_angular_velocities": self.uav_angular_velocities,
        }
        fields_.update(changes)
        return PayloadState(**fields_)  # type: ignore[arg-type]

    # flat representation used by the integrators (quaternions, Python floats)
    def to_flat(self) -> tuple[list[float], list[list[float]]]:
        """(payload [r, q, v, w] 13 floats, per-UAV [q, w] 7 floats)."""
        payload = [
            *self.position.tolist(),
            *matrix_to_quat(self.rotation).tolist(),
            *self.velocity.tolist(),
            *self.angular_velocity.tolist(),
        ]
        uavs = [
            [*matrix_to_quat(r).tolist(), *w.tolist()]
            for r, w in zip(self.uav_rotations, self.uav_angular_velocities, strict=True)
        ]
        return payload, uavs

    def replace_trusted(self, **changes: np.ndarray) -> PayloadState:
        """:meth:`replace` without validation, for simulator-made values (the 50 Hz path).

        Each change must already have the field's shape and be finite, the rotations
        orthonormal (the sensor models build them as products of rotations).
        """
        state = object.__new__(PayloadState)
        for name in _FIELDS:
            value = changes.get(name)
            if value is None:
                arr = getattr(self, name)
            else:
                arr = np.array(value, dtype=float)
                arr.setflags(write=False)
            object.__setattr__(state, name, arr)
        return state

    @classmethod
    def from_vector_trusted(cls, v: np.ndarray, n_uavs: int) -> PayloadState:
        """The state of a simulator-made vector (18 + 12 N: position, rotation row-major,
        velocity, angular velocity, then per UAV rotation and rates), without validation (the
        50 Hz path; the vector is kept, read-only)."""
        v.setflags(write=False)
        uav = v[18:].reshape(n_uavs, 12)
        arrays = (
            v[0:3],
            v[3:12].reshape(3, 3),
            v[12:15],
            v[15:18],
            uav[:, :9].reshape(n_uavs, 3, 3),
            uav[:, 9:],
        )
        state = object.__new__(cls)
        for name, arr in zip(_FIELDS, arrays, strict=True):
            object.__setattr__(state, name, arr)
        return state

    @classmethod
    def from_flat(cls, payload: Sequence[float], uavs: Sequence[Sequence[float]]) -> PayloadState:
        """Inverse of :meth:`to_flat` (the simulators' hot path: no validation).

        The rotations come from quaternions, so they are rotations by construction; the
        backends check finiteness themselves. Use the constructor for untrusted input.
        """
        q = payload[3:7]
        arrays = (
            np.array(payload[0:3], dtype=float),
            np.array(quat_entries(q[0], q[1], q[2], q[3]), dtype=float).reshape(3, 3),
            np.array(payload[7:10], dtype=float),
            np.array(payload[10:13], dtype=float),
            np.array([quat_entries(u[0], u[1], u[2], u[3]) for u in uavs], dtype=float).reshape(-1, 3, 3),
            np.array([u[4:7] for u in uavs], dtype=float).reshape(-1, 3),
        )
        state = object.__new__(cls)
        for name, arr in zip(_FIELDS, arrays, strict=True):
            arr.setflags(write=False)
            object.__setattr__(state, name, arr)
        return state


class PayloadModel:
    """The payload-UAV equations of motion for a given :class:`SystemParams`.

    Parameters
    ----------
    params : SystemParams
    lever_arm : {"corrected", "paper"}
        ``"corrected"`` (default) puts each UAV at ``s_i = rho_i + l_i e_z``; ``"paper"``
        uses ``rho_i`` as the paper's equations (v_0), (w_0) write (for comparison only:
        it is physically wrong, see docs/model.md).
    """

    def __init__(self, params: SystemParams, lever_arm: str = "corrected") -> None:
        if lever_arm not in ("corrected", "paper"):
            raise ParameterError(f"lever_arm must be 'corrected' or 'paper', got {lever_arm!r}")
        self.params = params
        self.lever_arm_mode = lever_arm
        n = params.n_uavs
        self.n = n
        if lever_arm == "corrected":
            s = params.lever_arms
        else:
            s = np.array([u.attachment for u in params.uavs], dtype=float)
        self.s = s  # (N, 3) payload frame
        m = np.array([u.mass for u in params.uavs])
        self.m_uav = m
        self.m_total = float(params.total_mass)
        self.c = (m[:, None] * s).sum(axis=0) / self.m_total  # composite CoM, payload frame
        j0 = np.array(params.payload.inertia)
        self.j_bar = j0 - sum(mi * hat(si) @ hat(si) for mi, si in zip(m, s, strict=True))
        mt = self.m_total
        self.mass_matrix = np.block([[mt * np.eye(3), -mt * hat(self.c)], [mt * hat(self.c), self.j_bar]])
        self.mass_matrix_inv = np.linalg.inv(self.mass_matrix)
        self.B = np.hstack([np.vstack([np.eye(3), hat(si)]) for si in s])  # (6, 3N)
        self.g_world = np.array([0.0, 0.0, -params.gravity])
        self.uav_inertia = np.array([u.inertia for u in params.uavs])
        self.uav_inertia_inv = np.linalg.inv(self.uav_inertia)
        # scalar copies for the hot path
        self._c = tuple(float(v) for v in self.c)
        self._jb = tuple(tuple(float(v) for v in row) for row in self.j_bar)
        self._minv = tuple(tuple(float(v) for v in row) for row in self.mass_matrix_inv)
        self._s = [tuple(float(v) for v in si) for si in s]
        self._uj = [tuple(tuple(float(v) for v in row) for row in ji) for ji in self.uav_inertia]
        self._ujinv = [tuple(tuple(float(v) for v in row) for row in ji) for ji in self.uav_inertia_inv]

    # ---------------------------------------------------------------- kinematics
    def uav_positions(self, state: PayloadState) -> np.ndarray:
        """UAV centres of mass in the world frame, m, shape (N, 3): ``r0 + R0 s_i``."""
        return state.position[None, :] + self.s @ state.rotation.T

    def uav_velocities(self, state: PayloadState) -> np.ndarray:
        """UAV CoM velocities, world, m/s, shape (N, 3): ``r0' + R0 (w x s_i)``."""
        w_cross_s = np.cross(state.angular_velocity[None, :], self.s)
        return state.velocity[None, :] + w_cross_s @ state.rotation.T

    # ---------------------------------------------------------------- dynamics
    def b0(self, state: PayloadState) -> np.ndarray:
        """State-dependent part of ``M [a; w'] = b0 + B ubar``, shape (6,)."""
        r20, r21, r22 = state.rotation[2].tolist()
        return np.array(self.b0_terms(r20, r21, r22, *state.angular_velocity.tolist()))

    def b0_terms(
        self, r20: float, r21: float, r22: float, p: float, q: float, r: float
    ) -> tuple[float, float, float, float, float, float]:
        """``b0 = [m_T g_b - m_T w x (w x c); m_T c x g_b - w x Jbar w]`` from scalars.

        Needs only the bottom row of R0 (``g_b = R0^T g = -g (r20, r21, r22)``) and the
        body rates ``w = (p, q, r)``; scalar code for the 50 Hz allocation. (The 1 kHz RK4
        of :meth:`step_payload_flat` has the same terms written inline.)
        """
        mt = self.m_total
        g = self.params.gravity
        cx, cy, cz = self._c
        gbx, gby, gbz = -g * r20, -g * r21, -g * r22
        ucx, ucy, ucz = q * cz - r * cy, r * cx - p * cz, p * cy - q * cx  # w x c
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self._jb
        jx = j00 * p + j01 * q + j02 * r
        jy = j10 * p + j11 * q + j12 * r
        jz = j20 * p + j21 * q + j22 * r
        return (
            mt * (gbx - (q * ucz - r * ucy)),
            mt * (gby - (r * ucx - p * ucz)),
            mt * (gbz - (p * ucy - q * ucx)),
            mt * (cy * gbz - cz * gby) - (q * jz - r * jy),
            mt * (cz * gbx - cx * gbz) - (r * jx - p * jz),
            mt * (cx * gby - cy * gbx) - (p * jy - q * jx),
        )

    def accelerations(self, state: PayloadState, uav_forces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Payload ``(r0'' world m/s^2 (3,), w' body rad/s^2 (3,))`` under world forces (N, 3)."""
        forces = np.asarray(uav_forces, dtype=float).reshape(self.n, 3)
        ubar = (forces @ state.rotation).reshape(-1)  # R0^T F_i, stacked
        acc = self.mass_matrix_inv @ (self.b0(state) + self.B @ ubar)
        return state.rotation @ acc[:3], acc[3:]

    def energy(self, state: PayloadState) -> float:
        """Total mechanical energy, J: kinetic (payload, UAV masses, UAV spin) + potential."""
        r, w = state.rotation, state.angular_velocity
        v_b = r.T @ state.velocity
        mt = self.m_total
        kinetic = 0.5 * mt * v_b @ v_b + mt * v_b @ np.cross(w, self.c) + 0.5 * w @ self.j_bar @ w
        for j, wi in zip(self.uav_inertia, state.uav_angular_velocities, strict=True):
            kinetic += 0.5 * wi @ j @ wi
        height = state.position[2] + (r @ self.c)[2]
        return float(kinetic + mt * self.params.gravity * height)

    def linear_momentum(self, state: PayloadState) -> np.ndarray:
        """Linear momentum, world, kg m/s: ``m_T (r0' + R0 (w x c))``."""
        return self.m_total * (state.velocity + state.rotation @ np.cross(state.angular_velocity, self.c))

    def angular_momentum(self, state: PayloadState) -> np.ndarray:
        """Angular momentum about the world origin, world frame, kg m^2/s."""
        r, w = state.rotation, state.angular_velocity
        h = r @ (self.j_bar @ w) + self.m_total * np.cross(r @ self.c, state.velocity)
        h = h + np.cross(state.position, self.linear_momentum(state))
        for ri, j, wi in zip(
            state.uav_rotations, self.uav_inertia, state.uav_angular_velocities, strict=True
        ):
            h = h + ri @ (j @ wi)
        return h

    # ---------------------------------------------------------------- integration
    def step(
        self, state: PayloadState, uav_forces: np.ndarray, uav_torques: np.ndarray, dt: float
    ) -> PayloadState:
        """One RK4 step of length ``dt`` (s) with forces and torques held constant.

        Parameters
        ----------
        uav_forces : array (N, 3)
            Force on each UAV's CoM, world frame, N (thrust only; gravity is added here).
        uav_torques : array (N, 3)
            Torque on each UAV, its body frame at the start of the step, N m; held
            constant in the world frame over the step, as MuJoCo holds ``xfrc_applied``.
        """
        forces = np.asarray(uav_forces, dtype=float).reshape(self.n, 3)
        torques = np.asarray(uav_torques, dtype=float).reshape(self.n, 3)
        payload, uavs = state.to_flat()
        payload = self.step_payload_flat(payload, forces.tolist(), dt)
        uavs = [self.step_uav_flat(k, u, torques[k].tolist(), dt) for k, u in enumerate(uavs)]
        return PayloadState.from_flat(payload, uavs)

    def force_moments(self, forces: Sequence[Sequence[float]]) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """(sum F_i (3,), W (9,) with W[3c+k] = sum_i F_ic s_ik) for :meth:`step_payload_flat`."""
        fx = fy = fz = 0.0
        w = [0.0] * 9
        for (f0, f1, f2), (s0, s1, s2) in zip(forces, self._s, strict=True):
            fx += f0
            fy += f1
            fz += f2
            w[0] += f0 * s0
            w[1] += f0 * s1
            w[2] += f0 * s2
            w[3] += f1 * s0
            w[4] += f1 * s1
            w[5] += f1 * s2
            w[6] += f2 * s0
            w[7] += f2 * s1
            w[8] += f2 * s2
        return (fx, fy, fz), tuple(w)

    def step_payload_flat(
        self, x: Sequence[float], forces: Sequence[Sequence[float]], dt: float
    ) -> list[float]:
        """RK4 step of the payload's 13 flat states ``[r, q, v, w]`` under constant world UAV forces."""
        (fx, fy, fz), w = self.force_moments(forces)
        w0, w1, w2, w3, w4, w5, w6, w7, w8 = w
        mt = self.m_total
        g = self.params.gravity
        cx, cy, cz = self._c
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self._jb
        m0, m1, m2, m3, m4, m5 = self._minv
        _, _, _, qw0, qx0, qy0, qz0, vx0, vy0, vz0, p0, q0, r0 = x
        _, _, _, qw, qx, qy, qz, vx, vy, vz, p, q, r = x
        h = 0.5 * dt
        acc = [0.0] * 13
        for stage in range(4):
            r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_entries(qw, qx, qy, qz)
            # gravity and the summed UAV force in payload axes
            gbx, gby, gbz = -g * r20, -g * r21, -g * r22
            fbx = r00 * fx + r10 * fy + r20 * fz
            fby = r01 * fx + r11 * fy + r21 * fz
            fbz = r02 * fx + r12 * fy + r22 * fz
            # torque of the UAV forces about the payload CoM: sum s_i x (R^T F_i)
            tx = (r02 * w1 + r12 * w4 + r22 * w7) - (r01 * w2 + r11 * w5 + r21 * w8)
            ty = (r00 * w2 + r10 * w5 + r20 * w8) - (r02 * w0 + r12 * w3 + r22 * w6)
            tz = (r01 * w0 + r11 * w3 + r21 * w6) - (r00 * w1 + r10 * w4 + r20 * w7)
            ucx, ucy, ucz = q * cz - r * cy, r * cx - p * cz, p * cy - q * cx  # w x c
            jx = j00 * p + j01 * q + j02 * r
            jy = j10 * p + j11 * q + j12 * r
            jz = j20 * p + j21 * q + j22 * r
            b0 = mt * (gbx - (q * ucz - r * ucy)) + fbx
            b1 = mt * (gby - (r * ucx - p * ucz)) + fby
            b2 = mt * (gbz - (p * ucy - q * ucx)) + fbz
            b3 = tx + mt * (cy * gbz - cz * gby) - (q * jz - r * jy)
            b4 = ty + mt * (cz * gbx - cx * gbz) - (r * jx - p * jz)
            b5 = tz + mt * (cx * gby - cy * gbx) - (p * jy - q * jx)
            ax = m0[0] * b0 + m0[1] * b1 + m0[2] * b2 + m0[3] * b3 + m0[4] * b4 + m0[5] * b5
            ay = m1[0] * b0 + m1[1] * b1 + m1[2] * b2 + m1[3] * b3 + m1[4] * b4 + m1[5] * b5
            az = m2[0] * b0 + m2[1] * b1 + m2[2] * b2 + m2[3] * b3 + m2[4] * b4 + m2[5] * b5
            d = (
                vx,
                vy,
                vz,
                0.5 * (-qx * p - qy * q - qz * r),
                0.5 * (qw * p + qy * r - qz * q),
                0.5 * (qw * q + qz * p - qx * r),
                0.5 * (qw * r + qx * q - qy * p),
                r00 * ax + r01 * ay + r02 * az,
                r10 * ax + r11 * ay + r12 * az,
                r20 * ax + r21 * ay + r22 * az,
                m3[0] * b0 + m3[1] * b1 + m3[2] * b2 + m3[3] * b3 + m3[4] * b4 + m3[5] * b5,
                m4[0] * b0 + m4[1] * b1 + m4[2] * b2 + m4[3] * b3 + m4[4] * b4 + m4[5] * b5,
                m5[0] * b0 + m5[1] * b1 + m5[2] * b2 + m5[3] * b3 + m5[4] * b4 + m5[5] * b5,
            )
            wgt = 1.0 if stage in (0, 3) else 2.0
            for i in range(13):
                acc[i] += wgt * d[i]
            step = h if stage < 2 else dt
            qw, qx, qy, qz = qw0 + step * d[3], qx0 + step * d[4], qy0 + step * d[5], qz0 + step * d[6]
            vx, vy, vz = vx0 + step * d[7], vy0 + step * d[8], vz0 + step * d[9]
            p, q, r = p0 + step * d[10], q0 + step * d[11], r0 + step * d[12]
        c = dt / 6.0
        out = [a + c * b for a, b in zip(x, acc, strict=True)]
        qn = 1.0 / math.sqrt(out[3] * out[3] + out[4] * out[4] + out[5] * out[5] + out[6] * out[6])
        out[3] *= qn
        out[4] *= qn
        out[5] *= qn
        out[6] *= qn
        return out

    def step_uav_flat(self, k: int, x: Sequence[float], torque: Sequence[float], dt: float) -> list[float]:
        """RK4 step of UAV k's attitude ``[q (4), w (3)]``.

        ``torque`` is in the UAV body frame at the start of the step; like MuJoCo's
        ``xfrc_applied`` it is held constant in the world frame over the step (so the
        body-frame torque of each RK4 stage is ``R_stage^T R_start tau``).
        """
        (j00, j01, j02), (j10, j11, j12), (j20, j21, j22) = self._uj[k]
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = self._ujinv[k]
        qw0, qx0, qy0, qz0, p0, q0, r0 = x
        bx, by, bz = torque
        # world torque = R(q0) tau
        a00, a01, a02, a10, a11, a12, a20, a21, a22 = quat_entries(qw0, qx0, qy0, qz0)
        twx = a00 * bx + a01 * by + a02 * bz
        twy = a10 * bx + a11 * by + a12 * bz
        twz = a20 * bx + a21 * by + a22 * bz
        h = 0.5 * dt
        # four stages written out: a nested function and list comprehensions cost more
        # than the arithmetic here (this runs N times per millisecond of simulation)
        qw, qx, qy, qz, p, q, r = qw0, qx0, qy0, qz0, p0, q0, r0
        acc = [0.0] * 7
        for stage in range(4):
            if stage == 0:
                tx, ty, tz = bx, by, bz
            else:  # R(q)^T tau_world (q not yet normalised: normalise the rotation)
                a00, a01, a02, a10, a11, a12, a20, a21, a22 = quat_entries_unnormalised(qw, qx, qy, qz)
                tx = a00 * twx + a10 * twy + a20 * twz
                ty = a01 * twx + a11 * twy + a21 * twz
                tz = a02 * twx + a12 * twy + a22 * twz
            hx = j00 * p + j01 * q + j02 * r
            hy = j10 * p + j11 * q + j12 * r
            hz = j20 * p + j21 * q + j22 * r
            ex = tx - (q * hz - r * hy)
            ey = ty - (r * hx - p * hz)
            ez = tz - (p * hy - q * hx)
            d0 = 0.5 * (-qx * p - qy * q - qz * r)
            d1 = 0.5 * (qw * p + qy * r - qz * q)
            d2 = 0.5 * (qw * q + qz * p - qx * r)
            d3 = 0.5 * (qw * r + qx * q - qy * p)
            d4 = i00 * ex + i01 * ey + i02 * ez
            d5 = i10 * ex + i11 * ey + i12 * ez
            d6 = i20 * ex + i21 * ey + i22 * ez
            wgt = 1.0 if stage in (0, 3) else 2.0
            acc[0] += wgt * d0
            acc[1] += wgt * d1
            acc[2] += wgt * d2
            acc[3] += wgt * d3
            acc[4] += wgt * d4
            acc[5] += wgt * d5
            acc[6] += wgt * d6
            step = h if stage < 2 else dt
            qw, qx, qy, qz = qw0 + step * d0, qx0 + step * d1, qy0 + step * d2, qz0 + step * d3
            p, q, r = p0 + step * d4, q0 + step * d5, r0 + step * d6
        c = dt / 6.0
        qw, qx, qy, qz = qw0 + c * acc[0], qx0 + c * acc[1], qy0 + c * acc[2], qz0 + c * acc[3]
        qn = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        return [qw * qn, qx * qn, qy * qn, qz * qn, p0 + c * acc[4], q0 + c * acc[5], r0 + c * acc[6]]
