# mypy: disable-error-code="call-arg"
"""ROS 2 messages as Cyclone DDS types: the standard ones the flight uses and the project's.

Each type carries ROS 2's DDS name (``pkg::msg::dds_::Type_``) and is ``final`` with plain
CDR (XCDR1, little endian), the layout ``rmw_cyclonedds`` puts on the wire, so a ROS 2
node on the same domain reads these topics as ordinary ones (topic names take ROS 2's
``rt/`` prefix, :func:`ros_topic`). The project's four messages are written as ``.msg``
files beside this module (``msg/``): :data:`PROJECT_MSGS`. Their layout is tested against
an independent CDR decoder (rosbags) reading the same bytes.

Needs the ``sil`` extra (``pip install 'payloadstl[sil]'``).
"""

# no `from __future__ import annotations`: Cyclone DDS reads the field types at run time
import math
from dataclasses import dataclass, field
from pathlib import Path

try:
    import cyclonedds.idl.annotations as annotate
    from cyclonedds.idl import IdlStruct
    from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint8, uint32
except ImportError as exc:  # pragma: no cover - exercised without the extra
    from payloadstl.errors import BackendUnavailable

    raise BackendUnavailable("software in the loop needs Cyclone DDS: pip install 'payloadstl[sil]'") from exc

MSG_DIR = Path(__file__).with_name("msg")
#: the project's messages: ROS 2 type name -> its .msg file
PROJECT_MSGS = {
    "payloadstl_msgs/msg/UavForceCommand": MSG_DIR / "UavForceCommand.msg",
    "payloadstl_msgs/msg/PlantState": MSG_DIR / "PlantState.msg",
    "payloadstl_msgs/msg/Robustness": MSG_DIR / "Robustness.msg",
    "payloadstl_msgs/msg/SimInfo": MSG_DIR / "SimInfo.msg",
}


def ros_topic(name: str) -> str:
    """The DDS topic of ROS 2 topic ``name`` (``/clock`` -> ``rt/clock``)."""
    return "rt/" + name.lstrip("/")


# ------------------------------------------------------------------ standard messages


@dataclass
@annotate.final
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0

    @classmethod
    def of(cls, t: float) -> "Time":
        """Simulated time ``t`` (s, >= 0) as seconds and nanoseconds."""
        sec = math.floor(t)
        nsec = round((t - sec) * 1e9)
        if nsec >= 1_000_000_000:
            sec, nsec = sec + 1, nsec - 1_000_000_000
        return cls(int(sec), int(nsec))

    def seconds(self) -> float:
        return self.sec + self.nanosec * 1e-9


@dataclass
@annotate.final
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
@annotate.final
class Clock(IdlStruct, typename="rosgraph_msgs::msg::dds_::Clock_"):
    clock: Time = field(default_factory=Time)


@dataclass
@annotate.final
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
@annotate.final
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
@annotate.final
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
@annotate.final
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
@annotate.final
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
@annotate.final
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
@annotate.final
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
@annotate.final
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    """Pose in ``header.frame_id`` (world, ENU), twist in ``child_frame_id`` (the body, FLU)."""

    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
@annotate.final
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
@annotate.final
class Imu(IdlStruct, typename="sensor_msgs::msg::dds_::Imu_"):
    """An IMU reading in ``header.frame_id`` (the body, FLU): attitude, rates, specific force."""

    header: Header = field(default_factory=Header)
    orientation: Quaternion = field(default_factory=Quaternion)
    orientation_covariance: array[float64, 9] = field(default_factory=lambda: [0.0] * 9)
    angular_velocity: Vector3 = field(default_factory=Vector3)
    angular_velocity_covariance: array[float64, 9] = field(default_factory=lambda: [0.0] * 9)
    linear_acceleration: Vector3 = field(default_factory=Vector3)
    linear_acceleration_covariance: array[float64, 9] = field(default_factory=lambda: [0.0] * 9)


@dataclass
@annotate.final
class Transform(IdlStruct, typename="geometry_msgs::msg::dds_::Transform_"):
    translation: Vector3 = field(default_factory=Vector3)
    rotation: Quaternion = field(default_factory=Quaternion)


@dataclass
@annotate.final
class TransformStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TransformStamped_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    transform: Transform = field(default_factory=Transform)


@dataclass
@annotate.final
class TFMessage(IdlStruct, typename="tf2_msgs::msg::dds_::TFMessage_"):
    transforms: sequence[TransformStamped] = field(default_factory=list)


@dataclass
@annotate.final
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
@annotate.final
class ColorRGBA(IdlStruct, typename="std_msgs::msg::dds_::ColorRGBA_"):
    r: float32 = 0.0
    g: float32 = 0.0
    b: float32 = 0.0
    a: float32 = 1.0


@dataclass
@annotate.final
class CompressedImage(IdlStruct, typename="sensor_msgs::msg::dds_::CompressedImage_"):
    header: Header = field(default_factory=Header)
    format: str = ""
    data: sequence[uint8] = field(default_factory=list)


@dataclass
@annotate.final
class UVCoordinate(IdlStruct, typename="visualization_msgs::msg::dds_::UVCoordinate_"):
    u: float32 = 0.0
    v: float32 = 0.0


@dataclass
@annotate.final
class MeshFile(IdlStruct, typename="visualization_msgs::msg::dds_::MeshFile_"):
    filename: str = ""
    data: sequence[uint8] = field(default_factory=list)


@dataclass
@annotate.final
class Marker(IdlStruct, typename="visualization_msgs::msg::dds_::Marker_"):
    """visualization_msgs/Marker (ROS 2 Humble's layout, texture and mesh fields included)."""

    header: Header = field(default_factory=Header)
    ns: str = ""
    id: int32 = 0
    type: int32 = 0
    action: int32 = 0
    pose: Pose = field(default_factory=Pose)
    scale: Vector3 = field(default_factory=Vector3)
    color: ColorRGBA = field(default_factory=ColorRGBA)
    lifetime: Duration = field(default_factory=Duration)
    frame_locked: bool = False
    points: sequence[Point] = field(default_factory=list)
    colors: sequence[ColorRGBA] = field(default_factory=list)
    texture_resource: str = ""
    texture: CompressedImage = field(default_factory=CompressedImage)
    uv_coordinates: sequence[UVCoordinate] = field(default_factory=list)
    text: str = ""
    mesh_resource: str = ""
    mesh_file: MeshFile = field(default_factory=MeshFile)
    mesh_use_embedded_materials: bool = False


@dataclass
@annotate.final
class MarkerArray(IdlStruct, typename="visualization_msgs::msg::dds_::MarkerArray_"):
    markers: sequence[Marker] = field(default_factory=list)


# ------------------------------------------------------------------ the project's messages


@dataclass
@annotate.final
class UavForceCommand(IdlStruct, typename="payloadstl_msgs::msg::dds_::UavForceCommand_"):
    """``msg/UavForceCommand.msg``: each UAV's force (world ENU, N) and yaw (rad)."""

    header: Header = field(default_factory=Header)
    seq: uint32 = 0
    duration: float64 = 0.0
    forces: sequence[float64] = field(default_factory=list)
    yaw: sequence[float64] = field(default_factory=list)


@dataclass
@annotate.final
class PlantState(IdlStruct, typename="payloadstl_msgs::msg::dds_::PlantState_"):
    """``msg/PlantState.msg``: the multi-body state, exactly (see the .msg file)."""

    header: Header = field(default_factory=Header)
    seq: uint32 = 0
    n_uavs: uint32 = 0
    truth: sequence[float64] = field(default_factory=list)
    estimate: sequence[float64] = field(default_factory=list)
    rotor_thrusts: sequence[float64] = field(default_factory=list)
    contact: bool = False
    status: str = "ok"


@dataclass
@annotate.final
class Robustness(IdlStruct, typename="payloadstl_msgs::msg::dds_::Robustness_"):
    """``msg/Robustness.msg``: the online monitor's interval and the barrier value."""

    header: Header = field(default_factory=Header)
    lo: float64 = 0.0
    hi: float64 = 0.0
    verdict: str = "open"
    b: float64 = 0.0


@dataclass
@annotate.final
class SimInfo(IdlStruct, typename="payloadstl_msgs::msg::dds_::SimInfo_"):
    """``msg/SimInfo.msg``: what the simulator serves."""

    scenario: str = ""
    backend: str = ""
    physics_dt: float64 = 0.0
    period: float64 = 0.0
    mode: str = "lockstep"
    disturbances: sequence[str] = field(default_factory=list)
    n_uavs: uint32 = 0


__all__ = [
    "PROJECT_MSGS",
    "Clock",
    "Header",
    "Imu",
    "Marker",
    "MarkerArray",
    "Odometry",
    "PlantState",
    "Pose",
    "PoseStamped",
    "Robustness",
    "SimInfo",
    "TFMessage",
    "Time",
    "UavForceCommand",
    "ros_topic",
]
