"""Per-UAV inner loop: track a desired world force with thrust and attitude, mix to rotors.

Runs at the physics rate, like an onboard autopilot. For UAV i with desired force F
(world, N):

- thrust ``T = F . (R e_z)``, the projection on the current body z axis (>= 0);
- desired attitude ``R_d`` with body z along F and yaw held at ``yaw_ref``;
- geometric control on SO(3) (Lee, Leok, McClamroch 2010):
  ``tau = -k_R e_R - k_w w + w x J w`` with ``e_R = vee(R_d^T R - R^T R_d) / 2``;
- "+" mixing to four rotor thrusts in ``[0, k_f w_max^2]``, desaturated with priorities
  thrust > roll/pitch > yaw when a rotor would leave that range (:func:`mix_saturated`).

The rotors themselves (speed lag, thrust ``k_f w^2``, yaw moment) are physics:
:mod:`payloadstl.model.rotors`.

The hot path uses scalar Python on flat UAV states ``[qw, qx, qy, qz, p, q, r]``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from payloadstl.model.rigid_body import quat_entries
from payloadstl.params import RotorParams, UAVParams


@dataclass(frozen=True)
class InnerLoopGains:
    """Natural frequencies (rad/s) and damping ratio of the attitude loop.

    Gains follow as ``k_R = J w_n^2``, ``k_w = 2 zeta J w_n`` per axis (diagonal of J).
    """

    omega_roll_pitch: float = 16.0
    omega_yaw: float = 5.0
    damping: float = 1.0


def mix(
    rotor: RotorParams, thrust: float, tx: float, ty: float, tz: float
) -> tuple[float, float, float, float]:
    """Rotor thrusts (N) giving total thrust (N) and body torques (N m), "+" layout, unclipped."""
    a = 0.25 * thrust
    bx = tx / (2.0 * rotor.arm_length)
    by = ty / (2.0 * rotor.arm_length)
    c = tz / (4.0 * rotor.moment_constant)
    return (a - by + c, a + bx - c, a + by + c, a - bx - c)


def mix_saturated(
    rotor: RotorParams, thrust: float, tx: float, ty: float, tz: float, f_max: float
) -> tuple[float, float, float, float]:
    """Rotor thrusts in ``[0, f_max]`` with priorities thrust > roll/pitch > yaw.

    Plain clipping of :func:`mix` changes both the torque and the total thrust when a
    rotor saturates. Here the collective thrust is kept, the roll/pitch torque is scaled
    down (direction kept) until every rotor fits, and the yaw torque gets what room is
    left. (Raising the collective to keep the torque, "air mode", made the payload climb
    by over a metre whenever a lightly loaded UAV had to tilt far: docs/model.md.)
    """
    arm, km = rotor.arm_length, rotor.moment_constant
    bx, by = tx / (2.0 * arm), ty / (2.0 * arm)
    rp = (-by, bx, by, -bx)  # roll/pitch share of each rotor
    c = tz / (4.0 * km)
    yw = (c, -c, c, -c)
    base = min(max(0.25 * thrust, 0.0), f_max)
    # scale roll/pitch down until every rotor fits around the commanded collective
    scale = 1.0
    for r_ in rp:
        if base + r_ > f_max:
            scale = min(scale, (f_max - base) / r_)
        elif base + r_ < 0.0:
            scale = min(scale, -base / r_)
    rp = (rp[0] * scale, rp[1] * scale, rp[2] * scale, rp[3] * scale)
    # yaw: the largest fraction in [0, 1] that keeps every rotor inside [0, f_max]
    frac = 1.0
    for r_, y_ in zip(rp, yw, strict=True):
        f = base + r_
        if y_ > 0.0 and f + y_ > f_max:
            frac = min(frac, (f_max - f) / y_)
        elif y_ < 0.0 and f + y_ < 0.0:
            frac = min(frac, -f / y_)
    frac = max(0.0, frac)
    out = [base + r_ + frac * y_ for r_, y_ in zip(rp, yw, strict=True)]
    return tuple(0.0 if f < 0.0 else f_max if f > f_max else f for f in out)  # type: ignore[return-value]


class InnerLoop:
    """Thrust-vector tracking controller of one UAV.

    Parameters
    ----------
    uav : UAVParams
    gains : InnerLoopGains, optional
    """

    def __init__(self, uav: UAVParams, gains: InnerLoopGains | None = None) -> None:
        self.uav = uav
        self.gains = gains or InnerLoopGains()
        g = self.gains
        jx, jy, jz = uav.inertia[0][0], uav.inertia[1][1], uav.inertia[2][2]
        self._j = uav.inertia
        self._kr = (jx * g.omega_roll_pitch**2, jy * g.omega_roll_pitch**2, jz * g.omega_yaw**2)
        self._kw = (
            2 * g.damping * jx * g.omega_roll_pitch,
            2 * g.damping * jy * g.omega_roll_pitch,
            2 * g.damping * jz * g.omega_yaw,
        )
        self.f_max = uav.rotor.max_thrust

    @property
    def torque_gains(self) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """``(k_R, k_w)``: the attitude loop's stiffness (N m/rad) and damping (N m s/rad) per
        body axis (J omega^2 and 2 zeta J omega), as the compiled simulator reads them."""
        return self._kr, self._kw

    def target(self, force: Sequence[float], yaw_ref: float) -> tuple[float, ...]:
        """Desired attitude for a world force: ``(fx, fy, fz, b1 (3), b2 (3), b3 (3))``.

        Computed once per command (the command is held between mission-controller steps).
        Body z along the force; body x toward the heading ``yaw_ref`` (rad) projected
        off it; a force along the heading itself (degenerate) uses heading + 90 deg.
        """
        fx, fy, fz = (float(v) for v in force)
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if norm > 1e-9:
            b3x, b3y, b3z = fx / norm, fy / norm, fz / norm
        else:
            b3x, b3y, b3z = 0.0, 0.0, 1.0
        cy, sy = math.cos(yaw_ref), math.sin(yaw_ref)
        # b2 = b3 x b1c, normalised; b1 = b2 x b3
        b2x, b2y, b2z = -b3z * sy, b3z * cy, b3x * sy - b3y * cy
        n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        if n2 < 1e-9:
            cy, sy = -sy, cy
            b2x, b2y, b2z = -b3z * sy, b3z * cy, b3x * sy - b3y * cy
            n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
        b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
        return (fx, fy, fz, b1x, b1y, b1z, b2x, b2y, b2z, b3x, b3y, b3z)

    def rotor_thrusts(
        self, x: Sequence[float], force: Sequence[float], yaw_ref: float
    ) -> tuple[float, float, float, float]:
        """Commanded rotor thrusts (N, clipped) for flat state ``x`` and world force ``force``."""
        return self.rotor_thrusts_to(x, self.target(force, yaw_ref))

    def rotor_thrusts_to(
        self, x: Sequence[float], target: Sequence[float]
    ) -> tuple[float, float, float, float]:
        """As :meth:`rotor_thrusts` with a precomputed :meth:`target`."""
        qw, qx, qy, qz, p, q, r = x
        fx, fy, fz, b1x, b1y, b1z, b2x, b2y, b2z, b3x, b3y, b3z = target
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = quat_entries(qw, qx, qy, qz)
        thrust = fx * r02 + fy * r12 + fz * r22
        if thrust < 0.0:
            thrust = 0.0
        # M = Rd^T R; e_R = vee(M - M^T) / 2
        m01 = b1x * r01 + b1y * r11 + b1z * r21
        m02 = b1x * r02 + b1y * r12 + b1z * r22
        m10 = b2x * r00 + b2y * r10 + b2z * r20
        m12 = b2x * r02 + b2y * r12 + b2z * r22
        m20 = b3x * r00 + b3y * r10 + b3z * r20
        m21 = b3x * r01 + b3y * r11 + b3z * r21
        erx, ery, erz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
        j = self._j
        hx = j[0][0] * p + j[0][1] * q + j[0][2] * r
        hy = j[1][0] * p + j[1][1] * q + j[1][2] * r
        hz = j[2][0] * p + j[2][1] * q + j[2][2] * r
        kr, kw = self._kr, self._kw
        tx = -kr[0] * erx - kw[0] * p + (q * hz - r * hy)
        ty = -kr[1] * ery - kw[1] * q + (r * hx - p * hz)
        tz = -kr[2] * erz - kw[2] * r + (p * hy - q * hx)
        f0, f1, f2, f3 = mix(self.uav.rotor, thrust, tx, ty, tz)
        fmax = self.f_max
        if 0.0 <= f0 <= fmax and 0.0 <= f1 <= fmax and 0.0 <= f2 <= fmax and 0.0 <= f3 <= fmax:
            return f0, f1, f2, f3
        return mix_saturated(self.uav.rotor, thrust, tx, ty, tz, fmax)
