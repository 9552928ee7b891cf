"""The whole force-QP controller step in one compiled call (numba, :mod:`payloadstl.jit`).

:meth:`payloadstl.control.mission.MissionController._step_forces` is the readable step: the
barrier, the nominal (or recovery) with its circulation around obstacles, the disturbance
observer, the 6-DOF allocation, the HOCBF row, the force QP, the lean and tilt of the
attitude reference, each a compiled call or a few lines of Python between them. Here the same
equations, in the same order, run in one kernel, :func:`mission_step`: Python only calls it
and builds the record (docs/controller.md, "Speed").

Every array the kernel reads or writes lives in one float64 *arena*, each as a view
(:class:`Arena`), so that numba unboxes a dozen arguments rather than fifty (about 55 ns each
here). The kernel has its own daqp workspace over its arena's least-distance arrays; the
controller's state (previous forces, observer, recovery clock) lives in the arena while the
step is fused and goes back to the controller's attributes when it is not
(:meth:`FusedStep.export_state`). The allocation's lean is its own array, shared.

Used when every part is one this module knows: a compiled :class:`ForceQP` in its
least-distance form, a compiled barrier, the ``pd``, ``damped`` or ``zero`` nominal, the
``linear`` or ``square`` class-K function and a compiled :class:`SixDofAllocation`; anything
else (a user's own nominal, term kind, allocation) keeps the readable step. The two agree to
rounding over whole flights (``tests/control/test_fused.py``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from payloadstl.barriers.compose import CompositeBarrier
from payloadstl.barriers.kernels import WIDTH, composite_eval, fade_window, tube_centre
from payloadstl.control import daqp_c, hocbf_qp
from payloadstl.control.allocation import SixDofAllocation, SixDofArrays
from payloadstl.control.daqp_c import EXITFLAG_INT32, DaqpLdp
from payloadstl.control.force_qp import SAFETY_TOL, ForceQP
from payloadstl.control.hocbf_qp import CLASS_K
from payloadstl.control.kernels import force_readout, force_step, six_dof_forces
from payloadstl.control.nominal import (
    NOMINALS,
    TUBE_KD,
    TUBE_KP,
    damped_nominal,
    pd_nominal,
    zero_nominal,
)
from payloadstl.control.step_state import ControllerState
from payloadstl.jit import AVAILABLE as JIT_AVAILABLE
from payloadstl.jit import njit
from payloadstl.layout import Field, Record, Slots
from payloadstl.model.payload import PayloadState

if TYPE_CHECKING:
    from payloadstl.control.mission import MissionController

#: The kernels this module's kernels call, in other modules. numba's on-disk cache of this
#: module is keyed by this file's content only, so an edit there would leave a stale kernel
#: compiled into :func:`mission_step` (it happened: a changed array layout under a cached
#: kernel gave garbage forces). :data:`CALLEES_DIGEST` is their digest written here: an edit
#: to them changes this file too (``tests/test_kernel_caches.py`` fails and says the new
#: value), which recompiles the cached kernels. ``layout`` derives the indices the kernels
#: read as constants.
CALLEE_MODULES = (
    "payloadstl.barriers.kernels",
    "payloadstl.control.kernels",
    "payloadstl.control.daqp_c",
    "payloadstl.jit",
    "payloadstl.layout",
)
CALLEES_DIGEST = "fe998ef197e540ea"


#: The arena's arrays, in their order (:class:`Arena`); ``SLOT.terms`` etc. are the kernel's
#: constants (a named tuple of ints, frozen into the compiled code).
SLOTS = Slots("Slot", (
    "terms", "knots", "coef", "prof", "scratch", "bout", "mass", "mconst_a", "bpinv", "level", "xy", "inp",
    "consts", "mconst_q", "g3", "minv", "normals", "offsets", "cone", "static", "a", "h", "f", "bl", "bu",
    "work", "ldp", "lm", "lb", "x", "zmax", "qout", "fref", "fprev", "forces", "params", "state", "rec",
))  # fmt: skip
SLOT = SLOTS.at

#: The kernel's parameters (slot ``params``), set once per flight from the controller's parts.
PARAMS = Record("Params", (
    Field("eta", "1/m", "the smooth minimum's sharpness"),
    Field("nominal", "", "the nominal: 0 zero, 1 damped, 2 pd"),
    Field("kp", "1/s^2", "the nominal's position gain"),
    Field("kd", "1/s", "the nominal's velocity gain"),
    Field("max_accel", "m/s^2", "the nominal's cap, and recovery's push"),
    Field("recovery_after", "s", "b negative this long: recovery"),
    Field("limits", "", "1: recovery and the circulation around obstacles on"),
    Field("observer_time", "s", "the disturbance observer's time constant (0: off)"),
    Field("circulation_reach", "m", "the circulation acts within this gap of an obstacle"),
    Field("class_k", "", "the class-K function: 0 linear, 1 square"),
    Field("k1", "1/s", "alpha_1's gain"),
    Field("k2", "1/s", "alpha_2's gain"),
    Field("margin", "m/s^2", "the HOCBF row's margin delta"),
    Field("mixed_terms", "", "1: the mixed derivative grad b_t in the row"),
    Field("robust", "m/s^2", "the robust term's gain on |grad b|"),
    Field("attitude_kp", "1/s^2", "the 6-DOF allocation's attitude gain"),
    Field("attitude_kd", "1/s", "the 6-DOF allocation's rate gain"),
    Field("lean_time", "s", "the lean's adaptation time (0: off)"),
    Field("max_lean", "rad", "the lean's cap"),
    Field("tilt_time", "s", "the tilt's time constant toward a tube's acceleration (0: off)"),
    Field("lean_stiffness", "N m/rad", "the lean's stiffness"),
    Field("gravity", "m/s^2", "g"),
    Field("tan_cone", "", "tan of the inscribed tilt cone (the failed solve's fallback)"),
    Field("min_lift", "N", "each UAV's least lift"),
    Field("tilt_preview", "s", "how far ahead the tilt reads a tube's acceleration"),
    Field("tube_kp", "1/s^2", "the pd nominal's least position gain on a tube"),
    Field("tube_kd", "1/s", "the pd nominal's least velocity gain on a tube"),
    Field("exitflag", "", "the index of daqp's exit flag in its int32 results"),
    Field("safety_tol", "m/s^2", "a safety slack above this hands the step back uncommitted (0: never)"),
))  # fmt: skip
PRM = PARAMS.at

#: The controller's state the kernel keeps between steps (slot ``state``;
#: :meth:`FusedStep.export_state` gives it back as ``MissionController``'s attributes).
STATE = Record("State", (
    Field("t_prev", "s", "the previous step's time"),
    Field("has_prev", "", "1: a previous step (its forces in slot fprev)"),
    Field("negative_since", "s", "since when b is negative (nan: it is not)"),
    Field("d_hat", "m/s^2", "the disturbance observer's estimate", 3),
    Field("vel_prev", "m/s", "the previous velocity (the observer's)", 3),
    Field("has_vel", "", "1: vel_prev is set"),
    Field("sent_prev", "m/s^2", "the acceleration last sent, less d_hat", 3),
    Field("v_prev", "m/s^2", "the acceleration last sent", 3),
))  # fmt: skip
ST = STATE.at

#: The step's record (slot ``rec``), read by ``MissionController._step_fused``.
REC = Record("Rec", (
    Field("b", "m", "the barrier's value"),
    Field("psi1", "m/s", "psi_1 = b' + alpha_1(b)"),
    Field("accel", "m/s^2", "the payload acceleration the forces give, world", 3),
    Field("v_nom", "m/s^2", "the nominal", 3),
    Field("slack", "m/s^2", "the mission row's slack (nan: failed solve)"),
    Field("status", "", "daqp's exit flag (1: the exact allocation)"),
    Field("recovery", "", "1: recovering"),
    Field("d_hat", "m/s^2", "the disturbance estimate", 3),
    Field("at_rate", "", "UAVs at their rate bound"),
    Field("at_cone", "", "UAVs on their tilt cone"),
    Field("at_thrust", "", "UAVs at a thrust bound"),
    Field("safety_slack", "m/s^2", "the largest safety-row slack"),
    Field("lean", "rad", "|lean|"),
    Field("contact", "", "1: in contact"),
    Field("exact", "", "1: the exact allocation, no QP"),
))  # fmt: skip
RC = REC.at


#: the nominals the kernel computes (NOMINALS' shipped entries), by name
_KNOWN_NOMINALS = {"zero": zero_nominal, "damped": damped_nominal, "pd": pd_nominal}


class Arena:
    """Arrays laid end to end in one float64 buffer, each then a view of it.

    ``add(name, array)`` copies an array in (its shape kept, up to three dimensions), the
    names in the order of ``slots`` (a :class:`~payloadstl.layout.Slots`; None: any names, in
    the order added); ``build`` allocates the buffer and returns ``(buffer, layout, views)``:
    ``layout`` (K, 4) int64 holds each slot's offset and shape (padded with 1s), which
    :func:`_v1`, :func:`_v2`, :func:`_v3` read back inside a kernel.
    """

    def __init__(self, slots: Slots | None = None) -> None:
        self._slots = slots
        self._items: list[np.ndarray] = []

    def add(self, name: str, array: np.ndarray | float | list[float]) -> int:
        """Copy ``array`` in as slot ``name``; returns its slot number.

        Raises
        ------
        ValueError
            When ``name`` is not the next slot of the declaration, or the array has 0 or more
            than 3 dimensions.
        """
        k = len(self._items)
        if self._slots is not None and (k >= len(self._slots.names) or self._slots.names[k] != name):
            want = self._slots.names[k] if k < len(self._slots.names) else "none (all added)"
            raise ValueError(f"arena slot {k}: {name!r} added where the declaration has {want!r}")
        a = np.array(array, dtype=float)
        if a.ndim == 0 or a.ndim > 3:
            raise ValueError(f"arena slot {name!r}: 1- to 3-dimensional arrays, got shape {a.shape}")
        self._items.append(a)
        return k

    def build(self) -> tuple[np.ndarray, np.ndarray, list[np.ndarray]]:
        if self._slots is not None and len(self._items) != len(self._slots.names):
            missing = ", ".join(self._slots.names[len(self._items) :])
            raise ValueError(f"arena: slots declared but not added: {missing}")
        layout = np.ones((len(self._items), 4), dtype=np.int64)
        offset = 0
        for k, a in enumerate(self._items):
            layout[k, 0] = offset
            layout[k, 1 : 1 + a.ndim] = a.shape
            offset += -(-a.size // 8) * 8  # each view starts on a 64-byte line
        buffer = np.zeros(max(offset, 1))
        views = []
        for k, a in enumerate(self._items):
            o = int(layout[k, 0])
            view = buffer[o : o + a.size].reshape(a.shape)
            view[...] = a
            views.append(view)
        return buffer, layout, views


@njit(cache=True, inline="always")
def _v1(arena: np.ndarray, lay: np.ndarray, k: int) -> np.ndarray:
    o = lay[k, 0]
    return arena[o : o + lay[k, 1] * lay[k, 2] * lay[k, 3]]


@njit(cache=True, inline="always")
def _v2(arena: np.ndarray, lay: np.ndarray, k: int) -> np.ndarray:
    o = lay[k, 0]
    return arena[o : o + lay[k, 1] * lay[k, 2]].reshape((lay[k, 1], lay[k, 2]))


@njit(cache=True, inline="always")
def _v3(arena: np.ndarray, lay: np.ndarray, k: int) -> np.ndarray:
    o = lay[k, 0]
    return arena[o : o + lay[k, 1] * lay[k, 2] * lay[k, 3]].reshape((lay[k, 1], lay[k, 2], lay[k, 3]))


@njit(cache=True)
def _moving_tube(terms: np.ndarray, prof: np.ndarray, t: float) -> int:
    """nominal.moving_tube on the packed terms: the index of the latest tube to start moving, or -1."""
    best, best_t0 = -1, 0.0
    for k in range(terms.shape[0]):
        row = terms[k]
        if row[0] != 3.0:
            continue
        t0 = prof[int(row[24])]
        if row[1] <= t <= row[2] and t0 <= t and (best < 0 or t0 > best_t0):
            best, best_t0 = k, t0
    return best


@njit(cache=True)
def _nominal(prm: np.ndarray, terms: np.ndarray, knots: np.ndarray, coef: np.ndarray, prof: np.ndarray,
             pos: np.ndarray, vel: np.ndarray, dominant: int, tube: int, t: float,
             ) -> tuple[float, float, float]:  # fmt: skip
    """The registered nominals zero, damped and pd (control/nominal.py) on the packed terms;
    ``tube`` the moving tube's index (:func:`_moving_tube`), -1 if none."""
    kind, kp, kd, cap = prm[PRM.nominal], prm[PRM.kp], prm[PRM.kd], prm[PRM.max_accel]
    if kind == 0.0:
        return 0.0, 0.0, 0.0
    vx, vy, vz = vel[0], vel[1], vel[2]
    if kind == 1.0:
        return -kd * vx, -kd * vy, -kd * vz
    k = tube if tube >= 0 else dominant
    if k >= 0 and terms[k, 0] == 3.0:
        c = np.empty(3)
        cd = np.empty(3)
        cdd = np.empty(3)
        tube_centre(terms[k], knots, coef, prof, t, c, cd, cdd)
        kd2 = max(kd, prm[PRM.tube_kd])
        kp = max(kp, prm[PRM.tube_kp])
        d0, d1, d2 = cdd[0] + kd2 * (cd[0] - vx), cdd[1] + kd2 * (cd[1] - vy), cdd[2] + kd2 * (cd[2] - vz)
        cx, cy, cz = c[0], c[1], c[2]
    elif k >= 0 and terms[k, 0] == 0.0:
        d0, d1, d2 = -kd * vx, -kd * vy, -kd * vz
        cx, cy, cz = terms[k, 7], terms[k, 8], terms[k, 9]
    else:
        return -kd * vx, -kd * vy, -kd * vz
    px, py, pz = kp * (cx - pos[0]), kp * (cy - pos[1]), kp * (cz - pos[2])
    norm = math.sqrt(px * px + py * py + pz * pz)
    if norm > cap:
        f = cap / norm
        px, py, pz = px * f, py * f, pz * f
    return d0 + px, d1 + py, d2 + pz


@njit(cache=True)
def _circulate(v: tuple[float, float, float], pos: np.ndarray, terms: np.ndarray, t: float, reach: float,
               gain: float) -> tuple[float, float, float]:  # fmt: skip
    """nominal.circulate around the obstacles (outside-ball terms) whose window is open at t."""
    vx, vy, vz = v
    for k in range(terms.shape[0]):
        row = terms[k]
        if row[0] != 1.0 or fade_window(row, t)[0] <= 0.0:
            continue
        dx, dy, dz = pos[0] - row[7], pos[1] - row[8], pos[2] - row[9]
        dist = math.sqrt(dx * dx + dy * dy + dz * dz)
        if dist <= 1e-9:
            continue
        gap = dist - row[10]
        if gap >= reach:
            continue
        nx, ny, nz = dx / dist, dy / dist, dz / dist
        into = vx * nx + vy * ny + vz * nz
        if into >= 0.0:
            continue
        tx, ty, tz = vx - into * nx, vy - into * ny, vz - into * nz
        if abs(nz) < 0.9:
            ux, uy, uz = ny, -nx, 0.0
        else:
            ux, uy, uz = 0.0, nz, -ny
        un = math.sqrt(ux * ux + uy * uy + uz * uz)
        ref = max(math.sqrt(vx * vx + vy * vy + vz * vz), 1e-9)
        sx = tx / ref + 0.5 * ux / un
        sy = ty / ref + 0.5 * uy / un
        sz = tz / ref + 0.5 * uz / un
        sn = math.sqrt(sx * sx + sy * sy + sz * sz)
        w = gain * min(1.0, max(0.0, 1.0 - gap / reach)) * min(1.0, -into / max(gain, 1e-9) + 0.5)
        vx, vy, vz = vx + w * sx / sn, vy + w * sy / sn, vz + w * sz / sn
    return vx, vy, vz


@njit(cache=True)
def _hocbf_row(prm: np.ndarray, bout: np.ndarray, vel: np.ndarray) -> tuple[float, float]:
    """hocbf_qp.hocbf_row: ``(rhs, psi_1)`` of the row ``grad b . v >= rhs`` (the gradient is bout[1:4])."""
    vx, vy, vz = vel[0], vel[1], vel[2]
    gx, gy, gz = bout[1], bout[2], bout[3]
    hxx, hyy, hzz, hxy, hxz, hyz = bout[4], bout[5], bout[6], bout[7], bout[8], bout[9]
    quad = (
        hxx * vx * vx + hyy * vy * vy + hzz * vz * vz + 2.0 * (hxy * vx * vy + hxz * vx * vz + hyz * vy * vz)
    )
    mixed = 2.0 * (vx * bout[12] + vy * bout[13] + vz * bout[14]) if prm[PRM.mixed_terms] > 0.5 else 0.0
    bdot = gx * vx + gy * vy + gz * vz + bout[10]
    b = bout[0]
    k1, k2 = prm[PRM.k1], prm[PRM.k2]
    if prm[PRM.class_k] == 0.0:
        a1, da1 = k1 * b, k1
    else:
        a1, da1 = b * b, 2.0 * b
    psi1 = bdot + a1
    a2 = k2 * psi1 if prm[PRM.class_k] == 0.0 else psi1 * psi1
    rhs = prm[PRM.margin] - quad - mixed - bout[11] - da1 * bdot - a2
    if prm[PRM.robust] > 0.0:
        rhs += prm[PRM.robust] * math.sqrt(gx * gx + gy * gy + gz * gz)
    return rhs, psi1


@njit(cache=True)
def _cap_lean(lean: np.ndarray, max_lean: float) -> None:
    """SixDofAllocation._combine: the lean is the adaptive part plus the tilt, capped."""
    lx, ly = lean[0] + lean[2], lean[1] + lean[3]
    n = math.hypot(lx, ly)
    if n > max_lean:
        lx, ly = lx * max_lean / n, ly * max_lean / n
    lean[4], lean[5] = lx, ly


@njit(cache=True)
def _reference(lean: np.ndarray, level: np.ndarray, rref: np.ndarray) -> None:
    """The attitude reference: the rotation by the lean (about world x, y) of the level one."""
    wx, wy = lean[4], lean[5]
    theta = math.sqrt(wx * wx + wy * wy)
    m = np.empty((3, 3))
    if theta < 1e-12:
        m[0, 0], m[0, 1], m[0, 2] = 1.0, -0.0, wy
        m[1, 0], m[1, 1], m[1, 2] = 0.0, 1.0, -wx
        m[2, 0], m[2, 1], m[2, 2] = -wy, wx, 1.0
    else:
        kx, ky = wx / theta, wy / theta
        s, c = math.sin(theta), 1.0 - math.cos(theta)
        m[0, 0], m[0, 1], m[0, 2] = 1.0 - c * (ky * ky), c * kx * ky, s * ky
        m[1, 0], m[1, 1], m[1, 2] = c * kx * ky, 1.0 - c * (kx * kx), -s * kx
        m[2, 0], m[2, 1], m[2, 2] = -s * ky, s * kx, 1.0 - c * (kx * kx + ky * ky)
    for i in range(3):
        for j in range(3):
            rref[i, j] = m[i, 0] * level[0, j] + m[i, 1] * level[1, j] + m[i, 2] * level[2, j]


# One compiled call per step (numba): split, each part is typed and compiled on its own and
# called across a dispatcher boundary; kept whole on purpose (docs/architecture.md, Kernels).
@njit(cache=True)
def mission_step(addr: np.ndarray, res_i32: np.ndarray, z: np.ndarray, arena: np.ndarray, lay: np.ndarray,  # noqa: PLR0915
                 lean: np.ndarray, rref: np.ndarray, rot: np.ndarray, omega: np.ndarray, pos: np.ndarray,
                 vel: np.ndarray, t: float, contact: bool) -> int:  # fmt: skip
    """One 50 Hz step of the force-QP controller (MissionController._step_forces) at time t (s).

    ``addr, res_i32, z`` daqp's (:mod:`.daqp_c`), ``arena, lay`` every other array
    (:class:`Arena`, slots by the module's constants), ``lean`` (6) and ``rref`` (3, 3) the
    allocation's lean state and attitude reference (updated in place), ``rot, omega, pos, vel``
    the estimated state (R0 body -> world, body rad/s, world m, world m/s). The forces are in
    slot ``FORCES``, the record in ``REC``. Returns 0, or 2 when daqp is not set up yet: nothing
    is changed then (the caller sets daqp up and calls again), or 3 when a safety row took
    more slack than ``PARAMS[28]`` (> 0): nothing is committed then either (the caller takes
    the step with the lexicographic solve, docs/controller.md "Safety rows").
    """
    prm = _v1(arena, lay, SLOT.params)
    st = _v1(arena, lay, SLOT.state)
    terms = _v2(arena, lay, SLOT.terms)
    knots = _v1(arena, lay, SLOT.knots)
    coef = _v1(arena, lay, SLOT.coef)
    prof = _v1(arena, lay, SLOT.prof)
    bout = _v1(arena, lay, SLOT.bout)
    # a writable copy: the state's arrays are read-only, and a read-only r would compile the
    # composite (and its term kernels) a second time, beside the barrier's own (3 s cold)
    r = np.empty(3)
    r[0], r[1], r[2] = pos[0], pos[1], pos[2]
    composite_eval(terms, knots, coef, prof, prm[PRM.eta], r, t, _v2(arena, lay, SLOT.scratch), bout)
    b = bout[0]
    active = bout[15] > 0.5
    dominant = int(bout[16])
    enabled = prm[PRM.limits] > 0.5
    # the tube whose centre moves at t: the pd nominal tracks it, the tilt reads it ahead
    tube = _moving_tube(terms, prof, t) if prm[PRM.nominal] == 2.0 or prm[PRM.tilt_time] > 0.0 else -1
    # recovery: b negative for recovery_after s
    neg = st[ST.negative_since]
    if b < 0.0:
        if math.isnan(neg):
            neg = t
    else:
        neg = math.nan
    recovery = enabled and not math.isnan(neg) and t - neg >= prm[PRM.recovery_after]
    if recovery:  # ascend b (capped) on top of the PD, or damped to rest
        gx, gy, gz = bout[1], bout[2], bout[3]
        gn = math.sqrt(gx * gx + gy * gy + gz * gz)
        push = min(prm[PRM.max_accel], 4.0 * prm[PRM.kp] * -b) / gn if gn > 0 else 0.0
        if prm[PRM.nominal] == 2.0:
            bx, by, bz = _nominal(prm, terms, knots, coef, prof, pos, vel, dominant, tube, t)
        else:
            kd = max(prm[PRM.kd], 1.0)
            bx, by, bz = -kd * vel[0], -kd * vel[1], -kd * vel[2]
        vn = (bx + push * gx, by + push * gy, bz + push * gz)
    else:
        vn = _nominal(prm, terms, knots, coef, prof, pos, vel, dominant, tube, t)
    if enabled and prm[PRM.nominal] != 0.0:  # around the obstacles, in recovery too
        vn = _circulate(vn, pos, terms, t, prm[PRM.circulation_reach], prm[PRM.max_accel])
    # the disturbance observer
    t_prev = st[ST.t_prev]
    d0, d1, d2 = st[ST.d_hat], st[ST.d_hat + 1], st[ST.d_hat + 2]
    if prm[PRM.observer_time] > 0.0 and st[ST.has_vel] > 0.5 and t > t_prev and not contact:
        h = t - t_prev
        k = min(1.0, h / prm[PRM.observer_time])
        d0 = d0 + k * ((vel[0] - st[ST.vel_prev]) / h - st[ST.sent_prev] - d0)
        d1 = d1 + k * ((vel[1] - st[ST.vel_prev + 1]) / h - st[ST.sent_prev + 1] - d1)
        d2 = d2 + k * ((vel[2] - st[ST.vel_prev + 2]) / h - st[ST.sent_prev + 2] - d2)
    # the allocation's forces for v_nom - d
    inp = _v1(arena, lay, SLOT.inp)
    inp[0], inp[1], inp[2] = vn[0] - d0, vn[1] - d1, vn[2] - d2  # the target, then the QP's inputs
    fref = _v2(arena, lay, SLOT.fref)
    six_dof_forces(rot, omega, inp[0:3], rref, _v2(arena, lay, SLOT.mass), _v1(arena, lay, SLOT.mconst_a),
                   _v2(arena, lay, SLOT.bpinv), prm[PRM.attitude_kp], prm[PRM.attitude_kd], fref)  # fmt: skip
    has_prev = st[ST.has_prev] > 0.5
    prev = _v2(arena, lay, SLOT.fprev) if has_prev else fref
    # the HOCBF row (psi_1 recorded in recovery too, where the row is left out)
    psi1 = math.inf
    rhs = 0.0
    if active:
        rhs, psi1 = _hocbf_row(prm, bout, vel)
    inp[0], inp[1], inp[2] = d0, d1, d2
    inp[3], inp[4], inp[5] = vn[0], vn[1], vn[2]
    if active and not recovery:
        inp[6], inp[7], inp[8], inp[9], inp[10] = bout[1], bout[2], bout[3], rhs, 1.0
    else:
        inp[6], inp[7], inp[8], inp[9], inp[10] = 0.0, 0.0, 0.0, 0.0, 0.0
    consts = _v1(arena, lay, SLOT.consts)
    cone = _v2(arena, lay, SLOT.cone)
    zmax = _v1(arena, lay, SLOT.zmax)
    work = _v2(arena, lay, SLOT.work)
    qout = _v1(arena, lay, SLOT.qout)
    x = _v1(arena, lay, SLOT.x)
    bl = _v1(arena, lay, SLOT.bl)
    bu = _v1(arena, lay, SLOT.bu)
    code = force_step(
        addr, res_i32, int(prm[PRM.exitflag]), rot, omega, pos, vel, _v1(arena, lay, SLOT.mconst_q), inp,
        fref, prev, consts, _v3(arena, lay, SLOT.g3), _v2(arena, lay, SLOT.minv),
        _v2(arena, lay, SLOT.normals), _v1(arena, lay, SLOT.offsets), cone, _v3(arena, lay, SLOT.static),
        _v2(arena, lay, SLOT.a), _v2(arena, lay, SLOT.h), _v1(arena, lay, SLOT.f), bl, bu, work,
        _v2(arena, lay, SLOT.ldp), _v2(arena, lay, SLOT.lm), _v2(arena, lay, SLOT.lb), z, x, zmax, qout,
    )  # fmt: skip
    if code == 2:
        return 2
    n = fref.shape[0]
    forces = _v2(arena, lay, SLOT.forces)
    min_lift = consts[4]
    exact = 0.0
    if code == 0:  # the allocation is exact
        for i in range(n):
            for j in range(3):
                forces[i, j] = fref[i, j]
        ax, ay, az, c_rate, c_cone, c_thrust = qout[0], qout[1], qout[2], qout[3], qout[4], qout[5]
        slack, s_safe, status, exact = 0.0, 0.0, 1.0, 1.0
    elif qout[6] < 0.0 or qout[9] == 0.0:  # failed: ForceQP._fallback
        tan_in = prm[PRM.tan_cone]
        for i in range(n):
            for j in range(3):
                q = 3 * i + j
                forces[i, j] = min(max(fref[i, j], bl[q]), bu[q])
            fz = max(forces[i, 2], min_lift)
            forces[i, 2] = fz
            xy = math.hypot(forces[i, 0], forces[i, 1])
            scale = min(1.0, tan_in * fz / max(xy, 1e-300))
            forces[i, 0] *= scale
            forces[i, 1] *= scale
        ax, ay, az, r_, c_, t_ = force_readout(forces.ravel(), prev, cone, zmax, min_lift, work)
        c_rate, c_cone, c_thrust = float(r_), float(c_), float(t_)
        slack, s_safe, status = math.nan, math.nan, qout[6]
    else:
        for i in range(n):
            for j in range(3):
                forces[i, j] = x[3 * i + j]
        ax, ay, az, c_rate, c_cone, c_thrust = qout[0], qout[1], qout[2], qout[3], qout[4], qout[5]
        slack, s_safe, status = qout[7], qout[8], qout[6]
    if prm[PRM.safety_tol] > 0.0 and s_safe > prm[PRM.safety_tol]:  # a safety row took slack: nothing
        rec = _v1(arena, lay, SLOT.rec)  # committed, the caller takes this step with the lexicographic solve
        rec[RC.safety_slack] = s_safe
        return 3
    dt = t - t_prev
    g = prm[PRM.gravity]
    if has_prev and not contact and prm[PRM.lean_time] > 0.0 and dt > 0.0:  # SixDofAllocation.adapt
        r00, r01, r02 = rot[0, 0], rot[0, 1], rot[0, 2]
        r10, r11, r12 = rot[1, 0], rot[1, 1], rot[1, 2]
        r22 = rot[2, 2]
        xy_att = _v2(arena, lay, SLOT.xy)
        tbx = tby = 0.0
        for i in range(n):
            along = forces[i, 0] * r02 + forces[i, 1] * r12 + forces[i, 2] * r22
            tbx += xy_att[i, 1] * along
            tby -= xy_att[i, 0] * along
        k = dt / (prm[PRM.lean_stiffness] * prm[PRM.lean_time])
        lx = lean[0] - k * (r00 * tbx + r01 * tby)
        ly = lean[1] - k * (r10 * tbx + r11 * tby)
        nl = math.hypot(lx, ly)
        if nl > prm[PRM.max_lean]:
            lx, ly = lx * prm[PRM.max_lean] / nl, ly * prm[PRM.max_lean] / nl
        lean[0], lean[1] = lx, ly
        _cap_lean(lean, prm[PRM.max_lean])
    if has_prev and prm[PRM.tilt_time] > 0.0 and dt > 0.0:  # SixDofAllocation.follow, a little ahead on tubes
        hx = hy = hz = 0.0
        if tube >= 0:
            c = np.empty(3)
            cd = np.empty(3)
            cdd = np.empty(3)
            tube_centre(terms[tube], knots, coef, prof, t + prm[PRM.tilt_preview], c, cd, cdd)
            hx, hy, hz = cdd[0], cdd[1], cdd[2]
        nx, ny, nz = hx, hy, hz + g
        sin_t = math.hypot(nx, ny)
        if sin_t > 1e-12 and nz > 0.0:
            angle = math.atan2(sin_t, nz)
            wx, wy = -ny / sin_t * angle, nx / sin_t * angle
        else:
            wx = wy = 0.0
        k = min(1.0, dt / prm[PRM.tilt_time])
        lean[2], lean[3] = lean[2] + k * (wx - lean[2]), lean[3] + k * (wy - lean[3])
        _cap_lean(lean, prm[PRM.max_lean])
    if has_prev and dt > 0.0 and ((prm[PRM.lean_time] > 0.0 and not contact) or prm[PRM.tilt_time] > 0.0):
        _reference(lean, _v2(arena, lay, SLOT.level), rref)  # the next step's reference
    # commit the step
    fprev = _v2(arena, lay, SLOT.fprev)
    for i in range(n):
        for j in range(3):
            fprev[i, j] = forces[i, j]
    st[ST.t_prev], st[ST.has_prev], st[ST.negative_since] = t, 1.0, neg
    st[ST.d_hat], st[ST.d_hat + 1], st[ST.d_hat + 2] = d0, d1, d2
    if prm[PRM.observer_time] > 0.0:
        st[ST.vel_prev], st[ST.vel_prev + 1], st[ST.vel_prev + 2] = vel[0], vel[1], vel[2]
        st[ST.has_vel] = 1.0
    st[ST.sent_prev], st[ST.sent_prev + 1], st[ST.sent_prev + 2] = ax - d0, ay - d1, az - d2
    st[ST.v_prev], st[ST.v_prev + 1], st[ST.v_prev + 2] = ax, ay, az
    rec = _v1(arena, lay, SLOT.rec)
    rec[RC.b], rec[RC.psi1], rec[RC.accel], rec[RC.accel + 1], rec[RC.accel + 2] = b, psi1, ax, ay, az
    rec[RC.v_nom], rec[RC.v_nom + 1], rec[RC.v_nom + 2] = vn[0], vn[1], vn[2]
    rec[RC.slack], rec[RC.status], rec[RC.recovery] = slack, status, 1.0 if recovery else 0.0
    rec[RC.d_hat], rec[RC.d_hat + 1], rec[RC.d_hat + 2] = d0, d1, d2
    rec[RC.at_rate], rec[RC.at_cone], rec[RC.at_thrust] = c_rate, c_cone, c_thrust
    rec[RC.safety_slack], rec[RC.lean] = s_safe, math.hypot(lean[4], lean[5])
    rec[RC.contact], rec[RC.exact] = 1.0 if contact else 0.0, exact
    return 0


def _params(
    ctl: MissionController, fqp: ForceQP, alloc: SixDofAllocation, sx: SixDofArrays, tilt_preview: float
) -> dict[str, float]:
    """The kernel's :data:`PARAMS` of a controller's parts, by name."""
    opts, nom, lim, gains = fqp.options, ctl.nominal, ctl.limits, alloc.gains
    return {
        "eta": ctl.barrier.eta, "nominal": {"zero": 0.0, "damped": 1.0, "pd": 2.0}[nom.kind],
        "kp": nom.kp, "kd": nom.kd, "max_accel": nom.max_accel, "recovery_after": lim.recovery_after,
        "limits": 1.0 if lim.enabled else 0.0, "observer_time": lim.observer_time,
        "circulation_reach": lim.circulation_reach, "class_k": 0.0 if opts.alpha == "linear" else 1.0,
        "k1": opts.k1, "k2": opts.k2, "margin": opts.margin, "mixed_terms": 1.0 if opts.mixed_terms else 0.0,
        "robust": opts.robust, "attitude_kp": gains.kp, "attitude_kd": gains.kd, "lean_time": gains.lean_time,
        "max_lean": gains.max_lean, "tilt_time": gains.tilt_time, "lean_stiffness": sx.lean_stiffness,
        "gravity": alloc.model.params.gravity,
        "tan_cone": fqp.tan_cone,
        "min_lift": fqp.limits.min_lift, "tilt_preview": tilt_preview, "tube_kp": TUBE_KP, "tube_kd": TUBE_KD,
        "exitflag": float(EXITFLAG_INT32),
        "safety_tol": SAFETY_TOL if (fqp.lexicographic and fqp.safety) else 0.0,
    }  # fmt: skip


class FusedStep:
    """The controller step of a :class:`~payloadstl.control.mission.MissionController` as one
    kernel call (module docstring); build it with :meth:`of`."""

    def __init__(
        self, ctl: MissionController, fqp: ForceQP, alloc: SixDofAllocation, tilt_preview: float
    ) -> None:
        barrier = ctl.barrier
        pk = barrier.packed
        terms = pk.terms if pk is not None else np.zeros((0, WIDTH))
        n = fqp.n
        q, sx = fqp.kernel_arrays(), alloc.kernel_arrays()
        ar = Arena(SLOTS)
        ar.add("terms", terms)
        ar.add("knots", pk.knots if pk is not None else [0.0])
        ar.add("coef", pk.coef if pk is not None else [0.0])
        ar.add("prof", pk.profiles if pk is not None else [0.0])
        ar.add("scratch", np.zeros((max(terms.shape[0], 1), 20)))
        ar.add("bout", np.zeros(17))
        for name, value in (("mass", sx.mass), ("mconst_a", sx.model), ("bpinv", sx.b_pinv),
                            ("level", alloc.level), ("xy", sx.xy)):  # fmt: skip
            ar.add(name, value)
        qp = (("inp", q.inp), ("consts", q.consts), ("mconst_q", q.mconst), ("g3", q.g3), ("minv", q.minv),
              ("normals", q.normals), ("offsets", q.offsets), ("cone", q.cone), ("static", q.static),
              ("a", q.a), ("h", q.h), ("f", q.f), ("bl", q.bl), ("bu", q.bu), ("work", q.work),
              ("ldp", q.ldp), ("lm", q.lm), ("lb", q.lb), ("x", q.x), ("zmax", q.zmax),
              ("qout", q.out))  # fmt: skip
        for name, value in qp:
            ar.add(name, value)
        for name in ("fref", "fprev", "forces"):
            ar.add(name, np.zeros((n, 3)))
        ar.add("params", PARAMS.pack(_params(ctl, fqp, alloc, sx, tilt_preview)))
        ar.add("state", np.zeros(STATE.size))
        ar.add("rec", np.zeros(REC.size))
        self.arena, self.layout, views = ar.build()
        self._forces = views[SLOT.forces]
        self._state = views[SLOT.state]
        self._fprev = views[SLOT.fprev]
        self._rec = views[SLOT.rec]
        self._normals, self._offsets = views[SLOT.normals], views[SLOT.offsets]
        self._fqp = fqp
        self._dynamic_rows = fqp.dynamic_rows
        ms = fqp.nv - 3 * n
        solver = daqp_c.load(views[SLOT.lm], views[SLOT.lb][0], views[SLOT.lb][1], ms)
        if solver is None:
            raise RuntimeError("daqp's C API is not usable")  # of() checked the force QP has it
        self.solver: DaqpLdp = solver
        self._head = (
            solver.addresses, solver.result_i32, solver.z, self.arena, self.layout, alloc.lean_state,
            sx.r_ref,
        )  # fmt: skip
        self.reset()

    @staticmethod
    def of(ctl: MissionController, tilt_preview: float) -> FusedStep | None:
        """The fused step of ``ctl``, or None when one of its parts is not one this module knows;
        ``tilt_preview`` (s) how far ahead the reference's tilt reads a tube's acceleration."""
        fqp, alloc, barrier = ctl.force_qp, ctl.allocation, ctl.barrier
        known = (
            JIT_AVAILABLE
            and type(fqp) is ForceQP
            and fqp.compiled
            and fqp.least_distance
            and type(alloc) is SixDofAllocation
            and alloc.compiled
            and type(barrier) is CompositeBarrier
            and (barrier.compiled or not barrier.terms)
            and NOMINALS.get(ctl.nominal.kind) is _KNOWN_NOMINALS.get(ctl.nominal.kind)
            and fqp.options.alpha in ("linear", "square")
            and CLASS_K.get(fqp.options.alpha) is getattr(hocbf_qp, f"_{fqp.options.alpha}")
            and alloc.model.n == fqp.n
        )
        if not known or fqp is None or not isinstance(alloc, SixDofAllocation):
            return None
        return FusedStep(ctl, fqp, alloc, tilt_preview)

    def reset(self) -> None:
        """Forget the previous step (start of a flight)."""
        st = self._state
        st[:] = 0.0
        st[ST.negative_since] = math.nan
        self._fprev[:] = 0.0

    def step(
        self, t: float, state: PayloadState, contact: bool
    ) -> tuple[np.ndarray, list[float]] | bool | None:
        """The step at ``t`` (s) from ``state``: the UAV forces (world N, (N, 3), a new array) and
        the record's values (``REC``); None when daqp could not be set up (nothing has changed: the
        caller takes the readable step from here on, :meth:`export_state`); False when a safety
        row took slack in the weighted solve (nothing has changed: the caller takes the readable
        step for this step, whose lexicographic solve meets the safety rows when it can, then
        :meth:`import_state`)."""
        head = self._head
        rot, omega, pos, vel = state.rotation, state.angular_velocity, state.position, state.velocity
        if self._dynamic_rows:
            self._fqp.update_rows(t, pos, vel, self._normals, self._offsets)
        code = mission_step(*head, rot, omega, pos, vel, t, contact)
        if code == 2:  # the first solve: daqp's set-up on the arrays just written, then the step again
            self.solver.setup()  # its exit flag is the first solve's: the kernel solves again
            if not self.solver.ready:
                return None
            code = mission_step(*head, rot, omega, pos, vel, t, contact)
        if code == 3:  # a safety row took slack; the kernel committed nothing (PARAMS[28])
            return False
        return self._forces.copy(), self._rec.tolist()

    def import_state(self, cs: ControllerState) -> None:
        """The controller state into the arena (the inverse of :meth:`export_state`)."""
        st = self._state
        st[ST.t_prev] = cs.t_prev
        st[ST.has_prev] = 1.0 if cs.f_prev is not None else 0.0
        if cs.f_prev is not None:
            self._fprev[:] = cs.f_prev
        st[ST.negative_since] = math.nan if cs.negative_since is None else cs.negative_since
        st[ST.d_hat : ST.d_hat + 3] = cs.d_hat
        st[ST.vel_prev : ST.vel_prev + 3] = cs.vel_prev if cs.vel_prev is not None else (0.0, 0.0, 0.0)
        st[ST.has_vel] = 1.0 if cs.vel_prev is not None else 0.0
        st[ST.sent_prev : ST.sent_prev + 3] = cs.sent_prev
        st[ST.v_prev : ST.v_prev + 3] = cs.v_prev if cs.v_prev is not None else (0.0, 0.0, 0.0)

    def export_state(self) -> ControllerState:
        """The controller state the kernel keeps (:class:`ControllerState`)."""
        v = STATE.read(self._state)
        has = v["has_prev"] > 0.5  # type: ignore[operator]
        neg = float(v["negative_since"])  # type: ignore[arg-type]
        return ControllerState(
            t_prev=float(v["t_prev"]),  # type: ignore[arg-type]
            f_prev=self._fprev.copy() if has else None,
            negative_since=None if math.isnan(neg) else neg,
            d_hat=v["d_hat"],  # type: ignore[arg-type]
            vel_prev=v["vel_prev"] if v["has_vel"] > 0.5 else None,  # type: ignore[arg-type, operator]
            sent_prev=v["sent_prev"],  # type: ignore[arg-type]
            v_prev=v["v_prev"] if has else None,  # type: ignore[arg-type]
        )


__all__ = ["PARAMS", "REC", "SLOTS", "STATE", "Arena", "FusedStep", "mission_step"]
