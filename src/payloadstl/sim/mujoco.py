"""High-fidelity simulator in MuJoCo: the multibody model of the payload and its UAVs.

The MJCF is generated from :class:`SystemParams`: the payload is a free body; each rod
is a massless capsule fixed to it; each UAV is a child body with a ball joint at its CoM
``s_i = rho_i + l_i e_z``. Inertias come from the parameters, never from geometry
(``inertiafromgeom="false"``). RK4 at 1 ms, contacts off in flight. Around ``mj_step``
this module adds what MuJoCo does not simulate: the UAV autopilots, rotor speed lag,
thrust and yaw moments, RotorS rotor drag and rolling moment, quadratic drag of the
payload frame, rods and UAV frames, wind (constant, a discrete 1-cosine gust, seeded first-order gusts or
Dryden turbulence), and, through :mod:`payloadstl.sim.sensors`, GPS/IMU noise and
the estimator that the mission controller sees.

MuJoCo conventions used (docs/mujoco.md): free joint ``qvel[0:3]`` world linear velocity,
``qvel[3:6]`` body angular velocity; ball joints are relative to the parent,
``q_rel = conj(q0) q_i`` and ``w_rel = w_i - R_rel^T w0``; ``xfrc_applied`` is a world
wrench at the body CoM, held over the RK4 stages; quaternions (w, x, y, z).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from payloadstl.control.uav_attitude import InnerLoop, InnerLoopGains
from payloadstl.errors import BackendUnavailable, ParameterError
from payloadstl.jit import c_address
from payloadstl.model.payload import PayloadModel, PayloadState
from payloadstl.model.rigid_body import matrix_to_quat, quat_entries, quat_to_matrix
from payloadstl.model.rotors import RotorBank, advance_rotors, speed_wrench
from payloadstl.params import SystemParams
from payloadstl.sim import kernels
from payloadstl.sim.backend import BackendSetup, FrameHook, Observation, UAVCommand
from payloadstl.sim.options import AirOptions, SceneObject
from payloadstl.sim.turbulence import DrydenTurbulence


def import_mujoco() -> Any:
    """The mujoco module, or a clear error saying how to install it."""
    try:
        import mujoco
    except ImportError:
        raise BackendUnavailable(
            "the MuJoCo backend needs the mujoco package: pip install mujoco "
            "(or pip install 'payloadstl[mujoco]'), or use --backend analytic"
        ) from None
    return mujoco


def _fullinertia(j: tuple) -> str:
    return f"{j[0][0]!r} {j[1][1]!r} {j[2][2]!r} {j[0][1]!r} {j[0][2]!r} {j[1][2]!r}"


def _v(x: Any) -> str:
    return " ".join(repr(float(c)) for c in x)


def build_mjcf(
    params: SystemParams,
    timestep: float = 1e-3,
    integrator: str = "RK4",
    scene: tuple[SceneObject, ...] = (),
    position: tuple[float, float, float] = (0.0, 0.0, 0.0),
    contacts: bool = False,
    com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
) -> str:
    """MJCF text of the payload system (and an optional scene) for ``params``.

    With ``contacts`` the ground, the hubs and the payload's frame collide (a landing); the
    rods, UAVs and mailboxes never do. ``com_offset`` (m, payload body frame) moves the
    payload's CoM away from the body origin, the point the controller tracks.
    """
    g = params.gravity
    collide = 'contype="1" conaffinity="1"/>' if contacts else 'contype="0" conaffinity="0"/>'
    lines = [
        '<mujoco model="payloadstl">',
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep="{timestep!r}" integrator="{integrator}" gravity="0 0 {-g!r}">',
        # no contacts, no equality, no joint limits: the constraint stage has nothing to do (its
        # set-up alone cost 17 % of a step); the trajectory is the same to the bit
        *([] if contacts else ['    <flag contact="disable" constraint="disable"/>']),
        "  </option>",
        '  <visual><global offwidth="1280" offheight="720"/><quality shadowsize="0"/>'
        '<headlight ambient="0.45 0.45 0.45" diffuse="0.5 0.5 0.5"/></visual>',
        "  <asset>",
        '    <texture name="grid" type="2d" builtin="checker" rgb1="0.32 0.42 0.30" rgb2="0.36 0.46 0.33" '
        'width="512" height="512"/>',
        '    <material name="ground" texture="grid" texrepeat="40 40"/>',
        "  </asset>",
        "  <worldbody>",
        '    <light directional="true" pos="0 0 60" dir="0.3 0.2 -1" castshadow="false"/>',
        '    <geom name="ground" type="plane" size="80 80 0.1" material="ground" ' + collide,
    ]
    for k, obj in enumerate(scene):
        cx, cy, cz = obj.center
        r = obj.radius
        if obj.kind == "hub":
            lines.append(
                f'    <geom name="hub{k}" type="cylinder" pos="{cx!r} {cy!r} 0.05" size="{1.5 * r!r} 0.05" '
                'rgba="0.95 0.95 0.95 1" ' + collide
            )
        else:
            post = max(cz - r - 0.3, 0.2)
            lines.append(
                f'    <geom name="post{k}" type="box" pos="{cx!r} {cy - 1.2 * r!r} {post / 2!r}" '
                f'size="0.06 0.06 {post / 2!r}" rgba="0.3 0.3 0.3 1" contype="0" conaffinity="0"/>'
            )
            lines.append(
                f'    <geom name="mailbox{k}" type="box" pos="{cx!r} {cy - 1.2 * r!r} {post + 0.2!r}" '
                'size="0.25 0.35 0.2" rgba="0.15 0.25 0.6 1" contype="0" conaffinity="0"/>'
            )
        lines.append(
            f'    <geom name="tolerance{k}" type="cylinder" pos="{cx!r} {cy!r} {cz!r}" size="{r!r} {r!r}" '
            'rgba="0.1 0.9 0.2 0.18" contype="0" conaffinity="0"/>'
        )
    lines += [
        f'    <body name="payload" pos="{_v(position)}">',
        '      <freejoint name="payload"/>',
        f'      <inertial pos="{_v(com_offset)}" mass="{params.payload.mass!r}" fullinertia="{_fullinertia(params.payload.inertia)}"/>',
        '      <geom name="frame" type="box" size="0.32 0.32 0.05" rgba="0.55 0.4 0.25 1" ' + collide,
        '      <geom name="package1" type="box" pos="0.12 0 0.1" size="0.1 0.12 0.06" rgba="0.8 0.6 0.3 1" '
        'contype="0" conaffinity="0"/>',
        '      <geom name="package2" type="box" pos="-0.12 0 0.1" size="0.1 0.12 0.06" rgba="0.8 0.6 0.3 1" '
        'contype="0" conaffinity="0"/>',
        '      <camera name="follow" mode="track" pos="-5.5 -7 4.5" xyaxes="0.79 -0.61 0 0.3 0.39 0.87"/>',
    ]
    for i, u in enumerate(params.uavs):
        rho = np.asarray(u.attachment)
        s = u.lever_arm
        arm = u.rotor.arm_length
        lines += [
            f'      <geom name="rod{i + 1}" type="capsule" fromto="{_v(rho)} {_v(s)}" size="0.005" '
            'rgba="0.15 0.15 0.15 1" contype="0" conaffinity="0"/>',
            f'      <body name="uav{i + 1}" pos="{_v(s)}">',
            f'        <joint name="uav{i + 1}" type="ball"/>',
            f'        <inertial pos="0 0 0" mass="{u.mass!r}" fullinertia="{_fullinertia(u.inertia)}"/>',
            f'        <geom type="box" size="{arm!r} 0.012 0.008" rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0"/>',
            f'        <geom type="box" size="0.012 {arm!r} 0.008" rgba="0.2 0.2 0.2 1" contype="0" conaffinity="0"/>',
            '        <geom type="box" size="0.05 0.05 0.03" rgba="0.1 0.1 0.12 1" contype="0" conaffinity="0"/>',
        ]
        for j, (px, py) in enumerate(((arm, 0.0), (0.0, arm), (-arm, 0.0), (0.0, -arm))):
            color = "0.9 0.2 0.2 0.7" if j == 0 else "0.7 0.7 0.7 0.7"
            lines.append(
                f'        <geom type="cylinder" pos="{px!r} {py!r} 0.02" size="0.1 0.004" rgba="{color}" '
                'contype="0" conaffinity="0"/>'
            )
            lines.append(f'        <site name="uav{i + 1}_rotor{j}" pos="{px!r} {py!r} 0.02" size="0.01"/>')
        lines.append("      </body>")
    lines += ["    </body>", "  </worldbody>", "</mujoco>"]
    return "\n".join(lines)


def _qmul(a: tuple, b: tuple) -> tuple[float, float, float, float]:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _rotate_t(q: tuple, v: tuple) -> tuple[float, float, float]:
    """R(q)^T v."""
    r = quat_entries(q[0], q[1], q[2], q[3])
    return (
        r[0] * v[0] + r[3] * v[1] + r[6] * v[2],
        r[1] * v[0] + r[4] * v[1] + r[7] * v[2],
        r[2] * v[0] + r[5] * v[1] + r[8] * v[2],
    )


class MuJoCoBackend:
    """MuJoCo multibody simulation with the same autopilots and rotor model as the analytic one.

    Parameters
    ----------
    params : SystemParams
    dt : float
        MuJoCo timestep (s), RK4.
    rotor_lag : bool
    air : AirOptions
    sensors : object, optional
        A :class:`payloadstl.sim.sensors.SensorSuite`; None gives ideal sensors
        (estimate = truth).
    scene : tuple of SceneObject
    """

    name = "mujoco"
    renders = True

    def __init__(
        self,
        params: SystemParams,
        dt: float = 1e-3,
        rotor_lag: bool = True,
        air: AirOptions | None = None,
        sensors: Any = None,
        scene: tuple[SceneObject, ...] = (),
        gains: InnerLoopGains | None = None,
        compiled: bool | None = None,
        fault: tuple[float, float, int, int] | None = None,
        contacts: bool = False,
        com_offset: tuple[float, float, float] = (0.0, 0.0, 0.0),
        turbulence: DrydenTurbulence | None = None,
        gust: Callable[[float], tuple[float, float, float]] | None = None,
    ) -> None:
        mujoco = import_mujoco()
        if not (dt > 0 and math.isfinite(dt)):
            raise ParameterError(f"physics dt must be positive, got {dt!r}")
        self.mujoco = mujoco
        self.params = params
        self.dt = float(dt)
        self.air = air or AirOptions()
        self.sensors = sensors
        kinds = {"wind", "turbulence", "rotor_fault", "com_offset"}
        self.disturbances = frozenset(kinds | ({"gps_outage"} if sensors is not None else set()))
        self.contacts = contacts
        self.xml = build_mjcf(params, timestep=dt, scene=scene, contacts=contacts, com_offset=com_offset)
        self.model = mujoco.MjModel.from_xml_string(self.xml)
        self.data = mujoco.MjData(self.model)
        self.uav_body = [
            mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, f"uav{i + 1}")
            for i in range(params.n_uavs)
        ]
        self.payload_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "payload")
        self.loops = [InnerLoop(u, gains) for u in params.uavs]
        self.rotors = RotorBank(params.uavs, lag=rotor_lag)
        self.s = [tuple(float(c) for c in u.lever_arm) for u in params.uavs]
        self.t = 0.0
        self.rng = np.random.default_rng(0)
        self.gust = np.zeros(3)
        self.turbulence = turbulence
        self.turb = np.zeros(3)  # Dryden gust, sampled once per control period
        #: a discrete gust's wind at time t (world m/s), sampled once per control period
        self.gust_at = gust
        self.frame_hook: FrameHook | None = None  # called as hook(t, data) after each physics step
        self.compiled = kernels.AVAILABLE if compiled is None else bool(compiled and kernels.AVAILABLE)
        self.fault = fault  # (thrust fraction left, time s, UAV index, rotor index)
        self._body_ids = np.array(self.uav_body, dtype=np.int64)
        self._s_arr = np.array(self.s, dtype=float)
        self._drag_cd = np.array([u.rotor.rotor_drag_coefficient for u in params.uavs], dtype=float)
        self._drag_cm = np.array([u.rotor.rolling_moment_coefficient for u in params.uavs], dtype=float)
        a = self.air
        self._rho_arr = np.array([u.attachment for u in params.uavs], dtype=float)
        self._com = np.array(com_offset, dtype=float)
        self._cda_frame = np.array(a.payload_drag_area, dtype=float)
        self._body_drag = a.density > 0 and (
            any(c > 0 for c in a.payload_drag_area) or a.rod_drag_area > 0 or a.uav_drag_area > 0
        )
        self._arrays = kernels.AnalyticArrays.build(PayloadModel(params), self.loops, self.rotors, self.dt)
        self._no_noise = np.zeros((1, 3))  # no gusts: the kernel reads no noise
        self._no_imu = np.zeros(8)  # no sensors: nothing is ever pending
        self._tg = np.zeros((params.n_uavs, 12))  # the UAVs' attitude targets of the current command
        mj = mujoco.mjtWarning
        self._warning_kinds = (mj.mjWARN_BADQACC, mj.mjWARN_BADQPOS, mj.mjWARN_BADQVEL)
        self._warning_index = np.array([int(k) for k in self._warning_kinds], dtype=np.int64)
        self._kf_col = np.array([[u.rotor.thrust_constant] for u in params.uavs], dtype=float)  # (N, 1)
        self._ws_last: np.ndarray | None = None  # rotor speeds after the last compiled step
        self._warned_before = 0

    # ------------------------------------------------------------------ state mapping
    def set_state(self, state: PayloadState) -> None:
        """Write a PayloadState into qpos/qvel."""
        d = self.data
        q0 = matrix_to_quat(state.rotation)
        d.qpos[0:3] = state.position
        d.qpos[3:7] = q0
        d.qvel[0:3] = state.velocity
        d.qvel[3:6] = state.angular_velocity
        conj0 = (q0[0], -q0[1], -q0[2], -q0[3])
        for i in range(self.params.n_uavs):
            qi = matrix_to_quat(state.uav_rotations[i])
            qrel = _qmul(conj0, tuple(qi))
            d.qpos[7 + 4 * i : 11 + 4 * i] = qrel
            r_rel = quat_to_matrix(np.array(qrel))
            d.qvel[6 + 3 * i : 9 + 3 * i] = state.uav_angular_velocities[i] - r_rel.T @ state.angular_velocity
        self.mujoco.mj_forward(self.model, d)

    def flat_state(self) -> tuple[list[float], list[list[float]]]:
        """(payload [r, q, v, w], per-UAV [q_world, w_body]) from qpos/qvel."""
        qp = self.data.qpos.tolist()
        qv = self.data.qvel.tolist()
        q0 = (qp[3], qp[4], qp[5], qp[6])
        w0 = (qv[3], qv[4], qv[5])
        payload = qp[0:7] + qv[0:6]
        uavs = []
        for i in range(self.params.n_uavs):
            qrel = tuple(qp[7 + 4 * i : 11 + 4 * i])
            qi = _qmul(q0, qrel)
            w_in_child = _rotate_t(qrel, w0)
            wr = qv[6 + 3 * i : 9 + 3 * i]
            uavs.append([*qi, wr[0] + w_in_child[0], wr[1] + w_in_child[1], wr[2] + w_in_child[2]])
        return payload, uavs

    def truth(self) -> PayloadState:
        """Ground truth as a PayloadState."""
        if self.compiled:
            n = self.params.n_uavs
            out = np.empty(18 + 12 * n)
            kernels.mujoco_truth(self.data.qpos, self.data.qvel, n, out)
            return PayloadState.from_vector_trusted(out, n)
        payload, uavs = self.flat_state()
        return PayloadState.from_flat(payload, uavs)

    # ------------------------------------------------------------------ protocol
    def reset(self, state: PayloadState, seed: int | None = None) -> Observation:
        if state.n_uavs != self.params.n_uavs:
            raise ParameterError(f"state has {state.n_uavs} UAVs, params have {self.params.n_uavs}")
        self.mujoco.mj_resetData(self.model, self.data)
        self._warned_before = 0
        self.t = 0.0
        self.rng = np.random.default_rng(seed)
        self.gust = np.zeros(3)
        if self.turbulence is not None:
            self.turb = self.turbulence.reset(np.random.default_rng(None if seed is None else (seed, 0x7475)))
        self.set_state(state)
        share = self.params.hover_thrust() / self.params.n_uavs / 4.0
        self.rotors.set_thrusts([[share] * 4 for _ in self.params.uavs])
        if self.sensors is not None:
            rng = np.random.default_rng(None if seed is None else seed + 1)
            self.sensors.reset(self.truth(), rng, self.params.gravity)
        return self._observe()

    def _observe(self) -> Observation:
        truth = self.truth()
        estimate = truth if self.sensors is None else self.sensors.estimate(self.t, truth)
        contact = bool(self.data.ncon) and self._payload_touches()
        ws = self._ws_last
        if ws is not None:  # RotorBank.thrusts' arithmetic, e * (k_f w w), on the arrays
            thrusts = np.array(self.rotors.efficiency, dtype=float) * (self._kf_col * ws * ws)
            self._ws_last = None
        else:
            thrusts = np.array(self.rotors.thrusts())
        return Observation(self.t, truth, estimate, thrusts, contact)

    def _payload_touches(self) -> bool:
        """Whether a contact involves a geom of the payload body (its frame on the ground or a hub)."""
        body = self.model.geom_bodyid
        for k in range(self.data.ncon):
            c = self.data.contact[k]
            if body[c.geom1] == self.payload_body or body[c.geom2] == self.payload_body:
                return True
        return False

    def apply_wrench(
        self, forces: list[tuple[float, float, float]], torques: list[tuple[float, float, float]]
    ) -> None:
        """Hold world forces (N) and world torques (N m) on the UAV bodies for the next step."""
        self.data.xfrc_applied[self.uav_body] = [(*f, *tq) for f, tq in zip(forces, torques, strict=True)]

    def _warnings(self) -> int:
        return int(self.data.warning.number[self._warning_index].sum())

    def check_warnings(self) -> None:
        """Raise FloatingPointError if MuJoCo flagged a bad qacc/qpos/qvel since reset."""
        if self._warnings() > self._warned_before:
            kinds = [k.name for k in self._warning_kinds if self.data.warning[k].number > 0]
            raise FloatingPointError(
                f"MuJoCo reported {', '.join(kinds)} at t = {self.t:.3f} s (the physics diverged)"
            )

    def physics_step(self) -> None:
        """One mj_step (warnings are checked once per :meth:`step`, by :meth:`check_warnings`)."""
        d = self.data
        self.mujoco.mj_step(self.model, d)
        self.t += self.dt
        if self.frame_hook is not None:
            self.frame_hook(self.t, d)

    def step(self, command: UAVCommand, duration: float) -> Observation:
        n_steps = max(1, round(duration / self.dt))
        self.rotors.apply_fault(self.t, self.fault)
        targets = self._targets(command)
        air = self.air
        if self.turbulence is not None:
            self.turb = self.turbulence.step(n_steps * self.dt)
        t = self.turb
        g = self.gust_at(self.t) if self.gust_at is not None else (0.0, 0.0, 0.0)
        wind0 = (air.wind[0] + t[0] + g[0], air.wind[1] + t[1] + g[1], air.wind[2] + t[2] + g[2])
        decay = math.exp(-self.dt / air.gust_time_constant) if air.gust_sigma > 0 else 0.0
        kick = air.gust_sigma * math.sqrt(1.0 - decay * decay) if air.gust_sigma > 0 else 0.0
        if self.compiled:
            return self._step_compiled(targets, n_steps, wind0, decay, kick)
        table = self.rotors.lag_table(self.dt)
        for _ in range(n_steps):
            payload, uavs = self.flat_state()
            if kick > 0:
                self.gust = self.gust * decay + kick * self.rng.standard_normal(3)
            wind = (wind0[0] + self.gust[0], wind0[1] + self.gust[1], wind0[2] + self.gust[2])
            world_forces, world_torques = [], []
            for k in range(self.params.n_uavs):
                cmd = self.loops[k].rotor_thrusts_to(uavs[k], targets[k])
                force, torque = self._uav_wrench(k, uavs[k], payload, wind, table[k][0])
                world_forces.append(force)
                world_torques.append(torque)
                advance_rotors(self.rotors.speeds[k], cmd, *table[k])
            self.apply_wrench(world_forces, world_torques)
            if self._body_drag:
                self._drag(wind)
            self.physics_step()
            if self.sensors is not None:
                self.sensors.sense(self.t, self)
        self.check_warnings()
        if not np.all(np.isfinite(self.data.qpos)):
            raise FloatingPointError(f"MuJoCo state is not finite at t = {self.t:.3f} s")
        return self._observe()

    def _targets(self, command: UAVCommand) -> Any:
        """The UAVs' attitude targets of a force command (``InnerLoop.target``; compiled:
        ``kernels.uav_targets``, the same arithmetic). Raises FloatingPointError when the
        command is not finite."""
        n = self.params.n_uavs
        if self.compiled:
            forces = np.ascontiguousarray(command.forces, dtype=float).reshape(n, 3)
            yaw = np.asarray(command.yaw, dtype=float)
            yaw = yaw if yaw.shape == (n,) else np.full(n, float(yaw.reshape(-1)[0]))
            targets: Any = self._tg
            if not kernels.uav_targets(forces, np.ascontiguousarray(yaw), targets):
                raise FloatingPointError(f"the UAV force command is not finite at t = {self.t:.3f} s")
            return targets
        forces_cmd = np.asarray(command.forces, dtype=float).reshape(n, 3).tolist()
        if not all(math.isfinite(c) for row in forces_cmd for c in row):
            raise FloatingPointError(f"the UAV force command is not finite at t = {self.t:.3f} s")
        yaws = [float(y) for y in np.broadcast_to(command.yaw, (n,))]
        return [loop.target(f, y) for loop, f, y in zip(self.loops, forces_cmd, yaws, strict=True)]

    def _uav_wrench(
        self, k: int, x: Any, payload: Any, wind: tuple[float, float, float], kf: float
    ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """UAV k's rotor force and torque in the world (N, N m): thrust along its body z, the
        rotors' torques, and the rotor drag of the air-relative velocity in the rotor plane."""
        ws = self.rotors.speeds[k]
        rotor = self.params.uavs[k].rotor
        thrust, tbx, tby, tbz = speed_wrench(ws, kf, rotor.arm_length, rotor.moment_constant, self.rotors.efficiency[k])
        r = quat_entries(x[0], x[1], x[2], x[3])
        b3x, b3y, b3z = r[2], r[5], r[8]
        fx, fy, fz = thrust * b3x, thrust * b3y, thrust * b3z
        twx = r[0] * tbx + r[1] * tby + r[2] * tbz
        twy = r[3] * tbx + r[4] * tby + r[5] * tbz
        twz = r[6] * tbx + r[7] * tby + r[8] * tbz
        if self.air.rotor_drag:
            # air-relative velocity of the UAV CoM, and its part in the rotor plane
            r0 = quat_entries(payload[3], payload[4], payload[5], payload[6])
            vx0, vy0, vz0 = payload[7:10]
            p0, q0, w0z = payload[10:13]
            sx, sy, sz = self.s[k]
            cx, cy, cz = q0 * sz - w0z * sy, w0z * sx - p0 * sz, p0 * sy - q0 * sx  # w0 x s
            ux = vx0 + r0[0] * cx + r0[1] * cy + r0[2] * cz - wind[0]
            uy = vy0 + r0[3] * cx + r0[4] * cy + r0[5] * cz - wind[1]
            uz = vz0 + r0[6] * cx + r0[7] * cy + r0[8] * cz - wind[2]
            along = ux * b3x + uy * b3y + uz * b3z
            px, py, pz = ux - along * b3x, uy - along * b3y, uz - along * b3z
            spin = abs(ws[0]) + abs(ws[1]) + abs(ws[2]) + abs(ws[3])
            cd = spin * rotor.rotor_drag_coefficient
            cm = spin * rotor.rolling_moment_coefficient
            fx, fy, fz = fx - cd * px, fy - cd * py, fz - cd * pz
            twx, twy, twz = twx - cm * px, twy - cm * py, twz - cm * pz
        return (fx, fy, fz), (twx, twy, twz)

    def _drag(self, wind: tuple[float, float, float]) -> None:
        """Body drag of the payload frame, rods and UAV frames into ``xfrc_applied``."""
        a = self.air
        kernels.air_drag(
            self.data.qpos, self.data.qvel, self.data.xfrc_applied, self.payload_body, self._body_ids,
            self._rho_arr, self._s_arr, self._com, wind[0], wind[1], wind[2], a.density, self._cda_frame,
            a.rod_drag_area, a.uav_drag_area,
        )  # fmt: skip

    def _step_compiled(
        self, tg: np.ndarray, n_steps: int, wind0: tuple[float, float, float], decay: float, kick: float
    ) -> Observation:
        """:meth:`MuJoCoBackend.step` with the work between two ``mj_step`` calls in one compiled
        call (``kernels.mujoco_inputs``: the IMU sample, the gust, the wrenches, the drag) and
        the estimator compiled (``SensorSuite.estimate_compiled``)."""
        a = self._arrays
        d = self.data
        m, mj_step = self.model, self.mujoco.mj_step
        ws = np.array(self.rotors.speeds, dtype=float)
        air = self.air
        drag = bool(air.rotor_drag)
        eff = np.array(self.rotors.efficiency, dtype=float)
        self.gust = gust = np.array(self.gust, dtype=float)  # updated in place by the kernel
        noise = self.rng.standard_normal((n_steps, 3)) if kick > 0 else self._no_noise
        sens = self.sensors
        imu = sens.imu if sens is not None else self._no_imu
        period = sens.period if sens is not None else math.inf
        inputs, hook, dt = kernels.mujoco_inputs, self.frame_hook, self.dt
        args = (
            d.qpos, d.qvel, d.qacc, ws, tg, d.xfrc_applied, self._body_ids, self._s_arr, np.array(wind0), gust, noise,
            np.zeros(1, dtype=np.int64), decay, kick, drag, self._drag_cd, self._drag_cm, a.uj, a.kr, a.kw,
            a.arm, a.km, a.fmax, a.kf, a.wmax, a.up, a.down, eff, self._body_drag, self.payload_body,
            self._rho_arr, self._com, air.density, self._cda_frame, air.rod_drag_area, air.uav_drag_area, imu,
        )  # fmt: skip
        step_c = _mj_step_c(self.mujoco) if hook is None and not self.contacts else None
        if step_c is not None:  # the whole loop compiled, MuJoCo's C mj_step called from it
            clock = np.array([self.t])
            left = n_steps
            while left > 0:
                t_last = sens.t_last_est if sens is not None else 0.0
                # MjModel/MjData's address is MuJoCo's own (private) attribute: the C structs mj_step takes
                done = kernels.mujoco_run(step_c, m._address, d._address, left, dt, clock, period, t_last,  # noqa: SLF001
                                          sens is not None, imu, args)  # fmt: skip
                left -= done
                self.t = float(clock[0])
                if sens is not None and self.t - sens.t_last_est >= period - 1e-9:
                    sens.estimate_compiled(self.t, self)
        else:  # per step from Python: a frame hook (video), or contacts (a MuJoCo error reaches Python)
            for _ in range(n_steps):
                inputs(*args)  # the same arguments all period: the kernel counts the noise row itself
                mj_step(m, d)
                self.t += dt
                if hook is not None:
                    hook(self.t, d)
                if sens is not None:
                    imu[7] = 1.0  # this state's IMU sample: added by the next call (or the filter)
                    if self.t - sens.t_last_est >= period - 1e-9:
                        sens.estimate_compiled(self.t, self)
        self.rotors.speeds = ws.tolist()
        self._ws_last = ws
        self.check_warnings()
        if not np.all(np.isfinite(d.qpos)):
            raise FloatingPointError(f"MuJoCo state is not finite at t = {self.t:.3f} s")
        return self._observe()


_MJ_STEP: list[Any] = []


def _mj_step_c(mujoco: Any) -> int | None:
    """The address of MuJoCo's C ``mj_step(const mjModel*, mjData*)`` (numba calls it in
    ``kernels.mujoco_run``), from the library the bindings load; None when it cannot be found
    (the per-step loop in Python runs then)."""
    if not _MJ_STEP:
        import ctypes
        import glob

        found = sorted(glob.glob(os.path.join(os.path.dirname(mujoco.__file__), "libmujoco.so*")))
        fn = None
        if found and kernels.AVAILABLE and hasattr(mujoco.MjData, "_address"):
            try:
                fn = c_address(ctypes.CDLL(found[-1]).mj_step) or None
            except (OSError, AttributeError):
                fn = None
        _MJ_STEP.append(fn)
    return _MJ_STEP[0]


def build_mujoco(setup: BackendSetup) -> MuJoCoBackend:
    """The MuJoCo backend for a flight (registered as ``"mujoco"``), with sensors unless ideal."""
    from payloadstl.sim.sensors import SensorSuite

    opts = setup.backend
    sensors = None if setup.sensors.ideal else SensorSuite(setup.sensors, opts.dt, setup.disturbance)
    d = setup.disturbance
    return MuJoCoBackend(
        setup.system,
        dt=opts.dt,
        rotor_lag=opts.rotor_lag,
        air=setup.air,
        sensors=sensors,
        scene=setup.scene,
        fault=d.fault(),
        contacts=opts.contacts,
        com_offset=d.payload_com_offset,
        turbulence=d.turbulence_model(setup.air.wind),
        gust=d.gust if d.gust_speed > 0 and d.gust_duration > 0 else None,
    )
