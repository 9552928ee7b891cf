"""``flight.mcap``: a flight as a ROS 2 log that Foxglove (and ``ros2 bag``) opens.

Written from the trace (and the online monitor's interval) with the plain ``mcap`` writer,
the schemas and the CDR from rosbags' ROS 2 (Humble) type store plus the project's ``.msg``
files (``payloadstl/sil/msg``). Topics (log time = simulated time from 0):

- ``/payload/odom`` ``nav_msgs/Odometry``: the payload's pose (world ENU) and body twist.
- ``/tf`` ``tf2_msgs/TFMessage``: world -> payload per step; ``/tf_static``: payload -> rodK
  (the attachment point) -> uavK (the rod's length up, body z), once.
- ``/payloadstl/robustness`` ``payloadstl_msgs/Robustness``: the interval [lo, hi], the
  verdict and the barrier value b per step.
- ``/payloadstl/uav_thrust`` ``std_msgs/Float64MultiArray``: each UAV's total rotor thrust (N);
  ``/payloadstl/virtual_control`` ``geometry_msgs/Vector3Stamped``: the QP's acceleration
  command v (m/s^2, world). The commanded UAV forces are not in the trace (the SIL node's
  ``/payloadstl/uav_command`` carries them live).
- ``/scene`` ``visualization_msgs/MarkerArray``, once: the stops (spheres of their
  tolerance), the obstacles, the planned tube centres, the safe box's edges.

Needs the ``sil`` extra (``mcap``, ``rosbags``).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from payloadstl.errors import BackendUnavailable
from payloadstl.model.rigid_body import euler_zyx_to_matrix, matrix_to_quat
from payloadstl.report.plots import box_edges
from payloadstl.report.scene import scene_of_terms
from payloadstl.report.summary import RunSummary

FILE = "flight.mcap"
MSG_DIR = Path(__file__).resolve().parent.parent / "sil" / "msg"


def available() -> bool:
    try:
        import mcap  # noqa: F401
        import rosbags  # noqa: F401
    except ImportError:
        return False
    return True


def typestore() -> Any:
    """rosbags' ROS 2 Humble type store with the project's messages registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    for f in sorted(MSG_DIR.glob("*.msg")):
        ts.register(get_types_from_msg(f.read_text(encoding="utf-8"), f"payloadstl_msgs/msg/{f.stem}"))
    return ts


def write_mcap(
    path: Path,
    trace: Mapping[str, np.ndarray],
    summary: RunSummary,
    interval: tuple[np.ndarray, np.ndarray, str] | None = None,
    uavs: list[tuple[tuple[float, float, float], float]] | None = None,
) -> Path:
    """Write ``path`` (see module docstring).

    ``interval`` the online monitor's (lo, hi) per trace row and its final verdict;
    ``uavs`` each UAV's (attachment in the payload frame (m), rod length (m)).
    """
    try:
        from mcap.writer import Writer
    except ImportError as exc:
        raise BackendUnavailable("flight.mcap needs mcap and rosbags: pip install 'payloadstl[sil]'") from exc
    ts = typestore()
    T = ts.types

    def stamp(t: float) -> Any:
        sec, nsec = divmod(round(t * 1e9), 1_000_000_000)  # 0.9999999999 s is (1, 0), not (0, 0)
        return T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=int(nsec))

    def header(t: float, frame: str = "world") -> Any:
        return T["std_msgs/msg/Header"](stamp=stamp(t), frame_id=frame)

    vec = T["geometry_msgs/msg/Vector3"]
    quat = T["geometry_msgs/msg/Quaternion"]
    point = T["geometry_msgs/msg/Point"]
    cov = np.zeros(36)

    def transform(t: float, parent: str, child: str, p: Any, q: tuple[float, ...]) -> Any:
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(t, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](
                translation=vec(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                rotation=quat(x=q[0], y=q[1], z=q[2], w=q[3]),
            ),
        )

    tt = np.asarray(trace["t"], dtype=float)
    n_uavs = sum(1 for k in trace if k.startswith("uav") and k.endswith("_thrust"))
    with Path(path).open("wb") as handle:
        w = Writer(handle)
        w.start(profile="ros2", library="payloadstl")
        chans: dict[str, int] = {}

        def channel(topic: str, typename: str) -> int:
            if topic not in chans:
                text, _ = ts.generate_msgdef(typename, ros_version=2)
                sid = w.register_schema(name=typename, encoding="ros2msg", data=text.encode())
                chans[topic] = w.register_channel(topic=topic, message_encoding="cdr", schema_id=sid)
            return chans[topic]

        def put(topic: str, typename: str, t: float, message: Any) -> None:
            ns = round(t * 1e9)
            w.add_message(
                channel(topic, typename),
                log_time=ns,
                data=ts.serialize_cdr(message, typename),
                publish_time=ns,
            )

        # the scene and the static frames, at the first time stamp
        t0 = float(tt[0])
        put(
            "/scene",
            "visualization_msgs/msg/MarkerArray",
            t0,
            T["visualization_msgs/msg/MarkerArray"](markers=_markers(T, header(t0), summary, trace)),
        )
        if uavs:
            static = []
            for k, (att, length) in enumerate(uavs):
                static.append(transform(t0, "payload", f"rod{k + 1}", att, (0.0, 0.0, 0.0, 1.0)))
                static.append(
                    transform(t0, f"rod{k + 1}", f"uav{k + 1}", (0.0, 0.0, length), (0.0, 0.0, 0.0, 1.0))
                )
            put("/tf_static", "tf2_msgs/msg/TFMessage", t0, T["tf2_msgs/msg/TFMessage"](transforms=static))
        cols = {k: np.asarray(v, dtype=float) for k, v in trace.items()}
        for i, t in enumerate(tt.tolist()):
            p = (cols["x"][i], cols["y"][i], cols["z"][i])
            r = euler_zyx_to_matrix(cols["roll"][i], cols["pitch"][i], cols["yaw"][i])
            qw, x, y, z = matrix_to_quat(r)
            q = (x, y, z, qw)
            v_world = np.array([cols["vx"][i], cols["vy"][i], cols["vz"][i]])
            vb = r.T @ v_world
            pose = T["geometry_msgs/msg/Pose"](
                position=point(x=p[0], y=p[1], z=p[2]), orientation=quat(x=x, y=y, z=z, w=qw)
            )
            twist = T["geometry_msgs/msg/Twist"](
                linear=vec(x=vb[0], y=vb[1], z=vb[2]), angular=vec(x=0.0, y=0.0, z=0.0)
            )
            put(
                "/payload/odom",
                "nav_msgs/msg/Odometry",
                t,
                T["nav_msgs/msg/Odometry"](
                    header=header(t),
                    child_frame_id="payload",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov),
                ),
            )
            put(
                "/tf",
                "tf2_msgs/msg/TFMessage",
                t,
                T["tf2_msgs/msg/TFMessage"](transforms=[transform(t, "world", "payload", p, q)]),
            )
            b = float(cols["b"][i]) if "b" in cols and cols.get("b_active", np.ones(1))[i] > 0 else math.nan
            if interval is not None:
                lo, hi = float(interval[0][i]), float(interval[1][i])
                verdict = "satisfied" if lo > 0 else "violated" if hi < 0 else "open"
                put(
                    "/payloadstl/robustness",
                    "payloadstl_msgs/msg/Robustness",
                    t,
                    T["payloadstl_msgs/msg/Robustness"](header=header(t), lo=lo, hi=hi, verdict=verdict, b=b),
                )
            if n_uavs:
                thrust = np.array([cols[f"uav{k + 1}_thrust"][i] for k in range(n_uavs)])
                put(
                    "/payloadstl/uav_thrust",
                    "std_msgs/msg/Float64MultiArray",
                    t,
                    T["std_msgs/msg/Float64MultiArray"](
                        layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0), data=thrust
                    ),
                )
            if "ax_cmd" in cols:
                put(
                    "/payloadstl/virtual_control",
                    "geometry_msgs/msg/Vector3Stamped",
                    t,
                    T["geometry_msgs/msg/Vector3Stamped"](
                        header=header(t),
                        vector=vec(x=cols["ax_cmd"][i], y=cols["ay_cmd"][i], z=cols["az_cmd"][i]),
                    ),
                )
        w.finish()
    return Path(path)


def _markers(T: Any, head: Any, summary: RunSummary, trace: Mapping[str, np.ndarray]) -> list[Any]:
    marker = T["visualization_msgs/msg/Marker"]
    color = T["std_msgs/msg/ColorRGBA"]
    point = T["geometry_msgs/msg/Point"]
    dur = T["builtin_interfaces/msg/Duration"](sec=0, nanosec=0)
    ident = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0)
    out: list[Any] = []

    def add(
        ns: str,
        kind: int,
        centre: Any,
        scale: tuple[float, float, float],
        rgba: tuple[float, ...],
        points: list[Any] | None = None,
    ) -> None:
        pose = T["geometry_msgs/msg/Pose"](
            position=point(x=float(centre[0]), y=float(centre[1]), z=float(centre[2])), orientation=ident
        )
        out.append(
            marker(
                header=head,
                ns=ns,
                id=len(out),
                type=kind,
                action=0,
                pose=pose,
                scale=T["geometry_msgs/msg/Vector3"](x=scale[0], y=scale[1], z=scale[2]),
                color=color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3]),
                lifetime=dur,
                frame_locked=False,
                points=points or [],
                colors=[],
                texture_resource="",
                texture=T["sensor_msgs/msg/CompressedImage"](
                    header=head, format="", data=np.zeros(0, dtype=np.uint8)
                ),
                uv_coordinates=[],
                text="",
                mesh_resource="",
                mesh_file=T["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, dtype=np.uint8)),
                mesh_use_embedded_materials=False,
            )
        )

    for w in summary.waypoints:
        d = 2.0 * float(w.radius)
        add("stops", 2, w.center, (d, d, d), (0.1, 0.7, 0.2, 0.35))
    scene = scene_of_terms(summary.barrier_terms)
    for ob in scene.obstacles:
        d = 2.0 * ob.radius
        add("obstacles", 2, ob.center, (d, d, d), (0.85, 0.1, 0.1, 0.6))
    for tube in scene.tubes:
        pts = [point(x=a, y=b, z=c) for a, b, c in tube.points()]
        add("tubes", 4, (0.0, 0.0, 0.0), (0.05, 0.0, 0.0), (1.0, 0.6, 0.0, 1.0), pts)
    pts_xyz = np.column_stack([trace["x"], trace["y"], trace["z"]])
    extent = float(np.max(np.nanmax(pts_xyz, axis=0) - np.nanmin(pts_xyz, axis=0))) + 1.0
    edges = box_edges(summary.safe_box, extent)
    if edges:
        seg = [point(x=float(c[0]), y=float(c[1]), z=float(c[2])) for e in edges for c in e]
        add("safe_box", 5, (0.0, 0.0, 0.0), (0.02, 0.0, 0.0), (0.5, 0.5, 0.5, 1.0), seg)
    return out


__all__ = ["FILE", "available", "typestore", "write_mcap"]
