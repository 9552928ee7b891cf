"""The 50 Hz control path compiled with numba (:mod:`payloadstl.jit`): the force QP's per-step
set-up and read-out, and the 6-DOF allocation.

:meth:`payloadstl.control.force_qp.ForceQP.solve` writes the QP of one 50 Hz step with
numpy (the readable reference, :meth:`ForceQP._setup_reference`); :func:`force_setup` writes
the same matrices and bounds, in place, on plain arrays in one call (about forty small numpy
operations otherwise), and :func:`force_readout` the acceleration of the forces chosen and the
counts of UAVs at their limits. Results agree with the reference to rounding
(``tests/control/test_force_qp.py``). :func:`force_step` is the step the QP takes by default:
the same set-up, then the problem rewritten as a least-distance problem with a constant
Hessian and solved by daqp's C API from the kernel (:mod:`payloadstl.control.daqp_c`), then
the read-out: one call; its solution equals ``daqp.Model``'s on the world QP to 2e-6 N.
:func:`six_dof_forces` is
:meth:`payloadstl.control.allocation.SixDofAllocation.forces_reference` on arrays. Without
numba these are plain Python (slow): the callers then use the references.

Layout (``ForceQP``): variables ``[F (3N), s, s_k (ns), s_T]``; rows ``[mission, safety (ns),
trust region (6: upper, lower per axis), cones (faces N)]``; ``bl, bu`` hold the variable
bounds first, then the rows'.
"""

from __future__ import annotations

import math

import numpy as np

from payloadstl.control.daqp_c import UPDATE_D, UPDATE_M
from payloadstl.jit import call_int_ptr2, call_ptr2, njit
from payloadstl.model.payload import PayloadModel

#: Modules whose code or constants this module's cached kernels bake in (payloadstl.jit.sources_digest).
CALLEE_MODULES = ("payloadstl.control.daqp_c", "payloadstl.jit")
CALLEES_DIGEST = "db268b3c64d7f6d6"

#: ``inp`` of :func:`force_setup`: d (3), v_nom (3), grad b (3), rhs, active (1 or 0).
INPUT_SIZE = 11
#: ``model`` of :func:`force_setup` and :func:`six_dof_forces`: m_T, g, c (3), Jbar row-major (9)
#: (the constants of PayloadModel.b0_terms; :func:`model_constants`).
MODEL_SIZE = 14


def model_constants(model: PayloadModel) -> np.ndarray:
    """The payload model's constants as the kernels read them (:data:`MODEL_SIZE` floats)."""
    jb = np.asarray(model.j_bar, dtype=float).reshape(-1)
    return np.array([model.m_total, model.params.gravity, *model.c, *jb], dtype=float)


#: ``consts``: k1, k2, force step, turn per newton, min lift, trust half-width, w_t, eps, rho_att, BIG.
CONST_SIZE = 10


@njit(cache=True, inline="always")
def _b0(r20: float, r21: float, r22: float, p_: float, q_: float, r_: float, model: np.ndarray) -> np.ndarray:
    """``b0`` of ``M [a; w'] = b0 + B ubar`` (PayloadModel.b0_terms) from R0's bottom row and the rates."""
    mt, grav = model[0], model[1]
    cx, cy, cz = model[2], model[3], model[4]
    gbx, gby, gbz = -grav * r20, -grav * r21, -grav * r22
    ucx, ucy, ucz = q_ * cz - r_ * cy, r_ * cx - p_ * cz, p_ * cy - q_ * cx
    jx = model[5] * p_ + model[6] * q_ + model[7] * r_
    jy = model[8] * p_ + model[9] * q_ + model[10] * r_
    jz = model[11] * p_ + model[12] * q_ + model[13] * r_
    b0 = np.empty(6)
    b0[0] = mt * (gbx - (q_ * ucz - r_ * ucy))
    b0[1] = mt * (gby - (r_ * ucx - p_ * ucz))
    b0[2] = mt * (gbz - (p_ * ucy - q_ * ucx))
    b0[3] = mt * (cy * gbz - cz * gby) - (q_ * jz - r_ * jy)
    b0[4] = mt * (cz * gbx - cx * gbz) - (r_ * jx - p_ * jz)
    b0[5] = mt * (cx * gby - cy * gbx) - (p_ * jy - q_ * jx)
    return b0


# One compiled call per step (numba): split, each part is typed and compiled on its own and
# called across a dispatcher boundary; kept whole on purpose (docs/architecture.md, Kernels).
@njit(cache=True)
def force_setup(  # noqa: PLR0915
    rot: np.ndarray,
    omega: np.ndarray,
    pos: np.ndarray,
    vel: np.ndarray,
    model: np.ndarray,
    inp: np.ndarray,
    fr: np.ndarray,
    prev: np.ndarray,
    consts: np.ndarray,
    g3: np.ndarray,
    minv: np.ndarray,
    normals: np.ndarray,
    offsets: np.ndarray,
    cone: np.ndarray,
    static: np.ndarray,
    a: np.ndarray,
    h: np.ndarray,
    f: np.ndarray,
    bl: np.ndarray,
    bu: np.ndarray,
    work: np.ndarray,
    with_h: bool = True,
) -> bool:
    """Fill ``a, h, f, bl, bu`` for one step; True when ``fr`` keeps every limit and row (no solve).

    ``with_h`` False leaves ``h`` as it is (the least-distance form, :func:`force_step`, has
    its constant Hessian and reads only ``f``).

    ``fr, prev`` (N, 3) the allocation's and the previous forces (N); ``g3`` (6, N, 3) the
    blocks of ``M^-1 B``; ``static`` (2, N, 3) the static lower and upper force bounds;
    ``work`` (3 + 6 + 6 N, ...) receives ``c_t + d`` (row 0, first 3), ``A_t`` (rows 1-3) and the
    step's force bounds ``lo, hi`` and rate (rows 4, 5, 6, as N x 3 flattened).
    """
    n = fr.shape[0]
    nf = 3 * n
    ns = normals.shape[0]
    nv = nf + 1 + ns + 1
    k1, k2, step, turn, min_lift = consts[0], consts[1], consts[2], consts[3], consts[4]
    box, wt, eps, rho, big = consts[5], consts[6], consts[7], consts[8], consts[9]
    turn_thrust = consts[10]
    r = rot.ravel()
    b0 = _b0(r[6], r[7], r[8], omega[0], omega[1], omega[2], model)
    # c = M^-1 b0; c_t = R0 c[:3] + d
    c = np.zeros(6)
    for i in range(6):
        acc = 0.0
        for j in range(6):
            acc += minv[i, j] * b0[j]
        c[i] = acc
    ctd = work[0, 0:3]
    for p in range(3):
        ctd[p] = r[3 * p] * c[0] + r[3 * p + 1] * c[1] + r[3 * p + 2] * c[2] + inp[p]
    # g = G blkdiag(R0^T): g[k, i, j] = sum_m g3[k, i, m] R[j, m]; A_t = R0 g[:3], A_r = g[3:]
    g = np.empty((6, nf))
    for k in range(6):
        for i in range(n):
            for j in range(3):
                rj = 3 * j
                g[k, 3 * i + j] = g3[k, i, 0] * r[rj] + g3[k, i, 1] * r[rj + 1] + g3[k, i, 2] * r[rj + 2]
    at = work[1:4, 0:nf]
    for p in range(3):
        for col in range(nf):
            at[p, col] = r[3 * p] * g[0, col] + r[3 * p + 1] * g[1, col] + r[3 * p + 2] * g[2, col]
    vn0, vn1, vn2 = inp[3], inp[4], inp[5]
    # mission row
    if inp[10] > 0.5:
        gx, gy, gz = inp[6], inp[7], inp[8]
        for col in range(nf):
            a[0, col] = gx * at[0, col] + gy * at[1, col] + gz * at[2, col]
        bl[nv] = inp[9] - (gx * ctd[0] + gy * ctd[1] + gz * ctd[2])
    else:
        for col in range(nf):
            a[0, col] = 0.0
        bl[nv] = -big
    # safety rows: -n . (A_t F + c_t + d) + s_k >= n . ((k1 + k2) v) - k1 k2 h ... (see ForceQP)
    for k in range(ns):
        nx, ny, nz = normals[k, 0], normals[k, 1], normals[k, 2]
        for col in range(nf):
            a[1 + k, col] = -(nx * at[0, col] + ny * at[1, col] + nz * at[2, col])
        hval = offsets[k] - (nx * pos[0] + ny * pos[1] + nz * pos[2])
        vrow = (k1 + k2) * (nx * vel[0] + ny * vel[1] + nz * vel[2])
        bl[nv + 1 + k] = nx * ctd[0] + ny * ctd[1] + nz * ctd[2] + vrow - k1 * k2 * hval
    # bounds: thrust interval, rate, turn rate
    lo = work[4, 0:nf]
    hi = work[5, 0:nf]
    rate = work[6, 0:nf]
    for i in range(n):
        ft = max(prev[i, 2], min_lift)  # force_qp.turn_force
        if turn_thrust > 0.0 and ft < turn_thrust:
            ft = ft * ft / turn_thrust
        tr = min(step, turn * ft)
        for j in range(3):
            q = 3 * i + j
            rq = step if j == 2 else tr
            rate[q] = rq
            lo_q = max(prev[i, j] - rq, static[0, i, j])
            hi_q = min(prev[i, j] + rq, static[1, i, j])
            if lo_q > hi_q:  # the previous force outside the static limits: static bounds only
                lo_q, hi_q = static[0, i, j], static[1, i, j]
            lo[q], hi[q] = lo_q, hi_q
            bl[q], bu[q] = lo_q, hi_q
    # the exact allocation, when it keeps every limit and meets every row, is the optimum
    ok = True
    for i in range(n):
        for j in range(3):
            q = 3 * i + j
            if fr[i, j] < lo[q] - 1e-12 or fr[i, j] > hi[q] + 1e-12:
                ok = False
        for face in range(cone.shape[0]):
            if fr[i, 0] * cone[face, 0] + fr[i, 1] * cone[face, 1] + fr[i, 2] * cone[face, 2] > 1e-12:
                ok = False
    if ok:
        for row in range(1 + ns):
            val = 0.0
            for i in range(n):
                for j in range(3):
                    val += a[row, 3 * i + j] * fr[i, j]
            if not val >= bl[nv + row] - 1e-12:  # a NaN row is not met
                ok = False
    if ok:
        for p in range(3):
            val = ctd[p] - inp[3 + p]
            for i in range(n):
                for j in range(3):
                    val += at[p, 3 * i + j] * fr[i, j]
            if not abs(val) <= box:
                ok = False
    if ok:
        return True
    # cost: H = 2 (w_t A_t^T A_t + rho A_r^T A_r + eps I), f = -2 w_t A_t^T (v_nom - c_t - d)
    # - 2 (rho A_r^T A_r + eps I) F_ref (the attitude target is A_r F_ref)
    rel0, rel1, rel2 = vn0 - ctd[0], vn1 - ctd[1], vn2 - ctd[2]
    for p in range(nf):
        f[p] = -2.0 * wt * (at[0, p] * rel0 + at[1, p] * rel1 + at[2, p] * rel2)
    if not with_h:  # f -= (2 rho A_r^T A_r + 2 eps I) F_ref, H not formed
        wx = wy = wz = 0.0
        for q in range(nf):
            fq = fr[q // 3, q % 3]
            wx += g[3, q] * fq
            wy += g[4, q] * fq
            wz += g[5, q] * fq
        for p in range(nf):
            f[p] -= 2.0 * rho * (g[3, p] * wx + g[4, p] * wy + g[5, p] * wz) + 2.0 * eps * fr[p // 3, p % 3]
    for p in range(nf if with_h else 0):
        for q in range(p, nf):
            att = 2.0 * rho * (g[3, p] * g[3, q] + g[4, p] * g[4, q] + g[5, p] * g[5, q])
            if p == q:
                att += 2.0 * eps
            val = att + 2.0 * wt * (at[0, p] * at[0, q] + at[1, p] * at[1, q] + at[2, p] * at[2, q])
            h[p, q] = val
            h[q, p] = val
            f[p] -= att * fr[q // 3, q % 3]
            if q != p:
                f[q] -= att * fr[p // 3, p % 3]
    # trust region: |A_t F + c_t + d - v_nom| <= T per axis, rows b0 + 2k (upper) and b0 + 2k + 1
    b0 = 1 + ns
    rel = (rel0, rel1, rel2)
    for k in range(3):
        for col in range(nf):
            a[b0 + 2 * k, col] = at[k, col]
            a[b0 + 2 * k + 1, col] = at[k, col]
        bu[nv + b0 + 2 * k] = rel[k] + box
        bl[nv + b0 + 2 * k + 1] = rel[k] - box
    return False


@njit(cache=True)
def force_readout(
    x: np.ndarray, prev: np.ndarray, cone: np.ndarray, zmax: np.ndarray, min_lift: float, work: np.ndarray
) -> tuple[float, float, float, int, int, int]:
    """``(r0'' (3, world m/s^2), at_rate, at_cone, at_thrust)`` of the forces ``x[:3N]``.

    ``work`` as :func:`force_setup` left it (``c_t + d``, ``A_t``, the step's rate).
    """
    n = prev.shape[0]
    nf = 3 * n
    acc = np.zeros(3)
    for p in range(3):
        val = work[0, p]
        for col in range(nf):
            val += work[1 + p, col] * x[col]
        acc[p] = val
    tol = 1e-6
    at_rate = 0
    at_cone = 0
    at_thrust = 0
    for i in range(n):
        hit = False
        for j in range(3):
            if abs(x[3 * i + j] - prev[i, j]) >= work[6, 3 * i + j] - tol:
                hit = True
        at_rate += 1 if hit else 0
        on = False
        for face in range(cone.shape[0]):
            if x[3 * i] * cone[face, 0] + x[3 * i + 1] * cone[face, 1] + x[3 * i + 2] * cone[face, 2] >= -tol:
                on = True
        at_cone += 1 if on else 0
        fz = x[3 * i + 2]
        at_thrust += 1 if (fz <= min_lift + tol or fz >= zmax[i] - tol) else 0
    return acc[0], acc[1], acc[2], at_rate, at_cone, at_thrust


@njit(cache=True)
def six_dof_forces(
    rot: np.ndarray,
    omega: np.ndarray,
    v: np.ndarray,
    rref: np.ndarray,
    mass: np.ndarray,
    model: np.ndarray,
    bpinv: np.ndarray,
    kp: float,
    kd: float,
    out: np.ndarray,
) -> None:
    """UAV forces (world N, (N, 3) into ``out``) for the payload acceleration ``v`` (world m/s^2):
    ``model`` as for :func:`force_setup`;
    ``pinv(B) (M [R0^T v; w'_des] - b0)`` rotated to the world, with the attitude PD
    ``w'_des = -kp vee(Rref^T R0 - R0^T Rref) / 2 - kd omega`` (allocation.SixDofAllocation)."""
    # m = Rref^T R0 (only the needed entries)
    m01 = rref[0, 0] * rot[0, 1] + rref[1, 0] * rot[1, 1] + rref[2, 0] * rot[2, 1]
    m02 = rref[0, 0] * rot[0, 2] + rref[1, 0] * rot[1, 2] + rref[2, 0] * rot[2, 2]
    m10 = rref[0, 1] * rot[0, 0] + rref[1, 1] * rot[1, 0] + rref[2, 1] * rot[2, 0]
    m12 = rref[0, 1] * rot[0, 2] + rref[1, 1] * rot[1, 2] + rref[2, 1] * rot[2, 2]
    m20 = rref[0, 2] * rot[0, 0] + rref[1, 2] * rot[1, 0] + rref[2, 2] * rot[2, 0]
    m21 = rref[0, 2] * rot[0, 1] + rref[1, 2] * rot[1, 1] + rref[2, 2] * rot[2, 1]
    a = np.empty(6)
    a[3] = -kp * 0.5 * (m21 - m12) - kd * omega[0]
    a[4] = -kp * 0.5 * (m02 - m20) - kd * omega[1]
    a[5] = -kp * 0.5 * (m10 - m01) - kd * omega[2]
    for i in range(3):
        a[i] = rot[0, i] * v[0] + rot[1, i] * v[1] + rot[2, i] * v[2]
    b0 = _b0(rot[2, 0], rot[2, 1], rot[2, 2], omega[0], omega[1], omega[2], model)
    rhs = np.empty(6)
    for k in range(6):
        acc = 0.0
        for j in range(6):
            acc += mass[k, j] * a[j]
        rhs[k] = acc - b0[k]
    n = out.shape[0]
    for i in range(n):
        u0 = u1 = u2 = 0.0
        for k in range(6):
            u0 += bpinv[3 * i, k] * rhs[k]
            u1 += bpinv[3 * i + 1, k] * rhs[k]
            u2 += bpinv[3 * i + 2, k] * rhs[k]
        for p in range(3):
            out[i, p] = u0 * rot[p, 0] + u1 * rot[p, 1] + u2 * rot[p, 2]


#: The exit flag :func:`force_step` reports for a non-finite state, row or bound (daqp's own
#: flags are -1 .. -8 and 1, 2).
NONFINITE_FLAG = -50.0

#: ``out`` of :func:`force_step`: r0'' (3), at_rate, at_cone, at_thrust, daqp's exit flag,
#: the mission row's slack (>= 0), the largest safety slack (>= 0), 1 if the solution is finite.
OUT_SIZE = 10


# One compiled call per step (numba): split, each part is typed and compiled on its own and
# called across a dispatcher boundary; kept whole on purpose (docs/architecture.md, Kernels).
@njit(cache=True)
def force_step(  # noqa: PLR0915
    addr: np.ndarray, res_i32: np.ndarray, exit_index: int,
    rot: np.ndarray, omega: np.ndarray, pos: np.ndarray, vel: np.ndarray, model: np.ndarray,
    inp: np.ndarray, fr: np.ndarray, prev: np.ndarray, consts: np.ndarray, g3: np.ndarray,
    minv: np.ndarray, normals: np.ndarray, offsets: np.ndarray, cone: np.ndarray, static: np.ndarray,
    a: np.ndarray, h: np.ndarray, f: np.ndarray, bl: np.ndarray, bu: np.ndarray, work: np.ndarray,
    ldp: np.ndarray, lm: np.ndarray, lb: np.ndarray, z: np.ndarray, x: np.ndarray, zmax: np.ndarray,
    out: np.ndarray,
) -> int:  # fmt: skip
    """One force-QP step as a least-distance problem solved by daqp's C API (:mod:`.daqp_c`).

    :func:`force_setup` writes the QP in world coordinates; when the allocation is not exact
    its problem is rewritten in variables with a constant Hessian, ``F_i = R0 u_i`` (payload
    axes: ``H_F = Rb H0 Rb^T`` with ``Rb = blkdiag(R0)``) and the slacks scaled, then shifted to
    the unconstrained optimum: ``x = x0 + T z`` with ``T = blkdiag(Rb W, diag(1/sqrt h))``,
    ``W = chol(H0)^-1`` (upper), ``x0 = -H^-1 f``, so that the cost is ``1/2 |z|^2``. The
    slacks' bounds stay simple bounds (``z[:ms]``); the force bounds become rows. daqp forms
    no factorisation (``H`` and ``f`` are NULL): only ``M`` is new each step.

    ``addr`` = (workspace, problem, result, set up: 1/0, the addresses of ``daqp_update_ldp``
    and ``daqp_solve``); ``ldp`` (2 nf + 7, nv) the
    constants: ``W`` (rows 0..nf-1), sqrt h (row nf + 3), s0 = -f/h (row nf + 4) of the slacks,
    and the step's ``Q = Rb W`` (rows nf + 5 .. 2 nf + 4), ``Q^T f`` and ``x0`` (the two after);
    every LDP row is a combination of ``Q``'s rows (a cone or bound row of one UAV's three);
    ``lm`` (m_rows + nf, ms + nf) the LDP's rows, ``lb`` (2, ms + m_rows + nf) its upper, lower
    bounds; ``z`` daqp's solution; ``x`` (nv) receives the QP's, world, ``out`` the read-out.

    Returns 0 when the allocation's forces are the optimum (``x[:nf]`` = them, no solve),
    1 when daqp solved (its exit flag in ``out[6]``), 2 when the LDP is written but daqp is
    not set up yet (the caller sets it up and calls :func:`ldp_solution`).
    """
    n = fr.shape[0]
    nf = 3 * n
    shortcut = force_setup(rot, omega, pos, vel, model, inp, fr, prev, consts, g3, minv, normals, offsets,
                           cone, static, a, h, f, bl, bu, work, False)  # fmt: skip
    finite = True  # a non-finite state, row or bound is a failed step (counted), never "met"
    for p in range(3):
        if not (math.isfinite(pos[p]) and math.isfinite(vel[p]) and math.isfinite(inp[p])):
            finite = False
    for p in range(6, 10):
        if not math.isfinite(inp[p]):
            finite = False
    for k in range(offsets.shape[0]):
        if not math.isfinite(offsets[k]):
            finite = False
    if not finite:
        out[6] = NONFINITE_FLAG
        out[9] = 0.0
        return 1
    if shortcut:
        for i in range(n):
            for j in range(3):
                x[3 * i + j] = fr[i, j]
        for j in range(nf, x.size):
            x[j] = 0.0
        out[6] = 1.0
        _readout_into(x, prev, cone, zmax, consts[4], work, out)
        return 0
    ms = x.size - nf
    m_rows = a.shape[0]
    nv = x.size
    big = consts[9]
    w = ldp[0:nf, 0:nf]
    sq = ldp[nf + 3, 0:ms]
    s0 = ldp[nf + 4, 0:ms]
    tq = ldp[nf + 5 : 2 * nf + 5, 0:nf]
    y = ldp[2 * nf + 5, 0:nf]
    x0 = ldp[2 * nf + 6, 0:nv]
    # T's force block Q = Rb W: Q[3i+p, c] = sum_m R0[p, m] W[3i+m, c], zero left of UAV i's block
    for i in range(n):
        for p in range(3):
            qi = 3 * i + p
            for c in range(3 * i):
                tq[qi, c] = 0.0
            r0, r1, r2 = rot[p, 0], rot[p, 1], rot[p, 2]
            for c in range(3 * i, nf):
                tq[qi, c] = r0 * w[3 * i, c] + r1 * w[3 * i + 1, c] + r2 * w[3 * i + 2, c]
    # x0: F0 = -Q Q^T f_F (H_F^-1 = Rb W W^T Rb^T), slacks s0
    for c in range(nf):
        y[c] = 0.0
    for k in range(nf):
        fk = f[k]
        for c in range(3 * (k // 3), nf):
            y[c] += fk * tq[k, c]
    for k in range(nf):
        val = 0.0
        for c in range(3 * (k // 3), nf):
            val += tq[k, c] * y[c]
        x0[k] = -val
    for j in range(ms):
        x0[nf + j] = s0[j]
    # simple bounds: the slacks s >= 0, z_j >= -sqrt(h_j) s0_j
    for j in range(ms):
        lb[0, j] = big
        lb[1, j] = -sq[j] * s0[j]
    # the rows: (a_F Q, a_s / sqrt h); a cone row touches one UAV's three forces (2-D indexing
    # throughout: a row view costs numba a reference count each)
    faces = cone.shape[0]
    cone0 = m_rows - faces * n
    for r in range(m_rows):
        if r < cone0:
            for c in range(ms, ms + nf):
                lm[r, c] = 0.0
            off = 0.0
            for k in range(nf):
                ak = a[r, k]
                if ak == 0.0:
                    continue
                off += ak * x0[k]
                for c in range(3 * (k // 3), nf):
                    lm[r, ms + c] += ak * tq[k, c]
        else:
            b = 3 * ((r - cone0) // faces)
            c0, c1, c2 = a[r, b], a[r, b + 1], a[r, b + 2]
            for c in range(b):
                lm[r, ms + c] = 0.0
            for c in range(b, nf):
                lm[r, ms + c] = c0 * tq[b, c] + c1 * tq[b + 1, c] + c2 * tq[b + 2, c]
            off = c0 * x0[b] + c1 * x0[b + 1] + c2 * x0[b + 2]
        for j in range(ms):
            cj = a[r, nf + j]
            lm[r, j] = cj / sq[j]
            off += cj * s0[j]
        hi_r, lo_r = bu[nv + r], bl[nv + r]
        lb[0, ms + r] = hi_r if hi_r >= big else hi_r - off
        lb[1, ms + r] = lo_r if lo_r <= -big else lo_r - off
    # the force bounds, rows e_q . F = Q[q] z_F
    lo = work[4, 0:nf]
    hi = work[5, 0:nf]
    for q in range(nf):
        for j in range(ms):
            lm[m_rows + q, j] = 0.0
        for c in range(nf):
            lm[m_rows + q, ms + c] = tq[q, c]
        lb[0, ms + m_rows + q] = hi[q] - x0[q]
        lb[1, ms + m_rows + q] = lo[q] - x0[q]
    # keep x0 for the solution
    for j in range(nv):
        x[j] = x0[j]
    if addr[3] == 0:
        return 2
    flag = call_int_ptr2(addr[4], UPDATE_M | UPDATE_D, addr[0], addr[1])
    if flag < 0:
        out[6] = float(flag)
        return 1
    call_ptr2(addr[5], addr[2], addr[0])
    out[6] = float(res_i32[exit_index])
    ldp_solution(ldp, z, x)
    _readout_into(x, prev, cone, zmax, consts[4], work, out)
    finite = True
    for j in range(nv):
        if not np.isfinite(x[j]):
            finite = False
    out[9] = 1.0 if finite else 0.0
    out[7] = max(0.0, x[nf])
    s_safe = 0.0
    for k in range(normals.shape[0]):
        s_safe = max(s_safe, x[nf + 1 + k])
    out[8] = s_safe
    return 1


@njit(cache=True)
def ldp_solution(ldp: np.ndarray, z: np.ndarray, x: np.ndarray) -> None:
    """``x = x0 + T z`` (:func:`force_step`, which left ``T``'s force block ``Q`` in ``ldp``):
    ``x`` holds ``x0`` on entry, the QP's solution (world forces, then the slacks) on return."""
    nf = (ldp.shape[0] - 7) // 2
    ms = x.size - nf
    tq = ldp[nf + 5 : 2 * nf + 5, 0:nf]
    for j in range(ms):
        x[nf + j] += z[j] / ldp[nf + 3, j]
    for q in range(nf):
        val = 0.0
        for c in range(3 * (q // 3), nf):
            val += tq[q, c] * z[ms + c]
        x[q] += val


@njit(cache=True, inline="always")
def _readout_into(x: np.ndarray, prev: np.ndarray, cone: np.ndarray, zmax: np.ndarray, min_lift: float,
                  work: np.ndarray, out: np.ndarray) -> None:  # fmt: skip
    ax, ay, az, at_rate, at_cone, at_thrust = force_readout(x, prev, cone, zmax, min_lift, work)
    out[0], out[1], out[2] = ax, ay, az
    out[3], out[4], out[5] = at_rate, at_cone, at_thrust
