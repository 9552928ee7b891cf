"""The 50 Hz mission controller: state -> barrier -> QP -> allocation -> UAV commands."""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from payloadstl.barriers.compose import INACTIVE, BarrierValue, CompositeBarrier, fade_weight
from payloadstl.barriers.terms import OutsideBallTerm
from payloadstl.control.allocation import Allocation, SixDofAllocation
from payloadstl.control.command import UAVCommand
from payloadstl.control.force_qp import ForceQP
from payloadstl.control.fused import RC, FusedStep
from payloadstl.control.hocbf_qp import HOCBFQP, QPResult, hocbf_row
from payloadstl.control.nominal import NOMINALS, NominalOptions, circulate, moving_tube
from payloadstl.control.step_state import ControllerState
from payloadstl.errors import ParameterError
from payloadstl.model.payload import PayloadState

#: Set-down (the degradation ladder's last rung): descent speed, m/s, and the most it may
#: take when the drift would reach a safety row before the ground.
SET_DOWN_SPEED = 1.0
MAX_SET_DOWN_SPEED = 2.5
#: m past a safety row at which a set-down releases it (ForceQP.release_rows_behind)
RELEASE_DEPTH = 0.3
#: the drift's speed over ground, m/s, beyond which it is braked (gain 1/s): a third or so of
#: the wind's speed taken off the airspeed halves the drag, and the safety rows can still stop it
DRIFT_SPEED = 2.5
DRIFT_BRAKE = 2.0

#: How far ahead (s) the attitude reference's tilt reads a tube's planned acceleration: about
#: the time the payload's attitude loop takes to follow it.
TILT_PREVIEW = 0.5


@dataclass(frozen=True)
class CommandLimits:
    """What the UAVs can follow (docs/controller.md).

    Attributes
    ----------
    max_jerk : float
        Largest change of the commanded payload acceleration per second on infeasible and
        recovery steps, m/s^3 (the UAV attitude loops tilt the thrust at a finite rate).
    recovery_after : float
        b negative for this long (s) starts recovery: a nominal ascending b, damped, until b >= 0.
    """

    max_jerk: float = 30.0
    recovery_after: float = 0.5
    enabled: bool = True  # False: the command is the QP's output as it is (the paper's)
    #: disturbance observer time constant, s (0: off): the lumped acceleration disturbance
    #: d = r'' - v is estimated from the velocity estimate and cancelled in the command
    observer_time: float = 0.0
    circulation_reach: float = 2.0  # m from an obstacle's surface where the nominal circulates


class ControlRecord(NamedTuple):
    """What one controller step decided (world frame, SI).

    An immutable typed record built every control step: a NamedTuple because a frozen
    dataclass's ``__init__`` over these 18 fields costs 2 us, a NamedTuple's 0.3 us.
    """

    t: float
    b: float
    psi1: float
    v: tuple[float, float, float]
    v_nom: tuple[float, float, float]
    slack: float
    status: int
    solve_us: float
    step_us: float
    v_scale: float = 1.0  # share of v kept so that every UAV force stays within its limit
    recovery: bool = False  # b has stayed negative: recovery nominal, slew-limited command
    d_hat: tuple[float, float, float] = (0.0, 0.0, 0.0)  # observed acceleration disturbance, m/s^2
    at_rate: int = 0  # force QP: UAVs whose force change is at the rate bound
    at_cone: int = 0  # force QP: UAVs on their tilt cone
    at_thrust: int = 0  # force QP: UAVs at their minimum lift or maximum force
    safety_slack: float = 0.0  # force QP: largest slack of the implicit safety rows (ground, envelope), m/s^2
    lean: float = 0.0  # tilt of the payload's attitude reference, rad
    frozen: bool = False  # the observer and the lean are frozen (contact)
    exact: bool = False  # force QP: the allocation's forces kept every limit and row, no QP solved


class MissionController:
    """One control step at a time.

    State kept between steps (cleared by :meth:`reset`): the previous command (slew limit),
    when b went negative (recovery), the disturbance observer, and the allocation's lean.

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
        force_limits: Sequence[float] | None = None,
        limits: CommandLimits | None = None,
        min_lift: float | None = None,
        force_qp: ForceQP | None = None,
        fused: bool | None = None,
    ) -> None:
        self.barrier = barrier
        self.qp = qp
        self.allocation = allocation
        self.nominal = nominal
        self._nominal = NOMINALS.get(nominal.kind)
        self.yaw = np.full(n_uavs, float(yaw))
        self.force_limits = None if force_limits is None else np.asarray(force_limits, dtype=float)
        self._limits2 = [] if self.force_limits is None else [float(f) ** 2 for f in self.force_limits]
        lift = 0.0 if min_lift is None else float(min_lift)
        self._min_lift = [lift] * (0 if self.force_limits is None else len(self.force_limits))
        self.limits = limits or CommandLimits()
        self._obstacles = (
            [t for t in barrier.terms if isinstance(t, OutsideBallTerm)] if self.limits.enabled else []
        )
        self._adapt = getattr(allocation, "adapt", None)  # a lean-adapting allocation (6dof)
        self._follow = getattr(allocation, "follow", None)  # a reference that tilts with the force
        self.force_qp = force_qp
        #: the force-QP step in one compiled call (control/fused.py): None (when every part is
        #: one it knows, built at the first step), True (required), False (the readable step)
        self.fused = fused
        self._fused: FusedStep | None = None
        self._fused_built = False
        #: set by :meth:`set_down`: the height (z, m) the payload descends to, mission given up
        self.set_down_height: float | None = None
        self.reset()

    def reset(self) -> None:
        """Forget the previous command (start of a flight)."""
        self._v_prev: tuple[float, float, float] | None = None
        self._t_prev = 0.0
        self._negative_since: float | None = None
        self._d_hat = (0.0, 0.0, 0.0)
        self._vel_prev: tuple[float, float, float] | None = None
        self._sent_prev = (0.0, 0.0, 0.0)  # the acceleration the allocation was last asked for
        self._f_prev: np.ndarray | None = None  # force QP: the previous forces (rate bound)
        reset_allocation = getattr(self.allocation, "reset", None)
        if reset_allocation is not None:
            reset_allocation()
        if self._fused is not None:
            self._fused.reset()

    def nominal_accel(self, state: PayloadState, dominant: int, t: float = 0.0) -> tuple[float, float, float]:
        """v_nom (world, m/s^2) for the current state at time t (s)."""
        return self._nominal(self.nominal, state, self.barrier, dominant, t)

    def step(
        self, t: float, state: PayloadState, contact: bool = False
    ) -> tuple[UAVCommand, ControlRecord, QPResult | None]:
        """Barrier, QP and allocation at time ``t`` (s) for the estimated ``state``.

        With a force QP (the default, docs/controller.md) one QP decides the UAV forces
        within their limits; ``contact`` (the payload rests on something) freezes the
        disturbance observer and the lean; the whole step is then one compiled call
        (:mod:`payloadstl.control.fused`) when the controller knows every part (``fused``),
        else :meth:`_step_forces`, the same equations. Version 2's step (the acceleration QP,
        then the allocation: ``graceful = false`` or ``controller.qp = "acceleration"``) is
        :class:`payloadstl.control.acceleration.AccelerationController`'s.
        """
        if self.force_qp is None:  # version 2's loop: the subclass that flies it
            raise ParameterError(
                "a MissionController needs a force QP; version 2's acceleration QP and allocation "
                "(controller.qp = 'acceleration', graceful = false) is "
                "control.acceleration.AccelerationController"
            )
        if not self._fused_built:
            self._build_fused()
        if self._fused is not None:
            return self._step_fused(self._fused, t, state, contact)
        return self._step_forces(self.force_qp, t, state, contact)

    def _nominal_or_recovery(self, t: float, state: PayloadState, bv: BarrierValue) -> tuple[tuple, bool]:
        """The nominal acceleration (world, m/s^2) and whether recovery has taken over.

        Recovery: b negative for ``limits.recovery_after`` s; the nominal then ascends b
        (capped) with damping. Otherwise the registered nominal, circulating around the
        obstacles it pulls into.
        """
        rx, ry, rz = state.position.tolist()
        vel = state.velocity.tolist()
        lim = self.limits
        if bv.b < 0.0:
            if self._negative_since is None:
                self._negative_since = t
        else:
            self._negative_since = None
        recovery = (
            lim.enabled
            and self._negative_since is not None
            and t - self._negative_since >= lim.recovery_after
        )
        if recovery:  # back into the safe set: ascend b (capped) ...
            gx, gy, gz = bv.grad
            gn = math.sqrt(gx * gx + gy * gy + gz * gz)
            push = min(self.nominal.max_accel, 4.0 * self.nominal.kp * -bv.b) / gn if gn > 0 else 0.0
            if self.force_qp is not None and self.nominal.kind == "pd":
                # ... on top of the PD toward the target, which damps the velocity relative to
                # it (a funnel or tube keeps moving: damping to rest let it run ahead)
                bx, by, bz = self.nominal_accel(state, bv.dominant, t)
            else:  # ... damped to rest (version 2)
                kd = max(self.nominal.kd, 1.0)
                bx, by, bz = -kd * vel[0], -kd * vel[1], -kd * vel[2]
            v_nom = (bx + push * gx, by + push * gy, bz + push * gz)
        else:
            v_nom = self.nominal_accel(state, bv.dominant, t)
        if self._obstacles and self.nominal.kind != "zero":  # around the obstacles, in recovery too
            active = [(o.center, o.radius) for o in self._obstacles if fade_weight(o, t)[0] > 0.0]
            if active:
                v_nom = circulate(v_nom, (rx, ry, rz), active, lim.circulation_reach, self.nominal.max_accel)
        return v_nom, recovery

    def set_down(self, height: float) -> None:
        """The last rung of the degradation ladder (control/degrade.py): from the next step the
        mission row is dropped, the disturbance is no longer fought horizontally (the payload
        drifts with the wind up to ``DRIFT_SPEED``, so that its airspeed, drag and moment fall),
        and the payload descends to ``height`` (z, m) at most ``SET_DOWN_SPEED``; the safety
        rows stay. The readable step flies it (the fused one does not know the mode)."""
        if self._fused is not None:
            self._take_state(self._fused)
        self.set_down_height = float(height)
        self._fused, self._fused_built, self.fused = None, True, False

    def replace_barrier(self, barrier: CompositeBarrier) -> None:
        """Fly ``barrier`` from the next step (a plan re-chosen in flight, docs/planner.md): the
        controller's state (forces, observer, filters) is kept, the recovery clock restarts,
        the fused step is rebuilt over the new barrier (or the readable one goes on)."""
        if self._fused is not None:
            self._take_state(self._fused)
        self.barrier = barrier
        self._obstacles = (
            [t for t in barrier.terms if isinstance(t, OutsideBallTerm)] if self.limits.enabled else []
        )
        self._negative_since = None
        self._fused, self._fused_built = None, self.set_down_height is not None

    def controller_state(self) -> ControllerState:
        """The state the next step needs of the previous ones (:class:`ControllerState`)."""
        return ControllerState(
            self._t_prev, self._f_prev, self._negative_since, self._d_hat, self._vel_prev, self._sent_prev,
            self._v_prev,
        )  # fmt: skip

    def set_controller_state(self, cs: ControllerState) -> None:
        """Go on from ``cs`` (the inverse of :meth:`controller_state`)."""
        self._t_prev, self._f_prev, self._negative_since = cs.t_prev, cs.f_prev, cs.negative_since
        self._d_hat, self._vel_prev = cs.d_hat, cs.vel_prev
        self._sent_prev, self._v_prev = cs.sent_prev, cs.v_prev

    def _take_state(self, fused: FusedStep) -> None:
        """The fused kernel's controller state into this controller's attributes (the readable
        step goes on from it; the kernel keeps the attitude reference up to date)."""
        self.set_controller_state(fused.export_state())
        if isinstance(self.allocation, SixDofAllocation):
            self.allocation.reference_current()

    def _build_fused(self) -> None:
        self._fused_built = True
        if self.fused is False:
            return
        self._fused = FusedStep.of(self, TILT_PREVIEW)
        if self._fused is not None:
            # at a flight's start: the reset state; later: the one kept
            self._fused.import_state(self.controller_state())
        if self._fused is None and self.fused:
            raise ParameterError(
                "fused = True but this controller has a part the fused step does not know (it needs "
                "numba, daqp's C API, the compiled barrier, the pd/damped/zero nominal, the linear or "
                "square class-K function and the 6-DOF allocation)"
            )

    def _step_fused(
        self, fused: FusedStep, t: float, state: PayloadState, contact: bool
    ) -> tuple[UAVCommand, ControlRecord, None]:
        """:meth:`_step_forces` in one compiled call (:mod:`payloadstl.control.fused`)."""
        t0 = time.perf_counter()
        out = fused.step(float(t), state, bool(contact))
        if out is None:  # daqp's set-up failed: the readable step from here on, from the same state
            self.set_controller_state(fused.export_state())
            self._fused = None
            return self._step_forces(self.force_qp, t, state, contact)  # type: ignore[arg-type]
        if isinstance(out, bool):  # a safety row took slack: this step readable, its lexicographic solve
            self._take_state(fused)
            done = self._step_forces(self.force_qp, t, state, contact)  # type: ignore[arg-type]
            fused.import_state(self.controller_state())
            return done
        forces, r = out
        us = (time.perf_counter() - t0) * 1e6
        c = RC  # the kernel's record, by name (control/fused.py, REC)
        rec = ControlRecord(
            t, r[c.b], r[c.psi1], (r[c.accel], r[c.accel + 1], r[c.accel + 2]),
            (r[c.v_nom], r[c.v_nom + 1], r[c.v_nom + 2]), r[c.slack], int(r[c.status]), us, us, 1.0,
            r[c.recovery] > 0.5, (r[c.d_hat], r[c.d_hat + 1], r[c.d_hat + 2]), int(r[c.at_rate]),
            int(r[c.at_cone]), int(r[c.at_thrust]), r[c.safety_slack], r[c.lean], bool(contact),
            r[c.exact] > 0.5,
        )  # fmt: skip
        return UAVCommand(forces, self.yaw), rec, None

    def _step_forces(
        self, fqp: ForceQP, t: float, state: PayloadState, contact: bool
    ) -> tuple[UAVCommand, ControlRecord, None]:
        """One step of the force QP (module docstring of :mod:`payloadstl.control.force_qp`)."""
        t0 = time.perf_counter()
        rx, ry, rz = state.position.tolist()
        bv = self.barrier.eval((rx, ry, rz), t)
        vel = state.velocity.tolist()
        v_nom, recovery = self._nominal_or_recovery(t, state, bv)
        lim = self.limits
        frozen = contact
        if lim.observer_time > 0.0:
            self._observe(t, vel, frozen)
        dh = self._d_hat
        if self.set_down_height is not None:  # the last rung: drift with the wind, descend
            bv, recovery = INACTIVE, True
            height = max(0.0, rz - self.set_down_height)
            # faster when the drift will reach a safety row (a wall, the safe box) before the ground
            reach = fqp.time_to_rows(state.position, state.velocity) - 1.0
            down = max(SET_DOWN_SPEED, min(MAX_SET_DOWN_SPEED, height / max(reach, 0.5)))
            if fqp.released:  # already carried out of the safe region: nothing left to hold, land
                down = MAX_SET_DOWN_SPEED
            vz_ref = -min(down, 0.8 * height)
            speed = math.hypot(vel[0], vel[1])
            over = max(0.0, speed - DRIFT_SPEED) / speed if speed > 0.0 else 0.0  # resisted beyond the cap
            v_nom = (-DRIFT_BRAKE * over * vel[0], -DRIFT_BRAKE * over * vel[1], 1.5 * (vz_ref - vel[2]))
            # no horizontal cancellation of the disturbance: the payload goes with the wind, its
            # drag and the moment the UAVs could not hold fade as the airspeed does
            dh = (0.0, 0.0, dh[2])
        target = (v_nom[0] - dh[0], v_nom[1] - dh[1], v_nom[2] - dh[2])
        f_ref = self.allocation.forces(state, target)
        f_prev = f_ref if self._f_prev is None else self._f_prev
        # in recovery the nominal (ascending b, damped) flies the payload back within the limits:
        # the mission row, infeasible there, would outweigh the damping and leave the payload
        # orbiting its stop with the tangential velocity it had
        fqp.update_rows(t, state.position, state.velocity)
        if self.set_down_height is not None:
            fqp.release_rows_behind(state.position, RELEASE_DEPTH)
        res = fqp.solve(state, INACTIVE if recovery else bv, v_nom, dh, f_prev, f_ref)
        psi1 = hocbf_row(bv, (vel[0], vel[1], vel[2]), fqp.options)[2] if recovery and bv.active else res.psi1
        forces = res.forces
        adapt = self._adapt
        if adapt is not None and not frozen and self._f_prev is not None:
            adapt(state, forces, t - self._t_prev)
        a = res.accel
        if self._follow is not None and self._f_prev is not None:
            # the tilt follows the planned acceleration of the moving tube, a little ahead
            tube = moving_tube(self.barrier, t)
            ahead = tube.reference(t + TILT_PREVIEW)[2] if tube is not None else (0.0, 0.0, 0.0)
            self._follow(ahead, t - self._t_prev)
        self._f_prev = forces
        self._sent_prev = (a[0] - dh[0], a[1] - dh[1], a[2] - dh[2])  # what the model says the forces give
        self._v_prev, self._t_prev = a, t
        lean = getattr(self.allocation, "lean", (0.0, 0.0))
        step_us = (time.perf_counter() - t0) * 1e6
        rec = ControlRecord(
            t, bv.b, psi1, a, v_nom, res.slack, res.status, res.solve_us, step_us, 1.0, recovery, dh,
            res.at_rate, res.at_cone, res.at_thrust, res.safety_slack, math.hypot(lean[0], lean[1]), frozen,
            res.exact,
        )  # fmt: skip
        return UAVCommand(forces, self.yaw), rec, None

    def _observe(self, t: float, vel: list[float], frozen: bool, cap: float = math.inf) -> None:
        """First-order estimate of d = r'' - u from the velocity estimate (time constant
        ``observer_time``), each component within ``cap`` (m/s^2).

        With the force QP, u is the model acceleration of the forces sent, which are within
        the UAVs' limits: the estimate does not wind up against them and needs no cap. Frozen
        on contact (a hub's reaction is not a disturbance to cancel).
        """
        if self._vel_prev is not None and t > self._t_prev and not frozen:
            h = t - self._t_prev
            k = min(1.0, h / self.limits.observer_time)
            dh, vp, up = self._d_hat, self._vel_prev, self._sent_prev
            d0 = dh[0] + k * ((vel[0] - vp[0]) / h - up[0] - dh[0])
            d1 = dh[1] + k * ((vel[1] - vp[1]) / h - up[1] - dh[1])
            d2 = dh[2] + k * ((vel[2] - vp[2]) / h - up[2] - dh[2])
            if cap < math.inf:
                d0, d1, d2 = (min(cap, max(-cap, d)) for d in (d0, d1, d2))
            self._d_hat = (d0, d1, d2)
        self._vel_prev = (vel[0], vel[1], vel[2])

    def _cancel_disturbance(self, t: float, vel: list[float], v: tuple[float, float, float]) -> tuple:
        """Update the disturbance estimate d = r'' - u (first order, time constant ``observer_time``)
        from the velocity estimate, and return the acceleration to ask of the allocation, v - d."""
        self._observe(t, vel, False, cap=0.5 * self.qp.accel_limit)  # version 2: capped at half the box
        dh = self._d_hat
        return (v[0] - dh[0], v[1] - dh[1], v[2] - dh[2])

    def _thrust_priority(
        self, state: PayloadState, forces: np.ndarray, lim: np.ndarray, base: tuple[float, float, float]
    ) -> tuple[np.ndarray, float, bool]:
        """Scale the part of the command beyond ``base`` so that every |F_i| <= lim_i and every
        UAV keeps its minimum lift (forces are affine in the acceleration asked for).

        ``base`` (m/s^2) is kept whole with gravity compensation and attitude. Returns the
        forces, the scale and whether ``base`` fits alone (when it does not, the caller asks
        again with a zero base, where a UAV whose limit even hovering exceeds gives scale 0:
        only gravity and attitude are kept).
        """
        f0 = self.allocation.forces(state, base)
        if any(base):
            for (fx, fy, fz), lim2, fmin in zip(f0.tolist(), self._limits2, self._min_lift, strict=True):
                if fx * fx + fy * fy + fz * fz > lim2 or fz < fmin:
                    return forces, 0.0, False
        d = forces - f0
        a = np.einsum("ij,ij->i", d, d)
        b = 2.0 * np.einsum("ij,ij->i", f0, d)
        c = np.einsum("ij,ij->i", f0, f0) - lim * lim
        s = 1.0
        for ai, bi, ci in zip(a.tolist(), b.tolist(), c.tolist(), strict=True):
            if ci >= 0.0:
                s = 0.0  # even hovering exceeds this UAV's limit: keep only gravity and attitude
                break
            if ai > 0.0:
                root = (-bi + math.sqrt(bi * bi - 4.0 * ai * ci)) / (2.0 * ai)
                s = min(s, root)
        # and every UAV keeps lifting: a UAV near zero thrust has no attitude authority left
        # (its roll/pitch torque needs rotor thrust) and tumbles
        for f0z, dz, fmin in zip(f0[:, 2].tolist(), d[:, 2].tolist(), self._min_lift, strict=True):
            if dz < 0.0 and f0z + s * dz < fmin:
                s = min(s, max(0.0, (f0z - fmin) / -dz))
        s = max(0.0, min(1.0, s))
        return f0 + s * d, s, True
