"""Analytic simulator: the paper's equations (corrected) with UAV autopilots and rotors.

Each physics step (1 ms RK4 by default): the UAV inner loops compute rotor thrust
commands from the state at the step start; the rotors' current thrusts give each UAV's
force ``T_i R_i e_z`` (world) and body torque, held over the step (as MuJoCo holds
``xfrc_applied``); the rigid body takes one RK4 step; rotor speeds follow their lag.
"""

from __future__ import annotations

import math

import numpy as np

from payloadstl.control.uav_attitude import InnerLoop, InnerLoopGains, RotorBank, unmix
from payloadstl.errors import ParameterError
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.params import SystemParams
from payloadstl.sim.backend import Observation, UAVCommand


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
    """

    name = "analytic"

    def __init__(
        self,
        params: SystemParams,
        dt: float = 1e-3,
        rotor_lag: bool = True,
        gains: InnerLoopGains | None = None,
        lever_arm: str = "corrected",
    ) -> None:
        if not (dt > 0 and math.isfinite(dt)):
            raise ParameterError(f"physics dt must be positive, got {dt!r}")
        self.params = params
        self.dt = float(dt)
        self.model = PayloadModel(params, lever_arm=lever_arm)
        self.loops = [InnerLoop(u, gains) for u in params.uavs]
        self.rotors = RotorBank(params.uavs, lag=rotor_lag)
        self.t = 0.0
        self._payload: list[float] = []
        self._uavs: list[list[float]] = []

    def reset(self, state: PayloadState, seed: int | None = None) -> Observation:
        if state.n_uavs != self.params.n_uavs:
            raise ParameterError(f"state has {state.n_uavs} UAVs, params have {self.params.n_uavs}")
        self.t = 0.0
        self._payload, self._uavs = state.to_flat()
        share = self.params.hover_thrust() / self.params.n_uavs / 4.0
        self.rotors.set_thrusts([[share] * 4 for _ in self.params.uavs])
        return self._observe()

    def _observe(self) -> Observation:
        truth = PayloadState.from_flat(self._payload, self._uavs)
        return Observation(self.t, truth, truth, np.array(self.rotors.thrusts()))

    def step(self, command: UAVCommand, duration: float) -> Observation:
        n_steps = max(1, round(duration / self.dt))
        forces = np.asarray(command.forces, dtype=float).reshape(self.params.n_uavs, 3).tolist()
        yaws = [float(y) for y in np.broadcast_to(command.yaw, (self.params.n_uavs,))]
        dt = self.dt
        model, loops, rotors = self.model, self.loops, self.rotors
        uav_params = self.params.uavs
        for _ in range(n_steps):
            uavs = self._uavs
            cmds = [loop.rotor_thrusts(x, f, y) for loop, x, f, y in zip(loops, uavs, forces, yaws, strict=True)]
            world_forces = []
            torques = []
            for u, x, fs in zip(uav_params, uavs, rotors.thrusts(), strict=True):
                thrust, tx, ty, tz = unmix(u.rotor, fs)
                qw, qx, qy, qz = x[0], x[1], x[2], x[3]
                # body z axis in world = third column of R(q)
                world_forces.append(
                    (
                        thrust * 2 * (qx * qz + qw * qy),
                        thrust * 2 * (qy * qz - qw * qx),
                        thrust * (1 - 2 * (qx * qx + qy * qy)),
                    )
                )
                torques.append((tx, ty, tz))
            self._payload = model.step_payload_flat(self._payload, world_forces, dt)
            self._uavs = [model.step_uav_flat(k, x, torques[k], dt) for k, x in enumerate(uavs)]
            rotors.step(cmds, dt)
            self.t += dt
        if not all(math.isfinite(v) for v in self._payload):
            raise FloatingPointError(f"analytic simulation diverged at t = {self.t:.3f} s")
        return self._observe()
