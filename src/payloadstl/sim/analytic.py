"""Analytic simulator: the paper's equations (corrected) with UAV autopilots and rotors.

Each physics step (1 ms RK4 by default): the UAV inner loops compute rotor thrust
commands from the state at the step start; the rotors' current thrusts give each UAV's
force ``T_i R_i e_z`` (world) and body torque, held over the step (as MuJoCo holds
``xfrc_applied``); the rigid body takes one RK4 step; rotor speeds follow their lag.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from payloadstl.control.uav_attitude import InnerLoop, InnerLoopGains
from payloadstl.errors import ParameterError
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.model.rigid_body import quat_entries
from payloadstl.model.rotors import RotorBank, advance_rotors, speed_wrench
from payloadstl.params import SystemParams
from payloadstl.sim import kernels
from payloadstl.sim.backend import BackendSetup, FrameHook, Observation, UAVCommand


class AnalyticBackend:
    """Fixed-step RK4 integration of :class:`PayloadModel` with inner loops and rotor lag.

    Parameters
    ----------
    params : SystemParams
    dt : float
        Physics step, s (1 ms default).
    rotor_lag : bool
        Model the rotor-speed lag (default True).
    gains : InnerLoopGains, optional
    lever_arm : {"corrected", "paper"}
    ideal_actuators : bool
        Apply the commanded UAV forces directly (no inner loops, rotors or UAV attitude):
        the feedback-linearised plant with perfect actuators, for verification.
    com_offset : tuple of float
        The simulated payload CoM minus the body origin (m, payload body frame). The
        equations are written about the CoM, so the attachments are moved by ``-c`` and
        the state is converted at the boundary: the backend takes and reports the body
        origin, the point the controller tracks (as MuJoCo's free joint does).
    """

    name = "analytic"
    renders = False

    def __init__(
        self,
        params: SystemParams,
        dt: float = 1e-3,
        rotor_lag: bool = True,
        gains: InnerLoopGains | None = None,
        lever_arm: str = "corrected",
        ideal_actuators: bool = False,
        compiled: bool | None = None,
        fault: tuple[float, float, int, int] | None = None,
        com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
    ) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ParameterError(f"physics dt must be positive, got {dt!r}")
        self.params = params
        self.dt = float(dt)
        self.com = tuple(float(c) for c in com_offset)
        self.model = PayloadModel(about_com(params, self.com), lever_arm=lever_arm)
        self.loops = [InnerLoop(u, gains) for u in params.uavs]
        self.rotors = RotorBank(params.uavs, lag=rotor_lag)
        self.ideal = ideal_actuators
        self.fault = fault  # (thrust fraction left, time s, UAV index, rotor index)
        self.disturbances = frozenset({"com_offset"} if ideal_actuators else {"com_offset", "rotor_fault"})
        if ideal_actuators:
            self.name = "ideal"
        self.t = 0.0
        self.compiled = kernels.AVAILABLE if compiled is None else bool(compiled and kernels.AVAILABLE)
        self._arrays = kernels.AnalyticArrays.build(self.model, self.loops, self.rotors, self.dt)
        self.frame_hook: FrameHook | None = None  # never called: nothing to render
        self._payload: list[float] = []
        self._uavs: list[list[float]] = []

    def reset(self, state: PayloadState, seed: int | None = None) -> Observation:
        if state.n_uavs != self.params.n_uavs:
            raise ParameterError(f"state has {state.n_uavs} UAVs, params have {self.params.n_uavs}")
        self.t = 0.0
        self._payload, self._uavs = state.to_flat()
        if any(self.com):
            self._payload = shift_point(self._payload, self.com)
        share = self.params.hover_thrust() / self.params.n_uavs / 4.0
        self.rotors.set_thrusts([[share] * 4 for _ in self.params.uavs])
        return self._observe()

    def _observe(self) -> Observation:
        payload = self._payload
        if any(self.com):
            payload = shift_point(payload, tuple(-c for c in self.com))
        truth = PayloadState.from_flat(payload, self._uavs)
        return Observation(self.t, truth, truth, np.array(self.rotors.thrusts()))

    def step(self, command: UAVCommand, duration: float) -> Observation:
        n_steps = max(1, round(duration / self.dt))
        self.rotors.apply_fault(self.t, self.fault)
        forces = np.asarray(command.forces, dtype=float).reshape(self.params.n_uavs, 3).tolist()
        if not all(math.isfinite(c) for row in forces for c in row):
            raise FloatingPointError(f"the UAV force command is not finite at t = {self.t:.3f} s")
        yaws = [float(y) for y in np.broadcast_to(command.yaw, (self.params.n_uavs,))]
        dt = self.dt
        model, rotors = self.model, self.rotors
        targets = [loop.target(f, y) for loop, f, y in zip(self.loops, forces, yaws, strict=True)]
        per_uav = list(
            zip(
                range(self.params.n_uavs),
                self.loops,
                targets,
                rotors.speeds,
                rotors.lag_table(dt),
                [(u.rotor.arm_length, u.rotor.moment_constant) for u in self.params.uavs],
                strict=True,
            )
        )
        step_uav = model.step_uav_flat
        if self.compiled and not self.ideal:
            px, pu, pws = np.array(self._payload), np.array(self._uavs), np.array(rotors.speeds)
            eff = np.array(rotors.efficiency, dtype=float)
            ok = self._arrays.run(px, pu, pws, np.array(targets), n_steps, dt, eff)
            self._payload, self._uavs = px.tolist(), pu.tolist()
            rotors.speeds = pws.tolist()
            for _ in range(n_steps):  # the same float sum of dt as the reference loop
                self.t += dt
            if not ok:
                raise FloatingPointError(f"analytic simulation diverged at t = {self.t:.3f} s")
            return self._observe()
        if self.ideal:
            for _ in range(n_steps):
                self._payload = model.step_payload_flat(self._payload, forces, dt)
                self.t += dt
            return self._observe()
        for _ in range(n_steps):
            uavs = self._uavs
            world_forces = []
            new_uavs = []
            for k, loop, target, ws, (kf, wmax, up, down), (arm, km) in per_uav:
                x = uavs[k]
                cmd = loop.rotor_thrusts_to(x, target)
                # wrench of the rotors' current speeds, held over the step
                thrust, tx, ty, tz = speed_wrench(ws, kf, arm, km, rotors.efficiency[k])
                r = quat_entries(x[0], x[1], x[2], x[3])
                world_forces.append((thrust * r[2], thrust * r[5], thrust * r[8]))
                new_uavs.append(step_uav(k, x, (tx, ty, tz), dt))
                advance_rotors(ws, cmd, kf, wmax, up, down)
            self._payload = model.step_payload_flat(self._payload, world_forces, dt)
            self._uavs = new_uavs
            self.t += dt
        if not all(math.isfinite(v) for v in self._payload):
            raise FloatingPointError(f"analytic simulation diverged at t = {self.t:.3f} s")
        return self._observe()


def build_analytic(setup: BackendSetup) -> AnalyticBackend:
    """The analytic backend for a flight (registered as ``"analytic"``)."""
    d = setup.disturbance
    return AnalyticBackend(
        setup.system, dt=setup.backend.dt, rotor_lag=setup.backend.rotor_lag, fault=d.fault(),
        com_offset=d.payload_com_offset,
    )  # fmt: skip


def build_ideal(setup: BackendSetup) -> AnalyticBackend:
    """The ideal plant ``r0'' = v`` (registered as ``"ideal"``)."""
    com = setup.disturbance.payload_com_offset
    return AnalyticBackend(setup.system, dt=setup.backend.dt, ideal_actuators=True, com_offset=com)


def about_com(params: SystemParams, com: tuple[float, ...]) -> SystemParams:
    """``params`` with the attachments measured from a payload CoM at ``com`` (m, body)."""
    if not any(com):
        return params
    uavs = tuple(
        dataclasses.replace(
            u, attachment=(u.attachment[0] - com[0], u.attachment[1] - com[1], u.attachment[2] - com[2])
        )
        for u in params.uavs
    )
    return dataclasses.replace(params, uavs=uavs)


def shift_point(payload: list[float], c: tuple[float, ...]) -> list[float]:
    """Flat payload state [r, q, v, w] of the body point ``c`` (m, body frame) instead of r.

    ``r_c = r + R c`` and ``v_c = v + R (w x c)``, with ``w`` the body angular velocity.
    """
    r = quat_entries(payload[3], payload[4], payload[5], payload[6])
    p, q, w = payload[10], payload[11], payload[12]
    wc = (q * c[2] - w * c[1], w * c[0] - p * c[2], p * c[1] - q * c[0])
    out = list(payload)
    for k in range(3):
        out[k] += r[3 * k] * c[0] + r[3 * k + 1] * c[1] + r[3 * k + 2] * c[2]
        out[7 + k] += r[3 * k] * wc[0] + r[3 * k + 1] * wc[1] + r[3 * k + 2] * wc[2]
    return out
