"""The flight's objects as ROS 2 messages and back: states, commands, odometry.

States travel exactly (float64, rotation matrices row-major) in ``PlantState``, so a flight
over DDS equals the in-process one; the ROS-facing ``nav_msgs/Odometry`` carries the same
payload pose as a quaternion (frames: world ENU, body FLU; twist in the body frame, as ROS
specifies for ``child_frame_id``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from payloadstl.control.command import UAVCommand
from payloadstl.model.payload import PayloadState
from payloadstl.model.rigid_body import matrix_to_quat
from payloadstl.sil import messages as msg


def state_vector(s: PayloadState) -> list[float]:
    """position, rotation (row-major), velocity, angular velocity, then per UAV R and omega."""
    n = s.n_uavs
    parts = [s.position, s.rotation.ravel(), s.velocity, s.angular_velocity]
    for k in range(n):
        parts += [s.uav_rotations[k].ravel(), s.uav_angular_velocities[k]]
    return np.concatenate(parts).tolist()


def state_of(v: list[float] | np.ndarray, n_uavs: int) -> PayloadState:
    """The inverse of :func:`state_vector` (raises ValueError for a wrong length)."""
    a = np.asarray(v, dtype=float)
    if a.size != 18 + 12 * n_uavs:
        raise ValueError(f"a state of {n_uavs} UAVs has {18 + 12 * n_uavs} values, got {a.size}")
    uav = a[18:].reshape(n_uavs, 12)
    return PayloadState(
        position=a[0:3],
        rotation=a[3:12].reshape(3, 3),
        velocity=a[12:15],
        angular_velocity=a[15:18],
        uav_rotations=uav[:, :9].reshape(n_uavs, 3, 3),
        uav_angular_velocities=uav[:, 9:],
    )


def command_msg(cmd: UAVCommand, seq: int, t: float, hold: float) -> msg.UavForceCommand:
    """``cmd`` answering plant state ``seq`` at simulated time ``t``, to hold ``hold`` s."""
    return msg.UavForceCommand(
        msg.Header(msg.Time.of(t), "world"),
        seq,
        float(hold),
        np.asarray(cmd.forces, dtype=float).ravel().tolist(),
        np.asarray(cmd.yaw, dtype=float).tolist(),
    )


def command_of(m: msg.UavForceCommand, n_uavs: int) -> UAVCommand:
    """The command a message carries (raises ValueError for a wrong size or a non-finite value)."""
    f = np.asarray(m.forces, dtype=float)
    yaw = np.asarray(m.yaw, dtype=float)
    if f.size != 3 * n_uavs or yaw.size != n_uavs:
        raise ValueError(f"a command for {n_uavs} UAVs has {3 * n_uavs} forces and {n_uavs} yaws")
    if not (np.all(np.isfinite(f)) and np.all(np.isfinite(yaw))):
        raise ValueError("a command with a non-finite force or yaw")
    return UAVCommand(f.reshape(n_uavs, 3), yaw)


def odometry(
    t: float, position: np.ndarray, rotation: np.ndarray, velocity: np.ndarray, omega: np.ndarray, child: str
) -> msg.Odometry:
    """nav_msgs/Odometry: pose in the world (ENU), twist in the body frame ``child``."""
    v_body = rotation.T @ velocity
    pose = msg.Pose(msg.Point(*map(float, position)), _quaternion(rotation))
    twist = msg.Twist(msg.Vector3(*map(float, v_body)), msg.Vector3(*map(float, omega)))
    return msg.Odometry(
        msg.Header(msg.Time.of(t), "world"),
        child,
        msg.PoseWithCovariance(pose, [0.0] * 36),
        msg.TwistWithCovariance(twist, [0.0] * 36),
    )


def _quaternion(rotation: np.ndarray) -> msg.Quaternion:
    w, x, y, z = matrix_to_quat(rotation)
    return msg.Quaternion(float(x), float(y), float(z), float(w))


def pose_stamped(t: float, s: PayloadState) -> msg.PoseStamped:
    """geometry_msgs/PoseStamped of the payload in the world (ENU)."""
    point = msg.Point(*map(float, s.position))
    return msg.PoseStamped(msg.Header(msg.Time.of(t), "world"), msg.Pose(point, _quaternion(s.rotation)))


def imu(t: float, rotation: np.ndarray, rates: np.ndarray, specific_force: np.ndarray) -> msg.Imu:
    """sensor_msgs/Imu in the payload body frame: attitude (estimate), rates, specific force."""
    return msg.Imu(
        msg.Header(msg.Time.of(t), "payload"),
        _quaternion(rotation),
        [0.0] * 9,
        msg.Vector3(*map(float, rates)),
        [0.0] * 9,
        msg.Vector3(*map(float, specific_force)),
        [0.0] * 9,
    )


def transforms(t: float, s: PayloadState, uav_positions: np.ndarray) -> msg.TFMessage:
    """tf2_msgs/TFMessage: world -> payload (its pose) and world -> uavK (each UAV's CoM,
    ``uav_positions`` (N, 3) m, world, and its attitude)."""
    stamp = msg.Time.of(t)

    def tf(child: str, p: np.ndarray, r: np.ndarray) -> msg.TransformStamped:
        return msg.TransformStamped(msg.Header(stamp, "world"), child,
                                    msg.Transform(msg.Vector3(*map(float, p)), _quaternion(r)))  # fmt: skip

    out = [tf("payload", s.position, s.rotation)]
    out += [tf(f"uav{k + 1}", uav_positions[k], s.uav_rotations[k]) for k in range(s.n_uavs)]
    return msg.TFMessage(out)


def static_transforms(attachments: list[tuple[float, float, float]]) -> msg.TFMessage:
    """tf2_msgs/TFMessage, static: payload -> rodK at each rod's attachment (payload frame, m)."""
    return msg.TFMessage([
        msg.TransformStamped(msg.Header(msg.Time(), "payload"), f"rod{k + 1}",
                             msg.Transform(msg.Vector3(*map(float, a)), msg.Quaternion()))
        for k, a in enumerate(attachments)
    ])  # fmt: skip


CUBE, SPHERE, LINE_STRIP = 1, 2, 4  # visualization_msgs/Marker types
#: an axis-aligned box ``(lo, hi)``, world m
Box = tuple[tuple[float, float, float], tuple[float, float, float]]


def scene_markers(
    stops: list[tuple[tuple[float, float, float], float]],
    obstacles: list[tuple[tuple[float, float, float], float]],
    tubes: list[list[tuple[float, float, float]]],
    boxes: Sequence[tuple[Box, bool]] = (),
) -> msg.MarkerArray:
    """visualization_msgs/MarkerArray in the world frame: each stop a green sphere of its
    tolerance, each obstacle a red sphere, each tube's planned centre an orange line (m);
    ``boxes`` ``((lo, hi), inside)``: a box obstacle a red cube, a corridor's box (inside
    True) an olive one."""
    out: list[msg.Marker] = []

    def add(
        ns: str, kind: int, centre: tuple[float, float, float], d: float | tuple[float, float, float],
        rgba: tuple[float, ...], points: list[msg.Point] | None = None,
    ) -> None:  # fmt: skip
        sx, sy, sz = (d, d, d) if isinstance(d, float | int) else d
        pose = msg.Pose(msg.Point(*map(float, centre)), msg.Quaternion())
        out.append(
            msg.Marker(
                header=msg.Header(msg.Time(), "world"),
                ns=ns,
                id=len(out),
                type=kind,
                pose=pose,
                scale=msg.Vector3(float(sx), float(sy), float(sz)),
                color=msg.ColorRGBA(*rgba),
                points=points or [],
            )
        )

    for c, r in stops:
        add("stops", SPHERE, c, 2.0 * r, (0.1, 0.7, 0.2, 0.35))
    for c, r in obstacles:
        add("obstacles", SPHERE, c, 2.0 * r, (0.85, 0.1, 0.1, 0.6))
    for (lo, hi), inside in boxes:
        centre = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2)
        size = (hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2])
        rgba = (0.55, 0.6, 0.1, 0.15) if inside else (0.85, 0.1, 0.1, 0.6)
        add("corridors" if inside else "box obstacles", CUBE, centre, size, rgba)
    for pts in tubes:
        add(
            "tubes",
            LINE_STRIP,
            (0.0, 0.0, 0.0),
            0.05,
            (1.0, 0.6, 0.0, 1.0),
            [msg.Point(*map(float, q)) for q in pts],
        )
    return msg.MarkerArray(out)


def payload_odometry(t: float, s: PayloadState) -> msg.Odometry:
    return odometry(t, s.position, s.rotation, s.velocity, s.angular_velocity, "payload")


__all__ = [
    "command_msg",
    "command_of",
    "imu",
    "odometry",
    "payload_odometry",
    "pose_stamped",
    "scene_markers",
    "state_of",
    "state_vector",
    "static_transforms",
    "transforms",
]
