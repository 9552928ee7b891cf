"""The 1 kHz path compiled with numba: autopilots, mixing, rotors and the analytic RK4 step.

One call, :func:`analytic_period`, advances the analytic backend over a whole control
period (``n_steps`` physics steps): per step and UAV the geometric attitude loop and "+"
mixing with desaturation (:mod:`payloadstl.control.uav_attitude`), the rotor wrench of the
current speeds and their lag (:mod:`payloadstl.model.rotors`), one RK4 step of each UAV's
attitude and of the payload (:meth:`payloadstl.model.payload.PayloadModel.step_payload_flat`).
Those Python functions are the readable reference; this file writes the same equations in
the same order on plain arrays, so results agree to rounding (tested to 1e-12, N = 3, 4, 6).

numba is optional (``pip install 'payloadstl[fast]'``): without it :data:`AVAILABLE` is
False and the backends run the reference. Compiled code is cached on disk (``cache=True``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from payloadstl.jit import AVAILABLE as AVAILABLE
from payloadstl.jit import call_ptr2, njit

#: Modules whose code or constants this module's cached kernels bake in (payloadstl.jit.sources_digest).
CALLEE_MODULES = ("payloadstl.jit",)
CALLEES_DIGEST = "beb57584b0c19454"


@njit(cache=True, inline="always")
def _quat(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    )  # fmt: skip


@njit(cache=True, inline="always")
def _quat_unnormalised(w: float, x: float, y: float, z: float) -> tuple[float, ...]:
    n2 = w * w + x * x + y * y + z * z
    xx, yy, zz = x * x / n2, y * y / n2, z * z / n2
    xy, xz, yz = x * y / n2, x * z / n2, y * z / n2
    wx, wy, wz = w * x / n2, w * y / n2, w * z / n2
    return (
        1 - 2 * (yy + zz), 2 * (xy - wz), 2 * (xz + wy),
        2 * (xy + wz), 1 - 2 * (xx + zz), 2 * (yz - wx),
        2 * (xz - wy), 2 * (yz + wx), 1 - 2 * (xx + yy),
    )  # fmt: skip


@njit(cache=True)
def _mix_saturated(arm: float, km: float, thrust: float, tx: float, ty: float, tz: float, f_max: float,
                   out: np.ndarray) -> None:  # fmt: skip
    bx, by = tx / (2.0 * arm), ty / (2.0 * arm)
    rp = np.empty(4)
    rp[0], rp[1], rp[2], rp[3] = -by, bx, by, -bx
    c = tz / (4.0 * km)
    yw = np.empty(4)
    yw[0], yw[1], yw[2], yw[3] = c, -c, c, -c
    base = min(max(0.25 * thrust, 0.0), f_max)
    scale = 1.0
    for j in range(4):
        r_ = rp[j]
        if base + r_ > f_max:
            scale = min(scale, (f_max - base) / r_)
        elif base + r_ < 0.0:
            scale = min(scale, -base / r_)
    for j in range(4):
        rp[j] = rp[j] * scale
    frac = 1.0
    for j in range(4):
        f = base + rp[j]
        y_ = yw[j]
        if y_ > 0.0 and f + y_ > f_max:
            frac = min(frac, (f_max - f) / y_)
        elif y_ < 0.0 and f + y_ < 0.0:
            frac = min(frac, -f / y_)
    frac = max(0.0, frac)
    for j in range(4):
        f = base + rp[j] + frac * yw[j]
        out[j] = 0.0 if f < 0.0 else f_max if f > f_max else f


@njit(cache=True)
def _rotor_thrusts_to(x: np.ndarray, tg: np.ndarray, j: np.ndarray, kr: np.ndarray, kw: np.ndarray,
                      arm: float, km: float, fmax: float, out: np.ndarray) -> None:  # fmt: skip
    """InnerLoop.rotor_thrusts_to on arrays: commanded rotor thrusts (N) into ``out`` (4,)."""
    qw, qx, qy, qz, p, q, r = x[0], x[1], x[2], x[3], x[4], x[5], x[6]
    fx, fy, fz = tg[0], tg[1], tg[2]
    b1x, b1y, b1z, b2x, b2y, b2z, b3x, b3y, b3z = (
        tg[3],
        tg[4],
        tg[5],
        tg[6],
        tg[7],
        tg[8],
        tg[9],
        tg[10],
        tg[11],
    )
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = _quat(qw, qx, qy, qz)
    thrust = fx * r02 + fy * r12 + fz * r22
    if thrust < 0.0:
        thrust = 0.0
    m01 = b1x * r01 + b1y * r11 + b1z * r21
    m02 = b1x * r02 + b1y * r12 + b1z * r22
    m10 = b2x * r00 + b2y * r10 + b2z * r20
    m12 = b2x * r02 + b2y * r12 + b2z * r22
    m20 = b3x * r00 + b3y * r10 + b3z * r20
    m21 = b3x * r01 + b3y * r11 + b3z * r21
    erx, ery, erz = 0.5 * (m21 - m12), 0.5 * (m02 - m20), 0.5 * (m10 - m01)
    hx = j[0, 0] * p + j[0, 1] * q + j[0, 2] * r
    hy = j[1, 0] * p + j[1, 1] * q + j[1, 2] * r
    hz = j[2, 0] * p + j[2, 1] * q + j[2, 2] * r
    tx = -kr[0] * erx - kw[0] * p + (q * hz - r * hy)
    ty = -kr[1] * ery - kw[1] * q + (r * hx - p * hz)
    tz = -kr[2] * erz - kw[2] * r + (p * hy - q * hx)
    a = 0.25 * thrust
    bx = tx / (2.0 * arm)
    by = ty / (2.0 * arm)
    c = tz / (4.0 * km)
    f0, f1, f2, f3 = a - by + c, a + bx - c, a + by + c, a - bx - c
    if 0.0 <= f0 <= fmax and 0.0 <= f1 <= fmax and 0.0 <= f2 <= fmax and 0.0 <= f3 <= fmax:
        out[0], out[1], out[2], out[3] = f0, f1, f2, f3
        return
    _mix_saturated(arm, km, thrust, tx, ty, tz, fmax, out)


@njit(cache=True)
def _step_uav(x: np.ndarray, bx: float, by: float, bz: float, jm: np.ndarray, ji: np.ndarray, dt: float,
              out: np.ndarray) -> None:  # fmt: skip
    """PayloadModel.step_uav_flat on arrays (torque held constant in the world frame)."""
    j00, j01, j02, j10, j11, j12, j20, j21, j22 = (
        jm[0, 0], jm[0, 1], jm[0, 2], jm[1, 0], jm[1, 1], jm[1, 2], jm[2, 0], jm[2, 1], jm[2, 2]
    )  # fmt: skip
    i00, i01, i02, i10, i11, i12, i20, i21, i22 = (
        ji[0, 0], ji[0, 1], ji[0, 2], ji[1, 0], ji[1, 1], ji[1, 2], ji[2, 0], ji[2, 1], ji[2, 2]
    )  # fmt: skip
    qw0, qx0, qy0, qz0, p0, q0, r0 = x[0], x[1], x[2], x[3], x[4], x[5], x[6]
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = _quat(qw0, qx0, qy0, qz0)
    twx = a00 * bx + a01 * by + a02 * bz
    twy = a10 * bx + a11 * by + a12 * bz
    twz = a20 * bx + a21 * by + a22 * bz
    h = 0.5 * dt
    qw, qx, qy, qz, p, q, r = qw0, qx0, qy0, qz0, p0, q0, r0
    c0 = c1 = c2 = c3 = c4 = c5 = c6 = 0.0
    for stage in range(4):
        if stage == 0:
            tx, ty, tz = bx, by, bz
        else:
            a00, a01, a02, a10, a11, a12, a20, a21, a22 = _quat_unnormalised(qw, qx, qy, qz)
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
        wgt = 1.0 if stage == 0 or stage == 3 else 2.0
        c0 += wgt * d0
        c1 += wgt * d1
        c2 += wgt * d2
        c3 += wgt * d3
        c4 += wgt * d4
        c5 += wgt * d5
        c6 += wgt * d6
        step = h if stage < 2 else dt
        qw, qx, qy, qz = qw0 + step * d0, qx0 + step * d1, qy0 + step * d2, qz0 + step * d3
        p, q, r = p0 + step * d4, q0 + step * d5, r0 + step * d6
    c = dt / 6.0
    qw, qx, qy, qz = qw0 + c * c0, qx0 + c * c1, qy0 + c * c2, qz0 + c * c3
    qn = 1.0 / math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    out[0], out[1], out[2], out[3] = qw * qn, qx * qn, qy * qn, qz * qn
    out[4], out[5], out[6] = p0 + c * c4, q0 + c * c5, r0 + c * c6


# One compiled call per step (numba): split, each part is typed and compiled on its own and
# called across a dispatcher boundary; kept whole on purpose (docs/architecture.md, Kernels).
@njit(cache=True)
def _step_payload(x: np.ndarray, forces: np.ndarray, s: np.ndarray, mt: float, g: float, cc: np.ndarray,  # noqa: PLR0915
                  jb: np.ndarray, minv: np.ndarray, dt: float) -> None:  # fmt: skip
    """PayloadModel.step_payload_flat on arrays, in place: ``x`` (13,) under UAV forces (N, 3)."""
    fx = fy = fz = 0.0
    w0 = w1 = w2 = w3 = w4 = w5 = w6 = w7 = w8 = 0.0
    for k in range(forces.shape[0]):
        f0, f1, f2 = forces[k, 0], forces[k, 1], forces[k, 2]
        s0, s1, s2 = s[k, 0], s[k, 1], s[k, 2]
        fx += f0
        fy += f1
        fz += f2
        w0 += f0 * s0
        w1 += f0 * s1
        w2 += f0 * s2
        w3 += f1 * s0
        w4 += f1 * s1
        w5 += f1 * s2
        w6 += f2 * s0
        w7 += f2 * s1
        w8 += f2 * s2
    cx, cy, cz = cc[0], cc[1], cc[2]
    j00, j01, j02, j10, j11, j12, j20, j21, j22 = (
        jb[0, 0], jb[0, 1], jb[0, 2], jb[1, 0], jb[1, 1], jb[1, 2], jb[2, 0], jb[2, 1], jb[2, 2]
    )  # fmt: skip
    qw0, qx0, qy0, qz0, vx0, vy0, vz0, p0, q0, r0 = (
        x[3],
        x[4],
        x[5],
        x[6],
        x[7],
        x[8],
        x[9],
        x[10],
        x[11],
        x[12],
    )
    qw, qx, qy, qz, vx, vy, vz, p, q, r = qw0, qx0, qy0, qz0, vx0, vy0, vz0, p0, q0, r0
    h = 0.5 * dt
    acc = np.zeros(13)
    d = np.empty(13)
    for stage in range(4):
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = _quat(qw, qx, qy, qz)
        gbx, gby, gbz = -g * r20, -g * r21, -g * r22
        fbx = r00 * fx + r10 * fy + r20 * fz
        fby = r01 * fx + r11 * fy + r21 * fz
        fbz = r02 * fx + r12 * fy + r22 * fz
        tx = (r02 * w1 + r12 * w4 + r22 * w7) - (r01 * w2 + r11 * w5 + r21 * w8)
        ty = (r00 * w2 + r10 * w5 + r20 * w8) - (r02 * w0 + r12 * w3 + r22 * w6)
        tz = (r01 * w0 + r11 * w3 + r21 * w6) - (r00 * w1 + r10 * w4 + r20 * w7)
        ucx, ucy, ucz = q * cz - r * cy, r * cx - p * cz, p * cy - q * cx
        jx = j00 * p + j01 * q + j02 * r
        jy = j10 * p + j11 * q + j12 * r
        jz = j20 * p + j21 * q + j22 * r
        b0 = mt * (gbx - (q * ucz - r * ucy)) + fbx
        b1 = mt * (gby - (r * ucx - p * ucz)) + fby
        b2 = mt * (gbz - (p * ucy - q * ucx)) + fbz
        b3 = tx + mt * (cy * gbz - cz * gby) - (q * jz - r * jy)
        b4 = ty + mt * (cz * gbx - cx * gbz) - (r * jx - p * jz)
        b5 = tz + mt * (cx * gby - cy * gbx) - (p * jy - q * jx)
        ax = (
            minv[0, 0] * b0
            + minv[0, 1] * b1
            + minv[0, 2] * b2
            + minv[0, 3] * b3
            + minv[0, 4] * b4
            + minv[0, 5] * b5
        )
        ay = (
            minv[1, 0] * b0
            + minv[1, 1] * b1
            + minv[1, 2] * b2
            + minv[1, 3] * b3
            + minv[1, 4] * b4
            + minv[1, 5] * b5
        )
        az = (
            minv[2, 0] * b0
            + minv[2, 1] * b1
            + minv[2, 2] * b2
            + minv[2, 3] * b3
            + minv[2, 4] * b4
            + minv[2, 5] * b5
        )
        d[0], d[1], d[2] = vx, vy, vz
        d[3] = 0.5 * (-qx * p - qy * q - qz * r)
        d[4] = 0.5 * (qw * p + qy * r - qz * q)
        d[5] = 0.5 * (qw * q + qz * p - qx * r)
        d[6] = 0.5 * (qw * r + qx * q - qy * p)
        d[7] = r00 * ax + r01 * ay + r02 * az
        d[8] = r10 * ax + r11 * ay + r12 * az
        d[9] = r20 * ax + r21 * ay + r22 * az
        d[10] = (
            minv[3, 0] * b0
            + minv[3, 1] * b1
            + minv[3, 2] * b2
            + minv[3, 3] * b3
            + minv[3, 4] * b4
            + minv[3, 5] * b5
        )
        d[11] = (
            minv[4, 0] * b0
            + minv[4, 1] * b1
            + minv[4, 2] * b2
            + minv[4, 3] * b3
            + minv[4, 4] * b4
            + minv[4, 5] * b5
        )
        d[12] = (
            minv[5, 0] * b0
            + minv[5, 1] * b1
            + minv[5, 2] * b2
            + minv[5, 3] * b3
            + minv[5, 4] * b4
            + minv[5, 5] * b5
        )
        wgt = 1.0 if stage == 0 or stage == 3 else 2.0
        for i in range(13):
            acc[i] += wgt * d[i]
        step = h if stage < 2 else dt
        qw, qx, qy, qz = qw0 + step * d[3], qx0 + step * d[4], qy0 + step * d[5], qz0 + step * d[6]
        vx, vy, vz = vx0 + step * d[7], vy0 + step * d[8], vz0 + step * d[9]
        p, q, r = p0 + step * d[10], q0 + step * d[11], r0 + step * d[12]
    c = dt / 6.0
    for i in range(13):
        x[i] = x[i] + c * acc[i]
    qn = 1.0 / math.sqrt(x[3] * x[3] + x[4] * x[4] + x[5] * x[5] + x[6] * x[6])
    x[3] *= qn
    x[4] *= qn
    x[5] *= qn
    x[6] *= qn


@njit(cache=True)
def analytic_period(x: np.ndarray, u: np.ndarray, ws: np.ndarray, tg: np.ndarray, n_steps: int, dt: float,
                    s: np.ndarray, mt: float, g: float, cc: np.ndarray, jb: np.ndarray, minv: np.ndarray,
                    uj: np.ndarray, ujinv: np.ndarray, kr: np.ndarray, kw: np.ndarray, arm: np.ndarray,
                    km: np.ndarray, fmax: np.ndarray, kf: np.ndarray, wmax: np.ndarray, up: np.ndarray,
                    down: np.ndarray, eff: np.ndarray) -> bool:  # fmt: skip
    """``n_steps`` physics steps of the analytic backend, in place; False if the payload went non-finite.

    Arrays: payload ``x`` (13,) [r, q, v, w]; UAVs ``u`` (N, 7) [q, w body]; rotor speeds
    ``ws`` (N, 4) rad/s; attitude targets ``tg`` (N, 12) (InnerLoop.target). Parameters as in
    :class:`AnalyticArrays`.
    """
    n = u.shape[0]
    forces = np.empty((n, 3))
    new_u = np.empty((n, 7))
    cmd = np.empty(4)
    for _ in range(n_steps):
        for k in range(n):
            _rotor_thrusts_to(u[k], tg[k], uj[k], kr[k], kw[k], arm[k], km[k], fmax[k], cmd)
            w = ws[k]
            kfk = kf[k]
            e = eff[k]
            f0, f1 = e[0] * (kfk * w[0] * w[0]), e[1] * (kfk * w[1] * w[1])
            f2, f3 = e[2] * (kfk * w[2] * w[2]), e[3] * (kfk * w[3] * w[3])
            thrust = f0 + f1 + f2 + f3
            tbx, tby, tbz = arm[k] * (f1 - f3), arm[k] * (f2 - f0), km[k] * (f0 - f1 + f2 - f3)
            r = _quat(u[k, 0], u[k, 1], u[k, 2], u[k, 3])
            forces[k, 0], forces[k, 1], forces[k, 2] = thrust * r[2], thrust * r[5], thrust * r[8]
            _step_uav(u[k], tbx, tby, tbz, uj[k], ujinv[k], dt, new_u[k])
            for j in range(4):  # advance_rotors
                fj = cmd[j]
                target = math.sqrt(fj / kfk) if fj > 0.0 else 0.0
                if target > wmax[k]:
                    target = wmax[k]
                wj = w[j]
                w[j] = wj + (target - wj) * (up[k] if target > wj else down[k])
        _step_payload(x, forces, s, mt, g, cc, jb, minv, dt)
        u[:, :] = new_u
    return bool(np.all(np.isfinite(x)))


@dataclass(frozen=True, eq=False)
class AnalyticArrays:
    """The constant arrays :func:`analytic_period` needs, built once per backend."""

    s: np.ndarray
    mt: float
    g: float
    cc: np.ndarray
    jb: np.ndarray
    minv: np.ndarray
    uj: np.ndarray
    ujinv: np.ndarray
    kr: np.ndarray
    kw: np.ndarray
    arm: np.ndarray
    km: np.ndarray
    fmax: np.ndarray
    kf: np.ndarray
    wmax: np.ndarray
    up: np.ndarray
    down: np.ndarray

    @classmethod
    def build(cls, model: Any, loops: Any, rotors: Any, dt: float) -> AnalyticArrays:
        """From a PayloadModel, its UAVs' InnerLoops and the RotorBank (lag gains for ``dt``)."""
        table = rotors.lag_table(dt)
        return cls(
            s=np.array(model.s, dtype=float),
            mt=float(model.m_total),
            g=float(model.params.gravity),
            cc=np.array(model.c, dtype=float),
            jb=np.array(model.j_bar, dtype=float),
            minv=np.array(model.mass_matrix_inv, dtype=float),
            uj=np.array(model.uav_inertia, dtype=float),
            ujinv=np.array(model.uav_inertia_inv, dtype=float),
            kr=np.array([lp.torque_gains[0] for lp in loops], dtype=float),
            kw=np.array([lp.torque_gains[1] for lp in loops], dtype=float),
            arm=np.array([lp.uav.rotor.arm_length for lp in loops], dtype=float),
            km=np.array([lp.uav.rotor.moment_constant for lp in loops], dtype=float),
            fmax=np.array([lp.f_max for lp in loops], dtype=float),
            kf=np.array([t[0] for t in table], dtype=float),
            wmax=np.array([t[1] for t in table], dtype=float),
            up=np.array([t[2] for t in table], dtype=float),
            down=np.array([t[3] for t in table], dtype=float),
        )

    def run(
        self,
        x: np.ndarray,
        u: np.ndarray,
        ws: np.ndarray,
        tg: np.ndarray,
        n_steps: int,
        dt: float,
        eff: np.ndarray,
    ) -> bool:
        """:func:`analytic_period` with these constants; ``eff`` (N, 4) rotor thrust fractions."""
        return bool(
            analytic_period(
                x, u, ws, tg, n_steps, dt, self.s, self.mt, self.g, self.cc, self.jb, self.minv, self.uj,
                self.ujinv, self.kr, self.kw, self.arm, self.km, self.fmax, self.kf, self.wmax, self.up,
                self.down, eff,
            )
        )  # fmt: skip


@njit(cache=True, inline="always")
def _qmul(aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float,
          bz: float) -> tuple[float, float, float, float]:  # fmt: skip
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


@njit(cache=True)
def mujoco_wrench(qpos: np.ndarray, qvel: np.ndarray, ws: np.ndarray, tg: np.ndarray, xfrc: np.ndarray,
                  body: np.ndarray, s: np.ndarray, wx: float, wy: float, wz: float, drag: bool,
                  cd: np.ndarray, cm: np.ndarray, uj: np.ndarray, kr: np.ndarray, kw: np.ndarray,
                  arm: np.ndarray, km: np.ndarray, fmax: np.ndarray, kf: np.ndarray, wmax: np.ndarray,
                  up: np.ndarray, down: np.ndarray, eff: np.ndarray) -> None:  # fmt: skip
    """One physics step's UAV wrenches into MuJoCo's ``xfrc`` (world, at each UAV CoM); rotors advance.

    The same equations as the Python loop of :meth:`MuJoCoBackend.step` (autopilot, "+"
    mixing, rotor wrench of the current speeds, RotorS drag in the rotor plane, lag),
    reading the state straight from ``qpos``/``qvel``.
    """
    n = ws.shape[0]
    q0w, q0x, q0y, q0z = qpos[3], qpos[4], qpos[5], qpos[6]
    vx0, vy0, vz0 = qvel[0], qvel[1], qvel[2]
    p0, q0, w0z = qvel[3], qvel[4], qvel[5]
    r0 = _quat(q0w, q0x, q0y, q0z)
    x = np.empty(7)
    cmd = np.empty(4)
    for k in range(n):
        o = 7 + 4 * k
        rw, rx, ry, rz = qpos[o], qpos[o + 1], qpos[o + 2], qpos[o + 3]
        qi = _qmul(q0w, q0x, q0y, q0z, rw, rx, ry, rz)
        rr = _quat(rw, rx, ry, rz)
        wcx = rr[0] * p0 + rr[3] * q0 + rr[6] * w0z
        wcy = rr[1] * p0 + rr[4] * q0 + rr[7] * w0z
        wcz = rr[2] * p0 + rr[5] * q0 + rr[8] * w0z
        v = 6 + 3 * k
        x[0], x[1], x[2], x[3] = qi[0], qi[1], qi[2], qi[3]
        x[4], x[5], x[6] = qvel[v] + wcx, qvel[v + 1] + wcy, qvel[v + 2] + wcz
        _rotor_thrusts_to(x, tg[k], uj[k], kr[k], kw[k], arm[k], km[k], fmax[k], cmd)
        w = ws[k]
        kfk = kf[k]
        e = eff[k]
        f0, f1 = e[0] * (kfk * w[0] * w[0]), e[1] * (kfk * w[1] * w[1])
        f2, f3 = e[2] * (kfk * w[2] * w[2]), e[3] * (kfk * w[3] * w[3])
        thrust = f0 + f1 + f2 + f3
        tbx, tby, tbz = arm[k] * (f1 - f3), arm[k] * (f2 - f0), km[k] * (f0 - f1 + f2 - f3)
        r = _quat(x[0], x[1], x[2], x[3])
        b3x, b3y, b3z = r[2], r[5], r[8]
        fx, fy, fz = thrust * b3x, thrust * b3y, thrust * b3z
        twx = r[0] * tbx + r[1] * tby + r[2] * tbz
        twy = r[3] * tbx + r[4] * tby + r[5] * tbz
        twz = r[6] * tbx + r[7] * tby + r[8] * tbz
        if drag:
            sx, sy, sz = s[k, 0], s[k, 1], s[k, 2]
            cx, cy, cz = q0 * sz - w0z * sy, w0z * sx - p0 * sz, p0 * sy - q0 * sx
            ux = vx0 + r0[0] * cx + r0[1] * cy + r0[2] * cz - wx
            uy = vy0 + r0[3] * cx + r0[4] * cy + r0[5] * cz - wy
            uz = vz0 + r0[6] * cx + r0[7] * cy + r0[8] * cz - wz
            along = ux * b3x + uy * b3y + uz * b3z
            px, py, pz = ux - along * b3x, uy - along * b3y, uz - along * b3z
            spin = abs(w[0]) + abs(w[1]) + abs(w[2]) + abs(w[3])
            cdk = spin * cd[k]
            cmk = spin * cm[k]
            fx, fy, fz = fx - cdk * px, fy - cdk * py, fz - cdk * pz
            twx, twy, twz = twx - cmk * px, twy - cmk * py, twz - cmk * pz
        b = body[k]
        xfrc[b, 0], xfrc[b, 1], xfrc[b, 2] = fx, fy, fz
        xfrc[b, 3], xfrc[b, 4], xfrc[b, 5] = twx, twy, twz
        for j in range(4):
            fj = cmd[j]
            target = math.sqrt(fj / kfk) if fj > 0.0 else 0.0
            if target > wmax[k]:
                target = wmax[k]
            wj = w[j]
            w[j] = wj + (target - wj) * (up[k] if target > wj else down[k])


@njit(cache=True)
def air_drag(qpos: np.ndarray, qvel: np.ndarray, xfrc: np.ndarray, payload: int, body: np.ndarray,
             rho: np.ndarray, s: np.ndarray, com: np.ndarray, wx: float, wy: float, wz: float,
             density: float, cda_frame: np.ndarray, cda_rod: float, cda_uav: float) -> None:  # fmt: skip
    """Quadratic drag ``-1/2 density CdA |u| u`` of the air-relative velocity ``u``, into ``xfrc``.

    Writes the payload's row (world force and torque about its CoM, from the frame's drag
    per body axis at the body origin and each rod's cross-flow drag at its midpoint; the
    rods are rigid with the payload) and adds each UAV frame's drag to its row's force.
    ``rho``, ``s`` (n, 3): attachments and UAV CoMs, ``com`` (3,): the payload CoM, all in
    the payload body frame from the body origin (m); ``qvel[0:3]`` is the origin's world
    velocity (MuJoCo's free joint). Plain Python when numba is missing.
    """
    r0 = _quat(qpos[3], qpos[4], qpos[5], qpos[6])
    vx, vy, vz = qvel[0] - wx, qvel[1] - wy, qvel[2] - wz
    p, q, w = qvel[3], qvel[4], qvel[5]
    h = 0.5 * density
    # the frame, per body axis, at the origin
    ub0 = r0[0] * vx + r0[3] * vy + r0[6] * vz
    ub1 = r0[1] * vx + r0[4] * vy + r0[7] * vz
    ub2 = r0[2] * vx + r0[5] * vy + r0[8] * vz
    speed = math.sqrt(ub0 * ub0 + ub1 * ub1 + ub2 * ub2)
    fb0, fb1, fb2 = (
        -h * cda_frame[0] * speed * ub0,
        -h * cda_frame[1] * speed * ub1,
        -h * cda_frame[2] * speed * ub2,
    )
    # body-frame force and torque about the CoM, rotated to world at the end
    tx, ty, tz = -com[1] * fb2 + com[2] * fb1, -com[2] * fb0 + com[0] * fb2, -com[0] * fb1 + com[1] * fb0
    fx, fy, fz = fb0, fb1, fb2
    for k in range(rho.shape[0]):
        # rod midpoint (body) and its air-relative velocity (body)
        mx, my, mz = 0.5 * (rho[k, 0] + s[k, 0]), 0.5 * (rho[k, 1] + s[k, 1]), 0.5 * (rho[k, 2] + s[k, 2])
        dx, dy, dz = s[k, 0] - rho[k, 0], s[k, 1] - rho[k, 1], s[k, 2] - rho[k, 2]
        ln = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / ln, dy / ln, dz / ln
        ux, uy, uz = ub0 + q * mz - w * my, ub1 + w * mx - p * mz, ub2 + p * my - q * mx
        along = ux * dx + uy * dy + uz * dz
        ux, uy, uz = ux - along * dx, uy - along * dy, uz - along * dz
        cross = math.sqrt(ux * ux + uy * uy + uz * uz)
        gx, gy, gz = -h * cda_rod * cross * ux, -h * cda_rod * cross * uy, -h * cda_rod * cross * uz
        ax, ay, az = mx - com[0], my - com[1], mz - com[2]
        fx, fy, fz = fx + gx, fy + gy, fz + gz
        tx, ty, tz = tx + ay * gz - az * gy, ty + az * gx - ax * gz, tz + ax * gy - ay * gx
        # the UAV frame at its CoM (on its own body)
        sx, sy, sz = s[k, 0], s[k, 1], s[k, 2]
        ux, uy, uz = ub0 + q * sz - w * sy, ub1 + w * sx - p * sz, ub2 + p * sy - q * sx
        c = -h * cda_uav * math.sqrt(ux * ux + uy * uy + uz * uz)
        ux, uy, uz = c * ux, c * uy, c * uz
        b = body[k]
        xfrc[b, 0] += r0[0] * ux + r0[1] * uy + r0[2] * uz
        xfrc[b, 1] += r0[3] * ux + r0[4] * uy + r0[5] * uz
        xfrc[b, 2] += r0[6] * ux + r0[7] * uy + r0[8] * uz
    xfrc[payload, 0] = r0[0] * fx + r0[1] * fy + r0[2] * fz
    xfrc[payload, 1] = r0[3] * fx + r0[4] * fy + r0[5] * fz
    xfrc[payload, 2] = r0[6] * fx + r0[7] * fy + r0[8] * fz
    xfrc[payload, 3] = r0[0] * tx + r0[1] * ty + r0[2] * tz
    xfrc[payload, 4] = r0[3] * tx + r0[4] * ty + r0[5] * tz
    xfrc[payload, 5] = r0[6] * tx + r0[7] * ty + r0[8] * tz


@njit(cache=True)
def mujoco_inputs(
    qpos: np.ndarray,
    qvel: np.ndarray,
    qacc: np.ndarray,
    ws: np.ndarray,
    tg: np.ndarray,
    xfrc: np.ndarray,
    body: np.ndarray,
    s: np.ndarray,
    wind0: np.ndarray,
    gust: np.ndarray,
    noise: np.ndarray,
    j: np.ndarray,
    decay: float,
    kick: float,
    drag: bool,
    cd: np.ndarray,
    cm: np.ndarray,
    uj: np.ndarray,
    kr: np.ndarray,
    kw: np.ndarray,
    arm: np.ndarray,
    km: np.ndarray,
    fmax: np.ndarray,
    kf: np.ndarray,
    wmax: np.ndarray,
    up: np.ndarray,
    down: np.ndarray,
    eff: np.ndarray,
    body_drag: bool,
    payload: int,
    rho: np.ndarray,
    com: np.ndarray,
    density: float,
    cda_frame: np.ndarray,
    cda_rod: float,
    cda_uav: float,
    imu: np.ndarray,
) -> None:
    """Everything between two ``mj_step`` calls of the compiled MuJoCo loop, in one call.

    In order: the IMU sample of the state the last ``mj_step`` left (``imu``: sums of
    ``qacc[0:3]`` and ``qvel[3:6]``, their count, a pending flag; skipped when not pending,
    as after a :func:`imu_flush`), the gust (``gust = gust * decay + kick * noise[j[0]]``, when
    ``kick > 0``; ``j[0]`` counts on, so the arguments stay the same all period), the UAV
    wrenches (:func:`mujoco_wrench`) and the body drag
    (:func:`air_drag`) for the air velocity ``wind0 + gust``. The same arithmetic as the
    Python loop of ``MuJoCoBackend.step``, in the same order.
    """
    imu_flush(qvel, qacc, imu)
    if kick > 0.0:
        k = j[0]
        for i in range(3):
            gust[i] = gust[i] * decay + kick * noise[k, i]
        j[0] = k + 1
    wx, wy, wz = wind0[0] + gust[0], wind0[1] + gust[1], wind0[2] + gust[2]
    mujoco_wrench(
        qpos,
        qvel,
        ws,
        tg,
        xfrc,
        body,
        s,
        wx,
        wy,
        wz,
        drag,
        cd,
        cm,
        uj,
        kr,
        kw,
        arm,
        km,
        fmax,
        kf,
        wmax,
        up,
        down,
        eff,
    )
    if body_drag:
        air_drag(
            qpos, qvel, xfrc, payload, body, rho, s, com, wx, wy, wz, density, cda_frame, cda_rod, cda_uav
        )


@njit(cache=True)
def imu_flush(qvel: np.ndarray, qacc: np.ndarray, imu: np.ndarray) -> None:
    """Add the pending IMU sample (``imu[7] != 0``) to the sums: ``imu[0:3] += qacc[0:3]``,
    ``imu[3:6] += qvel[3:6]``, ``imu[6] += 1``."""
    if imu[7] != 0.0:
        imu[0] += qacc[0]
        imu[1] += qacc[1]
        imu[2] += qacc[2]
        imu[3] += qvel[3]
        imu[4] += qvel[4]
        imu[5] += qvel[5]
        imu[6] += 1.0
        imu[7] = 0.0


# One compiled call per step (numba): split, each part is typed and compiled on its own and
# called across a dispatcher boundary; kept whole on purpose (docs/architecture.md, Kernels).
@njit(cache=True)
def estimator_step(  # noqa: PLR0915
    qpos: np.ndarray,
    qvel: np.ndarray,
    imu: np.ndarray,
    c: np.ndarray,
    z: np.ndarray,
    gps: bool,
    ba: np.ndarray,
    bg: np.ndarray,
    att_err: np.ndarray,
    x: np.ndarray,
    P: np.ndarray,
    est_rot: np.ndarray,
    gyro_last: np.ndarray,
    imu_out: np.ndarray,
) -> None:
    """One step of the estimator of ``sim/sensors.py`` (``SensorSuite._estimate_step``), compiled.

    ``c`` = [dt, gravity, accel noise density, gyro noise density, accel bias tau, accel
    random walk, gyro bias tau, gyro random walk, attitude error time, attitude error sigma
    roll, pitch, yaw (rad), gyro bias residual, gps position sigma, gps velocity sigma];
    ``z`` the standard normal draws in the reference's order (accel bias, gyro bias, accel
    noise, gyro noise, attitude error; then GPS position and velocity when ``gps``).
    Updates the biases, the attitude error, the filter ``x`` (3, 3) and ``P`` (3, 3, 3), the
    attitude estimate, the rates and ``imu_out`` (specific force, rates: the reading), and
    clears the IMU sums.
    """
    dt, g = c[0], c[1]
    n = max(1.0, imu[6])
    r = _quat(qpos[3], qpos[4], qpos[5], qpos[6])
    # biases: Gauss-Markov with random walk
    decay = math.exp(-dt / c[4])
    sigma = c[5] * math.sqrt(c[4] / 2.0 * (1.0 - decay * decay))
    for i in range(3):
        ba[i] = ba[i] * decay + sigma * z[i]
    decay = math.exp(-dt / c[6])
    sigma = c[7] * math.sqrt(c[6] / 2.0 * (1.0 - decay * decay))
    for i in range(3):
        bg[i] = bg[i] * decay + sigma * z[3 + i]
    rate = 1.0 / dt
    sa, sg = c[2] * math.sqrt(rate), c[3] * math.sqrt(rate)
    m0, m1, m2 = imu[0] / n, imu[1] / n, imu[2] / n + g  # mean acceleration less gravity (world)
    acc = np.empty(3)
    gyro = np.empty(3)
    for i in range(3):
        acc[i] = (r[i] * m0 + r[3 + i] * m1 + r[6 + i] * m2) + ba[i] + sa * z[6 + i]
        gyro[i] = imu[3 + i] / n + bg[i] + sg * z[9 + i]
        imu_out[i], imu_out[3 + i] = acc[i], gyro[i]
    for i in range(7):
        imu[i] = 0.0
    # AHRS model: the true attitude with a slowly varying error; rates less the estimated bias
    decay = math.exp(-dt / c[8])
    root = math.sqrt(1.0 - decay * decay)
    for i in range(3):
        att_err[i] = att_err[i] * decay + z[12 + i] * (c[9 + i] * root)
    cr, sr = math.cos(att_err[0]), math.sin(att_err[0])
    cp, sp = math.cos(att_err[1]), math.sin(att_err[1])
    cy, sy = math.cos(att_err[2]), math.sin(att_err[2])
    e = (
        cy * cp,
        cy * sp * sr - sy * cr,
        cy * sp * cr + sy * sr,
        sy * cp,
        sy * sp * sr + cy * cr,
        sy * sp * cr - cy * sr,
        -sp,
        cp * sr,
        cp * cr,
    )
    for i in range(3):
        for k in range(3):
            est_rot[i, k] = r[3 * i] * e[k] + r[3 * i + 1] * e[3 + k] + r[3 * i + 2] * e[6 + k]
    for i in range(3):
        gyro_last[i] = gyro[i] - (1.0 - c[12]) * bg[i]
    # Kalman predict per world axis with the world specific force
    aw = np.empty(3)
    for i in range(3):
        aw[i] = est_rot[i, 0] * acc[0] + est_rot[i, 1] * acc[1] + est_rot[i, 2] * acc[2]
    aw[2] -= g
    h2 = 0.5 * dt * dt
    q_acc = (c[2] ** 2) * dt + (0.02**2) * dt  # plus attitude-error leakage
    q00, q01, q11 = q_acc * dt * dt / 4.0, q_acc * dt / 2.0, q_acc
    q22 = c[5] ** 2 * dt
    for a in range(3):
        p, v, b = x[a, 0], x[a, 1], x[a, 2]
        x[a, 0] = p + dt * v - h2 * b + aw[a] * h2
        x[a, 1] = v - dt * b + aw[a] * dt
        # P <- F P F^T + Q with F = [[1, dt, -h2], [0, 1, -dt], [0, 0, 1]]
        fp = np.empty((3, 3))
        for k in range(3):
            fp[0, k] = P[a, 0, k] + dt * P[a, 1, k] - h2 * P[a, 2, k]
            fp[1, k] = P[a, 1, k] - dt * P[a, 2, k]
            fp[2, k] = P[a, 2, k]
        for i in range(3):
            P[a, i, 0] = fp[i, 0] + dt * fp[i, 1] - h2 * fp[i, 2]
            P[a, i, 1] = fp[i, 1] - dt * fp[i, 2]
            P[a, i, 2] = fp[i, 2]
        P[a, 0, 0] += q00
        P[a, 0, 1] += q01
        P[a, 1, 0] += q01
        P[a, 1, 1] += q11
        P[a, 2, 2] += q22
    if gps:
        rp, rv = c[13] ** 2, c[14] ** 2
        for a in range(3):
            pos = qpos[a] + c[13] * z[15 + a]
            vel = qvel[a] + c[14] * z[18 + a]
            s00, s01, s10, s11 = P[a, 0, 0] + rp, P[a, 0, 1], P[a, 1, 0], P[a, 1, 1] + rv
            det = s00 * s11 - s01 * s10
            i00, i01, i10, i11 = s11 / det, -s01 / det, -s10 / det, s00 / det
            gain = np.empty((3, 2))
            for i in range(3):
                gain[i, 0] = P[a, i, 0] * i00 + P[a, i, 1] * i10
                gain[i, 1] = P[a, i, 0] * i01 + P[a, i, 1] * i11
            d0, d1 = pos - x[a, 0], vel - x[a, 1]
            for i in range(3):
                x[a, i] += gain[i, 0] * d0 + gain[i, 1] * d1
            # P <- (I - K H) P
            old = P[a].copy()
            for i in range(3):
                for j in range(3):
                    P[a, i, j] = old[i, j] - gain[i, 0] * old[0, j] - gain[i, 1] * old[1, j]


@njit(cache=True)
def mujoco_run(mj_step: int, model: int, data: int, n_steps: int, dt: float, clock: np.ndarray, period: float,
               t_last_est: float, sensing: bool, imu: np.ndarray, inputs: Any) -> int:  # fmt: skip
    """Up to ``n_steps`` physics steps, MuJoCo's own ``mj_step`` (its C function's address,
    called on the ``model``/``data`` addresses) after each :func:`mujoco_inputs` (its
    arguments, the tuple ``inputs``, the same all period; ``imu`` its last).

    ``clock[0]`` (s) advances by ``dt`` per step, as ``MuJoCoBackend.physics_step`` does.
    With ``sensing`` each step's IMU sample is marked pending, and the loop returns after the
    step at which the estimator is due (``clock - t_last_est >= period - 1e-9``), so that the
    caller runs it; the return value is the number of steps taken.
    """
    for i in range(n_steps):
        mujoco_inputs(*inputs)
        call_ptr2(mj_step, model, data)
        clock[0] += dt
        if sensing:
            imu[7] = 1.0
            if clock[0] - t_last_est >= period - 1e-9:
                return i + 1
    return n_steps


@njit(cache=True)
def mujoco_truth(qpos: np.ndarray, qvel: np.ndarray, n: int, out: np.ndarray) -> None:
    """The true state from ``qpos``/``qvel`` into ``out`` (18 + 12 n): position, rotation
    (row-major), velocity, angular velocity (body), then per UAV its rotation and body
    rates; the arithmetic of ``MuJoCoBackend.flat_state`` and ``PayloadState.from_flat``."""
    q0w, q0x, q0y, q0z = qpos[3], qpos[4], qpos[5], qpos[6]
    r0 = _quat(q0w, q0x, q0y, q0z)
    for i in range(3):
        out[i] = qpos[i]
        out[12 + i] = qvel[i]
        out[15 + i] = qvel[3 + i]
    for i in range(9):
        out[3 + i] = r0[i]
    w0x, w0y, w0z = qvel[3], qvel[4], qvel[5]
    for k in range(n):
        o = 7 + 4 * k
        rw, rx, ry, rz = qpos[o], qpos[o + 1], qpos[o + 2], qpos[o + 3]
        qi = _qmul(q0w, q0x, q0y, q0z, rw, rx, ry, rz)
        ri = _quat(qi[0], qi[1], qi[2], qi[3])
        rr = _quat(rw, rx, ry, rz)
        b = 18 + 12 * k
        for i in range(9):
            out[b + i] = ri[i]
        v = 6 + 3 * k
        out[b + 9] = qvel[v] + (rr[0] * w0x + rr[3] * w0y + rr[6] * w0z)
        out[b + 10] = qvel[v + 1] + (rr[1] * w0x + rr[4] * w0y + rr[7] * w0z)
        out[b + 11] = qvel[v + 2] + (rr[2] * w0x + rr[5] * w0y + rr[8] * w0z)


@njit(cache=True)
def uav_targets(forces: np.ndarray, yaw: np.ndarray, out: np.ndarray) -> bool:
    """Each UAV's attitude target for its world force (``InnerLoop.target``, the same
    arithmetic): ``out[k] = (fx, fy, fz, b1, b2, b3)``. False when a force or yaw is not
    finite (nothing else is meaningful then)."""
    for k in range(forces.shape[0]):
        fx, fy, fz = forces[k, 0], forces[k, 1], forces[k, 2]
        if not (math.isfinite(fx) and math.isfinite(fy) and math.isfinite(fz) and math.isfinite(yaw[k])):
            return False
        norm = math.sqrt(fx * fx + fy * fy + fz * fz)
        if norm > 1e-9:
            b3x, b3y, b3z = fx / norm, fy / norm, fz / norm
        else:
            b3x, b3y, b3z = 0.0, 0.0, 1.0
        cy, sy = math.cos(yaw[k]), math.sin(yaw[k])
        b2x, b2y, b2z = -b3z * sy, b3z * cy, b3x * sy - b3y * cy
        n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        if n2 < 1e-9:
            cy, sy = -sy, cy
            b2x, b2y, b2z = -b3z * sy, b3z * cy, b3x * sy - b3y * cy
            n2 = math.sqrt(b2x * b2x + b2y * b2y + b2z * b2z)
        b2x, b2y, b2z = b2x / n2, b2y / n2, b2z / n2
        b1x, b1y, b1z = b2y * b3z - b2z * b3y, b2z * b3x - b2x * b3z, b2x * b3y - b2y * b3x
        o = out[k]
        o[0], o[1], o[2], o[3], o[4], o[5] = fx, fy, fz, b1x, b1y, b1z
        o[6], o[7], o[8], o[9], o[10], o[11] = b2x, b2y, b2z, b3x, b3y, b3z
    return True
