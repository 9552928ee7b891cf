"""One QP that decides the UAV forces: the HOCBF rows soft, the UAVs' limits hard.

The payload's accelerations are affine in the UAV forces F (world, N, stacked (3N,))::

    M [a_b; w0'] = b0(x) + B ubar,  ubar_i = R0^T F_i
    =>  r0'' = A_t F + c_t (world),   w0' = A_r F + c_r (body)

with ``A_t = R0 G_t blkdiag(R0^T)``, ``A_r = G_r blkdiag(R0^T)``, ``G = M^{-1} B`` and
``c = M^{-1} b0`` (docs/model.md). The QP (daqp; cost ``1/2 x^T H x + f^T x``)::

    min  w_t |A_t F + c_t + d - v_nom|^2 + eps |F - F_ref|^2 + rho_a |A_r (F - F_ref)|^2
         + rho s^2 + rho_1 s + sum_k (rho_k s_k^2 + rho_k1 s_k) + rho_T (s_T^2 + s_T)
    s.t. grad b . (A_t F + c_t + d) + s >= rhs                  (the mission's HOCBF row)
         |A_t F + c_t + d - v_nom|_i <= T + s_T                 (trust region, per axis)
         -n_k . (A_t F + c_t + d) + s_k >= rhs_k                (safety: ground, envelope)
         F_i in the polyhedral tilt cone: a_j . F_i,xy <= tan(theta) cos(pi/m) F_i,z
         f_min <= F_i,z <= f_max cos(theta),  |F_i - F_i,prev| <= rate dt (per axis),
         |F_i,xy - F_i,xy,prev| <= turn dt F_i,z,prev (per axis: the direction turns slowly)
         s, s_k >= 0

``d`` is the disturbance observer's estimate (feed-forward inside the limits, no cap),
``F_ref`` the allocation's forces for ``v_nom - d`` and ``w'_des = A_r F_ref + c_r`` the
angular acceleration they give (the 6-DOF allocation's attitude PD exactly; the paper's
translational allocation keeps its zero dynamics), so that, away from every limit, the QP
returns exactly what the allocation would: ``eps`` only picks among the exact solutions.
The cone is inscribed in the circular one, so every UAV's tilt is at most theta and
``|F_i| <= f_max``. The limits are bounds and rows of the same problem: a
mission that cannot be met makes the slacks grow continuously; the actuator limits never
give way. Priorities by weight: the payload's attitude first (the soft equality
``A_r F + c_r = w'_des = A_r F_ref + c_r``, its slack eliminated into the cost, weighs
``attitude_weight`` times the mission row's: the payload origin is not the composite
CoM, so tilting the payload adds to its translational acceleration, and an
unconstrained trade would tilt it over to meet an infeasible row), then the safety rows
(100 times the mission row), then the trust region (10 times), then the mission row, then
the nominal. The trust region keeps the acceleration within ``T`` of the nominal (the
flight sets the level capability, :func:`capability`):
without it, a mission row that cannot be met pulls on any direction with leverage, however
small its share of the gradient (the vertical, cheap in thrust, took 5 m/s^2 to raise b
by centimetres and the payload bounced), as the acceleration QP's box did.

The set-up of each step is compiled (:mod:`payloadstl.control.kernels`) when numba is
installed; :meth:`ForceQP._setup_reference` is the numpy reference it is tested against.
Compiled, the QP is solved as a least-distance problem with a constant Hessian through daqp's
C API (``kernels.force_step``, docs/controller.md; ``least_distance=False`` keeps the world
form through ``daqp.Model``, the form before, for comparison).
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from payloadstl.barriers.compose import BarrierValue
from payloadstl.control import daqp_c
from payloadstl.control.daqp_c import EXITFLAG_INT32, DaqpLdp
from payloadstl.control.hocbf_qp import HOCBFOptions, hocbf_row
from payloadstl.control.kernels import (
    INPUT_SIZE,
    NONFINITE_FLAG,
    OUT_SIZE,
    force_readout,
    force_setup,
    force_step,
    ldp_solution,
    model_constants,
)
from payloadstl.errors import BackendUnavailable, ScenarioError
from payloadstl.jit import AVAILABLE as JIT_AVAILABLE
from payloadstl.model.payload import PayloadModel, PayloadState

BIG = 1e30


@dataclass(frozen=True)
class ForceLimits:
    """What each UAV can deliver and follow (N, rad, N/s).

    Attributes
    ----------
    min_lift : float
        Smallest upward force of each UAV, N (a UAV near zero thrust has no attitude authority).
    max_force : tuple of float
        Largest force of each UAV, N (a share of its rotors' total).
    max_tilt : float
        Largest tilt of each UAV's force from the vertical, rad.
    max_rate : float
        Largest change of each force component per second, N/s.
    max_turn : float
        Largest turn rate of each force's direction, rad/s: the horizontal components change
        by at most ``max_turn dt F_z`` per step (the UAV's attitude loop tilts its thrust at
        a finite rate, and the less thrust it has the less torque it can make).
    turn_thrust : float
        Upward force (N) below which the turn rate falls in proportion to the force (the
        horizontal step ``max_turn dt F_z min(1, F_z / turn_thrust)``): a UAV's roll/pitch
        torque room is the bottom of its rotors' range, a share of its thrust, so a UAV held
        near its minimum lift cannot swing its thrust around (one that was asked to, in
        10 m/s wind, lost its attitude and tipped over: docs/controller.md, "Beyond the
        envelope"). 0: ``max_turn`` at any force (the constant rate of earlier versions).
    faces : int
        Faces of the polyhedral cone.
    """

    min_lift: float
    max_force: tuple[float, ...]
    max_tilt: float = math.radians(35.0)
    max_rate: float = 60.0
    max_turn: float = 2.0
    faces: int = 8
    turn_thrust: float = 0.0


def turn_force(fz: np.ndarray, min_lift: float, turn_thrust: float) -> np.ndarray:
    """The force (N) the horizontal turn step is ``max_turn dt`` times: ``F = max(F_z,
    min_lift)``, times ``min(1, F / turn_thrust)`` when ``turn_thrust > 0``
    (:class:`ForceLimits`; ``kernels.force_setup`` the same arithmetic)."""
    f = np.maximum(fz, min_lift)
    return f * np.minimum(1.0, f / turn_thrust) if turn_thrust > 0.0 else f


@dataclass(frozen=True)
class SafetyRow:
    """A safety literal kept by its own HOCBF row (docs/controller.md, "Safety rows").

    A half-space ``normal . r <= offset`` (unit normal, m), or, with ``center``, a ball of
    ``radius`` (m) to stay outside of (an obstacle; ``inside`` True: a ball to stay in). A
    ball's row is its exact second-order barrier ``h = |r - c| - R`` (or ``R - |r - c|``),
    written each step as the half-space row of the tangent plane with the curvature term
    ``+-|v_perp|^2 / |r - c|`` folded into the offset (:meth:`ForceQP.update_rows`): the row's
    value and its first two derivatives are the ball's, not an approximation. ``until`` (s):
    the row is kept for ``t <= until`` (a spec's ``always[0:b]``), inactive after.
    """

    normal: tuple[float, float, float]
    offset: float
    label: str
    center: tuple[float, float, float] | None = None
    radius: float = 0.0
    inside: bool = False
    until: float = math.inf
    #: an axis-aligned box ``(lo, hi)`` to stay outside of (m): the row of its exterior distance
    box: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None
    #: a union of boxes ``((lo, hi), ...)`` to stay inside (m, a corridor): six rows share it,
    #: ``face`` 0-5 (-x, +x, -y, +y, -z, +z) of the box the payload is in
    union: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] | None = None
    face: int = 0

    @property
    def dynamic(self) -> bool:
        """Its row changes with the state or the time (a ball, a box, a corridor, or a window
        that ends)."""
        shaped = self.center is not None or self.box is not None or self.union is not None
        return shaped or math.isfinite(self.until)


#: A safety slack above this (m/s^2) after the weighted solve starts the lexicographic one.
SAFETY_TOL = 1e-7
#: An inactive safety row's value h (m): its bound is then far below anything reachable.
INACTIVE_H = 1e6


class ForceResult(NamedTuple):
    """One solve: forces (N, 3) world N, the acceleration they give (world, m/s^2, with d),
    the mission row's slack (m/s^2), the largest safety slack, daqp's exit flag, solve time
    (us), psi_1, which limits bind (counts of UAVs at their rate, cone, thrust bound), and
    whether the allocation's forces were exact (returned without a solve). A NamedTuple: an
    immutable typed record built every step, at a fifth of a frozen dataclass's cost."""

    forces: np.ndarray
    accel: tuple[float, float, float]
    slack: float
    safety_slack: float
    status: int
    solve_us: float
    psi1: float
    at_rate: int
    at_cone: int
    at_thrust: int
    exact: bool = False


@dataclass(frozen=True)
class ForceQPArrays:
    """The arrays of a compiled :class:`ForceQP`'s step (``kernels.force_setup`` and
    ``force_step``; the fused step copies them into its arena), named as the kernels' arguments:
    the step's inputs and constants, the model's constants, the blocks of ``M^-1 B`` (6, N, 3),
    ``M^-1`` (6, 6), the safety rows' normals (S, 3) and offsets (S,), the tilt cone's faces,
    the static force bounds (2, N, 3), the QP's rows, Hessian, linear cost and bounds, the work
    rows, the least-distance form's constants and arrays, the solution, the thrust caps and the
    step's outputs."""

    inp: np.ndarray
    consts: np.ndarray
    mconst: np.ndarray
    g3: np.ndarray
    minv: np.ndarray
    normals: np.ndarray
    offsets: np.ndarray
    cone: np.ndarray
    static: np.ndarray
    a: np.ndarray
    h: np.ndarray
    f: np.ndarray
    bl: np.ndarray
    bu: np.ndarray
    work: np.ndarray
    ldp: np.ndarray
    lm: np.ndarray
    lb: np.ndarray
    x: np.ndarray
    zmax: np.ndarray
    out: np.ndarray


class ForceQP:
    """The per-step QP over the UAV forces (see module docstring).

    Parameters
    ----------
    model : PayloadModel
        The controller's model of the plant.
    options : HOCBFOptions
        The HOCBF row's settings (class-K, margin, slack weights).
    limits : ForceLimits
    safety : sequence of SafetyRow
        Implicit half-spaces (ground, envelope), each with its own soft row.
    dt : float
        Control period, s (for the rate bound).
    """

    def __init__(
        self,
        model: PayloadModel,
        options: HOCBFOptions,
        limits: ForceLimits,
        safety: Sequence[SafetyRow] = (),
        dt: float = 0.02,
        translation_weight: float = 1.0,
        regularisation: float = 1e-2,
        safety_weight: float = 100.0,
        attitude_weight: float = 1000.0,
        accel_box: float = BIG,
        trust_weight: float = 10.0,
        compiled: bool | None = None,
        least_distance: bool = True,
    ) -> None:
        try:
            import daqp
        except ImportError:
            raise BackendUnavailable("the QP solver daqp is not installed: pip install daqp") from None
        n = model.n
        if len(limits.max_force) != n:
            raise ScenarioError(f"force limits for {len(limits.max_force)} UAVs, the system has {n}")
        if not 0.0 < limits.max_tilt < math.pi / 2:
            raise ScenarioError(f"max tilt must be in (0, 90) deg, got {math.degrees(limits.max_tilt):g}")
        self.model, self.options, self.limits, self.dt = model, options, limits, float(dt)
        self.safety = tuple(safety)
        self.n = n
        g = model.mass_matrix_inv @ model.B  # (6, 3N)
        self._g3 = np.ascontiguousarray(g.reshape(6, n, 3))  # per UAV block, for G blkdiag(R0^T)
        self._minv = np.ascontiguousarray(model.mass_matrix_inv)
        self._wt, self._eps = translation_weight, regularisation
        ns = len(self.safety)
        # variables: forces, mission slack, safety slacks, trust-region slack
        self.nv = 3 * n + 1 + ns + 1
        self._tr = 3 * n + 1 + ns  # index of the trust-region slack
        self.accel_box = float(accel_box)
        self._build_limits()
        self._eps_eye = 2.0 * regularisation * np.eye(3 * n)
        self._rho_att = attitude_weight * options.slack_weight
        self._rate = np.full((n, 3), limits.max_rate * self.dt)  # per-step bound, column 2 fixed
        self._normals = np.array([r.normal for r in self.safety], dtype=float).reshape(-1, 3)
        self._offsets = np.array([r.offset for r in self.safety], dtype=float)
        self._dynamic = tuple(k for k, r in enumerate(self.safety) if r.dynamic)
        #: rows released by a set-down (:meth:`release_rows_behind`), inactive from then on
        self.released: set[int] = set()
        #: per corridor (its boxes): the index of the box whose faces are the rows
        self.corridor_box: dict[tuple, int] = {}
        #: each corridor once (its six rows share it) with the end of its window, s
        self._corridors = tuple(dict.fromkeys((r.union, r.until) for r in self.safety if r.union is not None))
        self.corridor_switches = 0  #: times a corridor's rows moved to another box
        self.lexicographic = True  #: safety rows met exactly whenever the hard limits allow
        self.hard_solves = 0  #: steps the lexicographic solve ran
        self.hard_failed = 0  #: of those, steps where no force within the hard limits met them
        self._build_rows(safety_weight, trust_weight)
        # the compiled set-up's inputs and constants (control/kernels.py)
        self.compiled = JIT_AVAILABLE if compiled is None else bool(compiled and JIT_AVAILABLE)
        self._inp = np.zeros(INPUT_SIZE)
        self._mconst = model_constants(model)
        self._consts = np.array([
            options.k1, options.k2, limits.max_rate * self.dt, limits.max_turn * self.dt, limits.min_lift,
            self.accel_box, translation_weight, regularisation, self._rho_att, BIG, limits.turn_thrust,
        ])  # fmt: skip
        self._work = np.zeros((7, max(3, 3 * n)))
        self._daqp = daqp
        self._model: Any = None
        self.safety_gains = (options.k1, options.k2)
        self._x = np.zeros(self.nv)
        self._out = np.zeros(OUT_SIZE)
        self._ldp = self._ldp_setup() if self.compiled and least_distance else None

    def _build_limits(self) -> None:
        """The hard limits as arrays: the tilt cone's faces (inscribed), the thrust boxes."""
        limits, n = self.limits, self.n
        faces = limits.faces
        tan_in = math.tan(limits.max_tilt) * math.cos(math.pi / faces)
        #: tan of the tilt cone inscribed in the polygon of faces (the fallback's cap)
        self.tan_cone = tan_in
        angles = [2.0 * math.pi * k / faces for k in range(faces)]
        self._cone = np.array([[math.cos(a), math.sin(a), -tan_in] for a in angles])
        self._zmax = np.array([f * math.cos(limits.max_tilt) for f in limits.max_force])
        self._xymax = np.array([f * math.sin(limits.max_tilt) for f in limits.max_force])
        self._static_lo = np.column_stack([-self._xymax, -self._xymax, np.full(n, limits.min_lift)])
        self._static_hi = np.column_stack([self._xymax, self._xymax, self._zmax])
        self._static = np.ascontiguousarray(np.stack([self._static_lo, self._static_hi]))

    def _build_rows(self, safety_weight: float, trust_weight: float) -> None:
        """The general rows (mission, safety, trust region: 2 per axis, cones), their bounds and
        the slacks' weights, before any step writes the state's part."""
        n, ns, faces, options = self.n, len(self.safety), self.limits.faces, self.options
        # general rows: mission, safety, trust region (2 per axis), cones
        self._box0 = 1 + ns
        self._cone0 = self._box0 + 6
        self.m_rows = self._cone0 + faces * n
        self._a = np.zeros((self.m_rows, self.nv))
        for i in range(n):
            self._a[self._cone0 + faces * i : self._cone0 + faces * (i + 1), 3 * i : 3 * i + 3] = self._cone
        self._a[0, 3 * n] = 1.0
        for k in range(ns):
            self._a[1 + k, 3 * n + 1 + k] = 1.0
        for k in range(3):
            self._a[self._box0 + 2 * k, self._tr] = -1.0  # a_k - s <= v_k + T
            self._a[self._box0 + 2 * k + 1, self._tr] = 1.0  # a_k + s >= v_k - T
        self._bu = np.full(self.nv + self.m_rows, BIG)
        self._bl = np.full(self.nv + self.m_rows, -BIG)
        self._bu[self.nv + self._cone0 :] = 0.0  # cone rows: <= 0
        self._bl[3 * n : self.nv] = 0.0  # slacks >= 0
        self._h = np.zeros((self.nv, self.nv))
        self._f = np.zeros(self.nv)
        self._h[3 * n, 3 * n] = 2.0 * options.slack_weight
        self._f[3 * n] = options.slack_weight_linear
        for k in range(ns):
            j = 3 * n + 1 + k
            self._h[j, j] = 2.0 * safety_weight * options.slack_weight
            self._f[j] = safety_weight * options.slack_weight_linear
        self._h[self._tr, self._tr] = 2.0 * trust_weight * options.slack_weight
        self._f[self._tr] = trust_weight * options.slack_weight_linear

    def _ldp_setup(self) -> DaqpLdp | None:
        """The least-distance form of the QP (:func:`payloadstl.control.kernels.force_step`):
        its constants and arrays, and a daqp workspace over them; None without daqp's C API."""
        nf, nv = 3 * self.n, self.nv
        ms = nv - nf
        # H_F = Rb H0 Rb^T: H0 is H_F at R0 = I, where A_t = G_t and A_r = G_r
        g = self._g3.reshape(6, nf)
        h0 = 2.0 * (self._wt * g[:3].T @ g[:3] + self._rho_att * g[3:].T @ g[3:]) + self._eps_eye
        try:
            w = np.linalg.inv(np.linalg.cholesky(h0).T)  # H0 = U^T U, W = U^-1 (upper)
        except np.linalg.LinAlgError:
            return None
        hs = np.diag(self._h)[nf:].copy()
        if not (np.all(np.isfinite(hs)) and np.all(hs > 0.0)):
            return None  # a slack without a quadratic weight: the world QP (daqp regularises it)
        ldp = np.zeros((2 * nf + 7, nv))  # kernels.force_step: constants, then the step's T
        ldp[:nf, :nf] = np.triu(w)
        ldp[nf + 3, :ms] = np.sqrt(hs)
        ldp[nf + 4, :ms] = -self._f[nf:] / hs
        self._ldp_c = ldp
        self._lm = np.zeros((self.m_rows + nf, nv))
        self._lb = np.zeros((2, ms + self.m_rows + nf))
        solver = daqp_c.load(self._lm, self._lb[0], self._lb[1], ms)
        if solver is not None:
            # the kernel's arguments around the step's own (state, inputs, forces), built once
            self._ldp_head = (solver.addresses, solver.result_i32, EXITFLAG_INT32)
            self._ldp_tail = (
                self._consts, self._g3, self._minv, self._normals, self._offsets, self._cone, self._static,
                self._a, self._h, self._f, self._bl, self._bu, self._work, self._ldp_c, self._lm, self._lb,
                solver.z, self._x, self._zmax, self._out,
            )  # fmt: skip
        return solver

    @property
    def least_distance(self) -> bool:
        """Whether the step runs in its least-distance form on daqp's C API (``force_step``)."""
        return self._ldp is not None

    @property
    def dynamic_rows(self) -> bool:
        """Whether some safety row moves with the state (:meth:`update_rows` each step)."""
        return bool(self._dynamic)

    def kernel_arrays(self) -> ForceQPArrays:
        """The compiled step's arrays (:class:`ForceQPArrays`; the least-distance form's only
        when :attr:`least_distance`)."""
        if self._ldp is None:
            raise ValueError("the force QP has no least-distance form (daqp's C API or numba missing)")
        return ForceQPArrays(
            self._inp, self._consts, self._mconst, self._g3, self._minv, self._normals.reshape(-1, 3),
            self._offsets.reshape(-1), self._cone, self._static, self._a, self._h, self._f, self._bl,
            self._bu, self._work, self._ldp_c, self._lm, self._lb, self._x, self._zmax, self._out,
        )  # fmt: skip

    def update_rows(
        self,
        t: float,
        pos: np.ndarray,
        vel: np.ndarray,
        normals: np.ndarray | None = None,
        offsets: np.ndarray | None = None,
    ) -> None:
        """Write the dynamic safety rows of time ``t`` (s) at the estimated position ``pos``
        and velocity ``vel`` (world, m, m/s) into ``normals, offsets`` (default: this QP's).

        A ball's row: ``u = (r - c) / |r - c|``; outside it ``h = |r - c| - R``,
        ``h'' = u . a + |v_perp|^2 / |r - c|``; the row ``-n . a >= (k1 + k2) n . v - k1 k2 h_eff``
        with ``n = -u`` and ``h_eff = h + |v_perp|^2 / (k1 k2 |r - c|)`` is exactly
        ``h'' + (k1 + k2) h' + k1 k2 h >= 0`` (inside: ``n = u``, the curvature term's sign flips).
        """
        if not self._dynamic:
            return
        nrm = self._normals if normals is None else normals
        off = self._offsets if offsets is None else offsets
        k1, k2 = self.safety_gains
        kk = k1 * k2
        px, py, pz = float(pos[0]), float(pos[1]), float(pos[2])
        vx, vy, vz = float(vel[0]), float(vel[1]), float(vel[2])
        for union, until in self._corridors:
            if t <= until:
                self._corridor_step(union, (px, py, pz), (vx, vy, vz))
        for k in self._dynamic:
            row = self.safety[k]
            if t > row.until or k in self.released:
                nx, ny, nz = row.normal
                nrm[k, 0], nrm[k, 1], nrm[k, 2] = nx, ny, nz
                off[k] = nx * px + ny * py + nz * pz + INACTIVE_H
                continue
            if row.union is not None:
                lo, hi = row.union[self.corridor_box[row.union]]
                axis, upper = divmod(row.face, 2)
                n = [0.0, 0.0, 0.0]
                n[axis] = 1.0 if upper else -1.0
                nrm[k, 0], nrm[k, 1], nrm[k, 2] = n
                off[k] = hi[axis] if upper else -lo[axis]
                continue
            if row.box is not None:
                nx, ny, nz, h = _box_row(row.box, (px, py, pz), (vx, vy, vz), kk)
                nrm[k, 0], nrm[k, 1], nrm[k, 2] = nx, ny, nz
                off[k] = nx * px + ny * py + nz * pz + h
                continue
            if row.center is None:
                nrm[k, 0], nrm[k, 1], nrm[k, 2] = row.normal
                off[k] = row.offset
                continue
            dx, dy, dz = px - row.center[0], py - row.center[1], pz - row.center[2]
            rho = math.sqrt(dx * dx + dy * dy + dz * dz)
            if rho < 1e-9:  # at the centre: any direction (the row is then far from met or far from binding)
                ux, uy, uz, rho = 0.0, 0.0, 1.0, 1e-9
            else:
                ux, uy, uz = dx / rho, dy / rho, dz / rho
            vr = ux * vx + uy * vy + uz * vz
            bend = max(0.0, vx * vx + vy * vy + vz * vz - vr * vr) / (kk * rho)
            if row.inside:
                nx, ny, nz, h = ux, uy, uz, row.radius - rho - bend
            else:
                nx, ny, nz, h = -ux, -uy, -uz, rho - row.radius + bend
            nrm[k, 0], nrm[k, 1], nrm[k, 2] = nx, ny, nz
            off[k] = nx * px + ny * py + nz * pz + h

    def _corridor_step(
        self,
        boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...],
        p: tuple[float, float, float],
        v: tuple[float, float, float],
    ) -> None:
        """Choose the box of a corridor whose faces are its rows at position ``p``, velocity
        ``v`` (world m, m/s).

        The first time: the box the payload is deepest in. Then the rows move to another box
        only when the payload is deeper in it (by 1 cm, against chatter) and every face of it
        already meets its first-order condition ``h >= 0``, ``h' + k1 h >= 0`` (so that the new
        rows start feasible: docs/controller.md, "Corridors"). While in the overlap of two
        boxes the payload is inside both, so the switch never leaves the union.
        """
        k1 = self.safety_gains[0]

        def depth(b: tuple) -> float:
            lo, hi = b
            return min(p[0] - lo[0], hi[0] - p[0], p[1] - lo[1], hi[1] - p[1], p[2] - lo[2], hi[2] - p[2])

        def ready(b: tuple) -> bool:
            lo, hi = b
            for i in range(3):
                if p[i] - lo[i] < 0.0 or hi[i] - p[i] < 0.0:
                    return False
                if v[i] + k1 * (p[i] - lo[i]) < 0.0 or -v[i] + k1 * (hi[i] - p[i]) < 0.0:
                    return False
            return True

        depths = [depth(b) for b in boxes]
        now = self.corridor_box.get(boxes)
        if now is None:
            self.corridor_box[boxes] = int(np.argmax(depths))
            return
        best = max(
            (j for j in range(len(boxes)) if j != now and depths[j] > depths[now] + 0.01 and ready(boxes[j])),
            key=lambda j: depths[j],
            default=None,
        )
        if best is not None:
            self.corridor_box[boxes] = best
            self.corridor_switches += 1

    def time_to_rows(self, pos: np.ndarray, vel: np.ndarray) -> float:
        """s until velocity ``vel`` carries position ``pos`` (world m, m/s) onto the nearest
        safety row as last written (inf: none ahead)."""
        if not self.safety:
            return math.inf
        h = self._offsets - self._normals @ pos
        closing = self._normals @ vel
        ahead = closing > 0.1
        return float(np.min(np.maximum(h[ahead], 0.0) / closing[ahead])) if ahead.any() else math.inf

    def release_rows_behind(self, pos: np.ndarray, depth: float) -> None:
        """Make inactive every safety row ``pos`` lies more than ``depth`` (m) past, but the
        ground's (a set-down, docs/controller.md: such a row cannot be restored, and holding it
        pits the UAVs against the wind again; the ground row is the fall)."""
        h = self._offsets - self._normals @ pos
        for k in np.flatnonzero(h < -depth):
            if self._normals[k, 2] < -0.99 and self.safety[k].label.startswith("ground"):
                continue
            self._offsets[k] = float(self._normals[k] @ pos) + INACTIVE_H
            self.released.add(int(k))  # a dynamic row stays released: update_rows skips it

    def _hard_safety(
        self,
        state: PayloadState,
        fr3: np.ndarray,
        prev: np.ndarray,
        first: ForceResult,
        bv: BarrierValue,
        grad: tuple[float, float, float],
        rhs: float,
        v_nom: tuple[float, float, float],
        d_hat: tuple[float, float, float],
    ) -> ForceResult:
        """The lexicographic second solve: the same QP with every safety slack fixed at 0 (the
        safety rows hard, beside the hard actuator limits); its solution when one exists, else
        ``first`` (the weighted solve's: no force within the limits meets every safety row)."""
        t0 = time.perf_counter()
        self.hard_solves += 1
        nf, ns = 3 * self.n, len(self.safety)
        if self.compiled:
            force_setup(
                state.rotation, state.angular_velocity, state.position, state.velocity, self._mconst,
                self._inp, fr3, prev, self._consts, self._g3, self._minv, self._normals, self._offsets,
                self._cone, self._static, self._a, self._h, self._f, self._bl, self._bu, self._work,
            )  # fmt: skip
        else:
            self._setup_reference(state, bv.active, grad, rhs, v_nom, d_hat, prev, fr3)
        bu = self._bu.copy()
        bu[nf + 1 : nf + 1 + ns] = 0.0
        model = self._daqp.Model()
        flag, _ = model.setup(self._h, self._f, self._a, bu, self._bl)
        x = None
        if flag >= 0:
            sol = model.solve()
            x, flag = sol[0], int(sol[2])
        us = first.solve_us + (time.perf_counter() - t0) * 1e6
        if x is None or flag < 0 or not math.isfinite(float(x.sum())):
            self.hard_failed += 1
            return first._replace(solve_us=us)
        slack, _ = self._slacks(x)
        return self._result(x[:nf].reshape(self.n, 3).copy(), prev, slack, 0.0, int(flag), us, first.psi1)

    # ------------------------------------------------------------------ pieces
    def _binding(self, forces: np.ndarray, prev: np.ndarray, rate: np.ndarray) -> tuple[int, int, int]:
        """UAVs at their rate or turn bound, on their cone, at their thrust bound."""
        tol = 1e-6
        at_rate = int(((np.abs(forces - prev) >= rate - tol).any(axis=1)).sum())
        at_cone = int(((forces @ self._cone.T) >= -tol).any(axis=1).sum())
        fz = forces[:, 2]
        at_thrust = int(((fz <= self.limits.min_lift + tol) | (fz >= self._zmax - tol)).sum())
        return at_rate, at_cone, at_thrust

    def maps(self, state: PayloadState) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(A_t (3, 3N), c_t (3,), A_r (3, 3N), c_r (3,))`` at ``state`` (see module docstring)."""
        r = state.rotation
        (_, _, _), (_, _, _), (r20, r21, r22) = r.tolist()
        c = self._minv @ np.array(self.model.b0_terms(r20, r21, r22, *state.angular_velocity.tolist()))
        # G blkdiag(R0^T): each (3, 3) block G_i becomes G_i R0^T
        g = (self._g3 @ r.T).reshape(6, -1)
        return r @ g[:3], r @ c[:3], g[3:], c[3:]

    def solve(
        self,
        state: PayloadState,
        bv: BarrierValue,
        v_nom: tuple[float, float, float],
        d_hat: tuple[float, float, float],
        f_prev: np.ndarray,
        f_ref: np.ndarray,
    ) -> ForceResult:
        """UAV forces (world, N, (N, 3)) for the estimated ``state`` (:meth:`solve_weighted`),
        then, when a safety row took slack, the lexicographic solve: the safety rows hard
        (:meth:`_hard_safety`), so that a safety row is met exactly whenever the actuator
        limits allow, whatever the reach, the trust region or the nominal ask."""
        res = self.solve_weighted(state, bv, v_nom, d_hat, f_prev, f_ref)
        if self.lexicographic and res.safety_slack > SAFETY_TOL:
            n = self.n
            prev = np.ascontiguousarray(np.asarray(f_prev, dtype=float).reshape(n, 3))
            fr3 = np.ascontiguousarray(np.asarray(f_ref, dtype=float).reshape(n, 3))
            grad, rhs = (0.0, 0.0, 0.0), 0.0
            if bv.active:
                vel = state.velocity
                grad, rhs, _ = hocbf_row(bv, (float(vel[0]), float(vel[1]), float(vel[2])), self.options)
            res = self._hard_safety(state, fr3, prev, res, bv, grad, rhs, v_nom, d_hat)
        return res

    def solve_weighted(
        self,
        state: PayloadState,
        bv: BarrierValue,
        v_nom: tuple[float, float, float],
        d_hat: tuple[float, float, float],
        f_prev: np.ndarray,
        f_ref: np.ndarray,
    ) -> ForceResult:
        """UAV forces (world, N, (N, 3)) for the estimated ``state``: the one weighted QP.

        ``v_nom`` the nominal payload acceleration (world, m/s^2), ``d_hat`` the disturbance
        estimate (world, m/s^2), ``f_prev`` the previous forces (rate bound), ``f_ref`` the
        allocation's forces for ``v_nom - d_hat``. The attitude target is the angular
        acceleration ``f_ref`` gives: the 6-DOF allocation's attitude PD (exact), or the
        zero dynamics of the paper's translational allocation.
        """
        t0 = time.perf_counter()
        n, nf = self.n, 3 * self.n
        prev = np.asarray(f_prev, dtype=float).reshape(n, 3)
        fr3 = np.asarray(f_ref, dtype=float).reshape(n, 3)
        psi1 = math.inf
        grad, rhs = (0.0, 0.0, 0.0), 0.0
        if bv.active:
            vel = state.velocity
            grad, rhs, psi1 = hocbf_row(bv, (float(vel[0]), float(vel[1]), float(vel[2])), self.options)
        if self.compiled:
            inp = self._inp
            inp[:] = [*d_hat, *v_nom, *grad, rhs, 1.0 if bv.active else 0.0]
            if not fr3.flags.c_contiguous:
                fr3 = np.ascontiguousarray(fr3)
            if not prev.flags.c_contiguous:
                prev = np.ascontiguousarray(prev)
            if self._ldp is not None:
                done = self._solve_ldp(self._ldp, state, inp, fr3, prev, psi1, t0)
                if done is not None:
                    return done
            shortcut = force_setup(
                state.rotation, state.angular_velocity, state.position, state.velocity, self._mconst,
                inp, fr3, prev, self._consts, self._g3, self._minv, self._normals, self._offsets,
                self._cone, self._static, self._a, self._h, self._f, self._bl, self._bu, self._work,
            )  # fmt: skip
        else:
            shortcut = self._setup_reference(state, bv.active, grad, rhs, v_nom, d_hat, prev, fr3)
        finite = (
            math.isfinite(float(self._bl.sum()) + float(self._bu.sum()))
            and math.isfinite(float(state.position.sum()) + float(state.velocity.sum()))
        )
        if not finite:  # a non-finite state, row or bound is a failed step, never "met"
            us = (time.perf_counter() - t0) * 1e6
            return self._result(self._fallback(fr3), prev, math.nan, math.nan, int(NONFINITE_FLAG), us, psi1)
        if shortcut:
            res = self._result(fr3.copy(), prev, 0.0, 0.0, 1, (time.perf_counter() - t0) * 1e6, psi1)
            return res._replace(exact=True)
        if self._model is None:
            self._model = self._daqp.Model()
            flag, _ = self._model.setup(self._h, self._f, self._a, self._bu, self._bl)
            if flag < 0:
                raise ScenarioError(f"daqp setup failed with exit flag {flag}")
        else:
            self._model.update(H=self._h, f=self._f, A=self._a, bupper=self._bu, blower=self._bl)
        x, _, flag, _ = self._model.solve()
        solve_us = (time.perf_counter() - t0) * 1e6
        if flag < 0 or not math.isfinite(float(x.sum())):
            return self._result(self._fallback(fr3), prev, math.nan, math.nan, int(flag), solve_us, psi1)
        slack, s_safe = self._slacks(x)
        return self._result(x[:nf].reshape(n, 3).copy(), prev, slack, s_safe, int(flag), solve_us, psi1)

    def _solve_ldp(
        self,
        ldp: DaqpLdp,
        state: PayloadState,
        inp: np.ndarray,
        fr3: np.ndarray,
        prev: np.ndarray,
        psi1: float,
        t0: float,
    ) -> ForceResult | None:
        """:meth:`solve` through daqp's C API on the least-distance form (one kernel call); None
        when daqp's workspace is not laid out as :mod:`.daqp_c` knows (the caller then solves
        with ``daqp.Model``, from now on)."""
        x, out, n, nf = self._x, self._out, self.n, 3 * self.n
        code = force_step(
            *self._ldp_head, state.rotation, state.angular_velocity, state.position, state.velocity,
            self._mconst, inp, fr3, prev, *self._ldp_tail,
        )  # fmt: skip
        if code == 0:  # the allocation is exact: the read-out is in out
            o = out.tolist()
            return ForceResult(fr3.copy(), (o[0], o[1], o[2]), 0.0, 0.0, 1, (time.perf_counter() - t0) * 1e6,
                               psi1, int(o[3]), int(o[4]), int(o[5]), True)  # fmt: skip
        if code == 2:  # the first solve: daqp's set-up on the arrays just written
            flag = ldp.setup()
            if flag == -100:
                self._ldp = None
                return None
            if ldp.ready:
                ldp_solution(self._ldp_c, ldp.z, x)
            out[6] = flag  # a failed set-up is tried again at the next solve
            out[9] = 1.0 if math.isfinite(float(x.sum())) else 0.0
        o = out.tolist()
        flag = int(o[6])
        solve_us = (time.perf_counter() - t0) * 1e6
        if flag < 0 or o[9] == 0.0:
            return self._result(self._fallback(fr3), prev, math.nan, math.nan, flag, solve_us, psi1)
        if code == 2:
            slack, s_safe = self._slacks(x)
            return self._result(x[:nf].reshape(n, 3).copy(), prev, slack, s_safe, flag, solve_us, psi1)
        return ForceResult(x[:nf].reshape(n, 3).copy(), (o[0], o[1], o[2]), o[7], o[8], flag, solve_us, psi1,
                           int(o[3]), int(o[4]), int(o[5]))  # fmt: skip

    def _slacks(self, x: np.ndarray) -> tuple[float, float]:
        """The mission row's slack and the largest safety slack (m/s^2, >= 0) of a solution."""
        nf, ns = 3 * self.n, len(self.safety)
        return max(0.0, float(x[nf])), (max(0.0, float(x[nf + 1 : nf + 1 + ns].max())) if ns else 0.0)

    def _fallback(self, fr3: np.ndarray) -> np.ndarray:
        """The forces of a failed solve (counted as a failure): the exact allocation clipped to
        the step's bounds, then its horizontal part shortened into the tilt cone.

        Inside the cone and the static bounds, these forces lie inside the next step's bounds
        (which are centred on them): its hard constraints are feasible again. Clipped to the
        box alone (before), a force outside the cone left every following step infeasible.
        """
        n, nf = self.n, 3 * self.n
        lo, hi = self._bl[:nf].reshape(n, 3), self._bu[:nf].reshape(n, 3)
        forces = np.clip(fr3, lo, hi)
        fz = np.maximum(forces[:, 2], self.limits.min_lift)
        forces[:, 2] = fz
        tan_in = self.tan_cone
        xy = np.hypot(forces[:, 0], forces[:, 1])
        scale = np.minimum(1.0, tan_in * fz / np.maximum(xy, 1e-300))
        forces[:, :2] *= scale[:, None]
        return forces

    def _result(
        self,
        forces: np.ndarray,
        prev: np.ndarray,
        slack: float,
        s_safe: float,
        flag: int,
        us: float,
        psi1: float,
    ) -> ForceResult:
        """The result of a step: the acceleration of ``forces`` and the limits they are at."""
        if self.compiled:
            ax, ay, az, at_rate, at_cone, at_thrust = force_readout(
                forces.reshape(-1), prev, self._cone, self._zmax, self.limits.min_lift, self._work
            )
            acc = (ax, ay, az)
        else:
            at, ct_d, rate = self._ref_at, self._ref_ctd, self._ref_rate
            a = at @ forces.reshape(-1) + ct_d
            acc = (float(a[0]), float(a[1]), float(a[2]))
            at_rate, at_cone, at_thrust = self._binding(forces, prev, rate)
        return ForceResult(forces, acc, slack, s_safe, flag, us, psi1, at_rate, at_cone, at_thrust)

    def _setup_reference(
        self,
        state: PayloadState,
        active: bool,
        grad: tuple[float, float, float],
        rhs: float,
        v_nom: tuple[float, float, float],
        d_hat: tuple[float, float, float],
        prev: np.ndarray,
        fr3: np.ndarray,
    ) -> bool:
        """The QP of one step, written with numpy into ``_h, _f, _a, _bl, _bu`` (the reference
        of :func:`payloadstl.control.kernels.force_setup`); True when the allocation's
        forces keep every limit and row, and are then the optimum (no solve)."""
        n, ns = self.n, len(self.safety)
        nf = 3 * n
        nv = self.nv
        at, ct, ar, _ = self.maps(state)
        ct_d = ct + np.asarray(d_hat, dtype=float)
        vn = np.asarray(v_nom, dtype=float)
        bl, bu, a = self._bl, self._bu, self._a
        fr = fr3.reshape(-1)
        vel = state.velocity
        if active:
            g = np.asarray(grad)
            a[0, :nf] = g @ at
            bl[nv] = rhs - float(g @ ct_d)
        else:
            a[0, :nf] = 0.0
            bl[nv] = -BIG
        # safety rows: h = offset - n . r >= 0, h'' + (k1 + k2) h' + k1 k2 h >= 0
        if ns:
            k1, k2 = self.safety_gains
            normals = self._normals
            a[1 : 1 + ns, :nf] = -(normals @ at)
            hval = self._offsets - normals @ state.position
            bl[nv + 1 : nv + 1 + ns] = normals @ (ct_d + (k1 + k2) * vel) - (k1 * k2) * hval
        # bounds: thrust interval, rate, turn rate, cone extent
        lim = self.limits
        step = lim.max_rate * self.dt
        f_turn = turn_force(prev[:, 2], lim.min_lift, lim.turn_thrust)
        turn = np.minimum(step, (lim.max_turn * self.dt) * f_turn)
        rate = self._rate.copy()
        rate[:, 0] = turn
        rate[:, 1] = turn
        lo = np.maximum(prev - rate, self._static_lo)
        hi = np.minimum(prev + rate, self._static_hi)
        empty = lo > hi  # the previous force outside the static limits: static bounds only
        if empty.any():
            lo = np.where(empty, self._static_lo, lo)
            hi = np.where(empty, self._static_hi, hi)
        bl[:nf] = lo.reshape(-1)
        bu[:nf] = hi.reshape(-1)
        self._ref_at, self._ref_ctd, self._ref_rate = at, ct_d, rate
        # the exact allocation of the request, when it keeps every limit and meets every row, is
        # the optimum (zero tracking, attitude and regularisation cost, zero slacks): no solve
        if (
            (fr3 >= lo - 1e-12).all()
            and (fr3 <= hi + 1e-12).all()
            and (fr3 @ self._cone.T <= 1e-12).all()
            and float(a[0, :nf] @ fr) >= bl[nv] - 1e-12
            and (not ns or (a[1 : 1 + ns, :nf] @ fr >= bl[nv + 1 : nv + 1 + ns] - 1e-12).all())
            and (np.abs(at @ fr + ct_d - vn) <= self.accel_box).all()
        ):
            return True
        # cost: 2 (w_t A_t^T A_t + rho_a A_r^T A_r + eps I), -2 (w_t A_t^T (v_nom - c_t - d)
        # + (rho_a A_r^T A_r + eps I) F_ref): the attitude target is A_r F_ref
        h, f = self._h, self._f
        h_att = (2.0 * self._rho_att) * (ar.T @ ar) + self._eps_eye
        h[:nf, :nf] = (2.0 * self._wt) * (at.T @ at) + h_att
        f[:nf] = (-2.0 * self._wt) * (at.T @ (vn - ct_d)) - h_att @ fr
        # trust region: |a - v_nom| <= T per axis (soft, above the mission row)
        b0 = self._box0
        a[b0 : b0 + 6 : 2, :nf] = at
        a[b0 + 1 : b0 + 6 : 2, :nf] = at
        rel = vn - ct_d
        bu[nv + b0 : nv + b0 + 6 : 2] = rel + self.accel_box
        bl[nv + b0 + 1 : nv + b0 + 6 : 2] = rel - self.accel_box
        return False


def _box_row(
    box: tuple[tuple[float, float, float], tuple[float, float, float]],
    p: tuple[float, float, float],
    v: tuple[float, float, float],
    kk: float,
) -> tuple[float, float, float, float]:
    """``(n, h_eff)`` of the row that keeps ``p`` outside ``box`` (see :meth:`ForceQP.update_rows`).

    The exterior distance ``h = |p - q|``, ``q = clamp(p, lo, hi)``, is a face's distance, an
    edge's (a cylinder's) or a corner's (a ball's): with ``u = (p - q)/h`` and ``v_f`` the
    velocity along the axes where ``p`` is outside, ``h' = u . v`` and
    ``h'' = u . a + (|v_f|^2 - (u . v)^2) / h``. Inside (h = 0 on the surface or below) the
    nearest face's outward normal and the negative distance to it ask the payload out.
    """
    lo, hi = box
    d = [0.0, 0.0, 0.0]
    free2 = 0.0
    for i in range(3):
        if p[i] < lo[i]:
            d[i] = p[i] - lo[i]
            free2 += v[i] * v[i]
        elif p[i] > hi[i]:
            d[i] = p[i] - hi[i]
            free2 += v[i] * v[i]
    rho = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
    if rho > 1e-9:
        u = (d[0] / rho, d[1] / rho, d[2] / rho)
        vr = u[0] * v[0] + u[1] * v[1] + u[2] * v[2]
        return -u[0], -u[1], -u[2], rho + max(0.0, free2 - vr * vr) / (kk * rho)
    # on the surface or inside: the nearest face
    best, axis, sign = math.inf, 2, 1.0
    for i in range(3):
        for gap, s in ((p[i] - lo[i], -1.0), (hi[i] - p[i], 1.0)):
            if gap < best:
                best, axis, sign = gap, i, s
    n = [0.0, 0.0, 0.0]
    n[axis] = -sign  # the row's normal points into the box (n . r <= offset keeps r outside)
    return n[0], n[1], n[2], -best


@dataclass(frozen=True)
class Capability:
    """Accelerations the UAVs can give the payload held level at hover, within their limits (m/s^2).

    ``horizontal`` is the smallest over eight headings; ``up`` and ``down`` vertical.
    """

    horizontal: float
    up: float
    down: float

    @property
    def any_direction(self) -> float:
        """The smallest of the three: a bound any direction can take (m/s^2)."""
        return min(self.horizontal, self.up, self.down)


def capability(model: PayloadModel, limits: ForceLimits, headings: int = 8) -> Capability:
    """The largest steady acceleration in each direction with zero angular acceleration, level.

    A linear programme (scipy's HiGHS) over the UAV forces at the level hover state: the
    thrust interval, the tilt cone and zero payload angular acceleration. On tall rods
    a level payload accelerates sideways only as far as the thrust differential can hold
    the torque of the forces' horizontal part (their lever arm above the composite CoM),
    often far below what the total thrust alone would allow.
    """
    from scipy.optimize import linprog

    n = model.n
    state = PayloadState.hover(model.params, (0.0, 0.0, 0.0))
    c = model.mass_matrix_inv @ model.b0(state)
    g = model.mass_matrix_inv @ model.B  # at level attitude the body and world frames agree
    faces = limits.faces
    tan_in = math.tan(limits.max_tilt) * math.cos(math.pi / faces)
    angles = [2.0 * math.pi * k / faces for k in range(faces)]
    cone = [[math.cos(a), math.sin(a), -tan_in] for a in angles]
    a_ub = np.zeros((faces * n, 3 * n + 1))
    for i in range(n):
        a_ub[faces * i : faces * (i + 1), 3 * i : 3 * i + 3] = cone
    bounds: list[tuple[float | None, float | None]] = []
    for fmax in limits.max_force:
        xy = fmax * math.sin(limits.max_tilt)
        bounds += [(-xy, xy), (-xy, xy), (limits.min_lift, fmax * math.cos(limits.max_tilt))]
    bounds.append((None, None))

    def best(direction: np.ndarray) -> float:
        # A_t F + c_t = a direction, A_r F + c_r = 0; maximise a
        a_eq = np.zeros((6, 3 * n + 1))
        a_eq[:, : 3 * n] = g
        a_eq[:3, 3 * n] = -direction
        b_eq = -c
        cost = np.zeros(3 * n + 1)
        cost[-1] = -1.0
        res = linprog(cost, A_ub=a_ub, b_ub=np.zeros(faces * n), A_eq=a_eq, b_eq=b_eq, bounds=bounds,
                      method="highs")  # fmt: skip
        return float(res.x[-1]) if res.status == 0 else 0.0

    horizontal = min(
        best(np.array([math.cos(2 * math.pi * k / headings), math.sin(2 * math.pi * k / headings), 0.0]))
        for k in range(headings)
    )
    return Capability(horizontal, best(np.array([0.0, 0.0, 1.0])), best(np.array([0.0, 0.0, -1.0])))
