"""Version 2's controller step: the acceleration QP, then the allocation (``controller.qp =
"acceleration"``, or ``graceful = false``).

The HOCBF QP (:class:`~payloadstl.control.hocbf_qp.HOCBFQP`) decides the payload's
acceleration v, the allocation turns it into UAV forces, and thrust priority scales v down
until every UAV force is within its limits (docs/controller.md, "Version 2"). Kept to fly
the paper's controller and version 2 for comparison; the default since version 3 is the
force QP of :class:`~payloadstl.control.mission.MissionController`. The barrier, nominal,
recovery and disturbance observer are the mission controller's (this class is one).
"""

from __future__ import annotations

import time

from payloadstl.control.command import UAVCommand
from payloadstl.control.hocbf_qp import QPResult
from payloadstl.control.mission import ControlRecord, MissionController
from payloadstl.model.payload import PayloadState


class AccelerationController(MissionController):
    """The mission controller of version 2 (module docstring): built as a
    :class:`MissionController` without a force QP."""

    def step(
        self, t: float, state: PayloadState, contact: bool = False
    ) -> tuple[UAVCommand, ControlRecord, QPResult | None]:
        """Barrier, acceleration QP and allocation at time ``t`` (s) for the estimated ``state``.

        Graceful infeasibility (docs/controller.md): when the row cannot be met the QP gives
        the continuous least-violation direction; such steps, and recovery (b negative for
        longer than ``limits.recovery_after``, with a nominal that ascends b), are
        slew-limited to ``limits.max_jerk``; a disturbance observer cancels r'' - v; every
        UAV force is kept within its limits by scaling v down (gravity, attitude and, when it
        fits, the disturbance cancellation first); the allocation may then adapt (lean).
        ``contact`` is not used (version 2 has no contact handling).
        """
        t0 = time.perf_counter()
        rx, ry, rz = state.position.tolist()
        bv = self.barrier.eval((rx, ry, rz), t)
        vel = state.velocity.tolist()
        lim = self.limits
        v_nom, recovery = self._nominal_or_recovery(t, state, bv)
        res = self.qp.solve(bv, (vel[0], vel[1], vel[2]), v_nom)
        v = res.v
        prev = self._v_prev
        if lim.enabled and prev is not None and (res.slack > 0.0 or recovery):
            d = lim.max_jerk * max(t - self._t_prev, 0.0)
            v = (
                min(prev[0] + d, max(prev[0] - d, v[0])),
                min(prev[1] + d, max(prev[1] - d, v[1])),
                min(prev[2] + d, max(prev[2] - d, v[2])),
            )
        sent = self._cancel_disturbance(t, vel, v) if lim.enabled and lim.observer_time > 0.0 else v
        forces = self.allocation.forces(state, sent)
        scale = 1.0
        if self.force_limits is not None:
            # scalar loop: numpy's per-call cost on (N, 3) exceeds the arithmetic here
            for (fx, fy, fz), lim2, fmin in zip(forces.tolist(), self._limits2, self._min_lift, strict=True):
                if fx * fx + fy * fy + fz * fz > lim2 or fz < fmin:
                    # keep the disturbance cancellation with gravity and attitude when that
                    # alone fits (scaling it would let a light payload climb); else keep none
                    base = (sent[0] - v[0], sent[1] - v[1], sent[2] - v[2])
                    shaped, scale, fits = self._thrust_priority(state, forces, self.force_limits, base)
                    if not fits:
                        base = (0.0, 0.0, 0.0)
                        shaped, scale, _ = self._thrust_priority(state, forces, self.force_limits, base)
                    forces = shaped
                    v = (v[0] * scale, v[1] * scale, v[2] * scale)
                    sent = (base[0] + scale * (sent[0] - base[0]), base[1] + scale * (sent[1] - base[1]),
                            base[2] + scale * (sent[2] - base[2]))  # fmt: skip
                    break
        adapt = self._adapt
        if adapt is not None and lim.enabled and self._v_prev is not None:
            adapt(state, forces, t - self._t_prev)
        self._v_prev, self._t_prev, self._sent_prev = v, t, sent
        step_us = (time.perf_counter() - t0) * 1e6
        rec = ControlRecord(
            t,
            bv.b,
            res.psi1,
            v,
            v_nom,
            res.slack,
            res.status,
            res.solve_us,
            step_us,
            scale,
            recovery,
            self._d_hat,
        )
        return UAVCommand(forces, self.yaw), rec, res


__all__ = ["AccelerationController"]
