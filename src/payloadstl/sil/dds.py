"""Cyclone DDS plumbing for software in the loop: the participant, ROS 2's QoS, the topics.

:class:`Bus` opens a participant on a DDS domain with the shipped loopback configuration
(``cyclonedds-loopback.xml``: bound to 127.0.0.1, multicast off, the one unicast peer
127.0.0.1), unless ``CYCLONEDDS_URI`` names the user's own. QoS follow ROS 2's profiles:
:data:`SENSOR_QOS` (``rmw_qos_profile_sensor_data``: best effort, volatile, keep last 5) for
the state streams ROS tools read, :data:`RELIABLE_QOS` (the default profile: reliable,
volatile, keep last 10) for the commands and the lockstep state, :data:`LATCHED_QOS`
(reliable, transient local, keep last 1) for the simulator's description. Every writer
sends plain CDR (XCDR1), as ``rmw_cyclonedds``.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from payloadstl.sil import messages as msg

try:
    from cyclonedds.core import (
        DDSException,
        InstanceState,
        Policy,
        Qos,
        ReadCondition,
        SampleState,
        ViewState,
        WaitSet,
    )
    from cyclonedds.domain import Domain, DomainParticipant
    from cyclonedds.pub import DataWriter
    from cyclonedds.sub import DataReader
    from cyclonedds.topic import Topic
    from cyclonedds.util import duration
except ImportError as exc:  # pragma: no cover - messages raised first
    raise ImportError("pip install 'payloadstl[sil]'") from exc

LOOPBACK_CONFIG = Path(__file__).with_name("cyclonedds-loopback.xml")
_XCDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)
SENSOR_QOS = Qos(
    Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5), _XCDR1
)
RELIABLE_QOS = Qos(
    Policy.Reliability.Reliable(duration(seconds=1)),
    Policy.Durability.Volatile,
    Policy.History.KeepLast(10),
    _XCDR1,
)
LATCHED_QOS = Qos(
    Policy.Reliability.Reliable(duration(seconds=1)),
    Policy.Durability.TransientLocal,
    Policy.History.KeepLast(1),
    _XCDR1,
)


@dataclass(frozen=True)
class TopicSpec:
    """A ROS 2 topic: its name, message type and QoS."""

    name: str
    type: Any
    qos: Any


#: the topics of one flight (ROS 2 names; on the wire with the rt/ prefix)
CLOCK = TopicSpec("/clock", msg.Clock, SENSOR_QOS)
ODOM = TopicSpec("/payload/odom", msg.Odometry, SENSOR_QOS)  # the estimate the controller uses
ODOM_TRUTH = TopicSpec("/payload/ground_truth/odom", msg.Odometry, SENSOR_QOS)
POSE = TopicSpec("/payload/pose", msg.PoseStamped, SENSOR_QOS)  # the truth
IMU = TopicSpec("/payload/imu", msg.Imu, SENSOR_QOS)  # with sensors: the last IMU reading
STATE = TopicSpec("/payloadstl/plant_state", msg.PlantState, RELIABLE_QOS)
COMMAND = TopicSpec("/payloadstl/uav_command", msg.UavForceCommand, RELIABLE_QOS)
ROBUSTNESS = TopicSpec("/payloadstl/robustness", msg.Robustness, RELIABLE_QOS)
SIM_INFO = TopicSpec("/payloadstl/sim_info", msg.SimInfo, LATCHED_QOS)
TF = TopicSpec("/tf", msg.TFMessage, RELIABLE_QOS)  # world -> payload, world -> uavK, per state
TF_STATIC = TopicSpec("/tf_static", msg.TFMessage, LATCHED_QOS)  # payload -> rodK (the attachments)
SCENE = TopicSpec("/payloadstl/scene", msg.MarkerArray, LATCHED_QOS)  # node: stops, obstacles, tubes


def uav_odom(k: int) -> TopicSpec:
    """UAV ``k`` (1-based)'s pose and body rates."""
    return TopicSpec(f"/uav{k}/odom", msg.Odometry, SENSOR_QOS)


#: the domains this process configured (a domain lives as long as the process: its participants
#: would go with it)
_DOMAINS: dict[int, Any] = {}


class Bus:
    """One DDS participant and its topics, readers and writers.

    Parameters
    ----------
    domain_id : int
        DDS domain (ROS 2's ``ROS_DOMAIN_ID``), 0-232.
    """

    def __init__(self, domain_id: int) -> None:
        if not 0 <= domain_id <= 232:
            raise ValueError(f"DDS domain id must be 0-232, got {domain_id}")
        self.domain_id = domain_id
        # the user's own configuration if they name one, else loopback only
        if not os.environ.get("CYCLONEDDS_URI") and domain_id not in _DOMAINS:
            try:
                _DOMAINS[domain_id] = Domain(domain_id, LOOPBACK_CONFIG.read_text(encoding="utf-8"))
            except DDSException as exc:  # configured already in this process, by its own Domain
                if exc.code != DDSException.DDS_RETCODE_PRECONDITION_NOT_MET:
                    raise
        self.participant = DomainParticipant(domain_id)
        self._topics: dict[str, Any] = {}

    def _topic(self, spec: TopicSpec) -> Any:
        if spec.name not in self._topics:
            self._topics[spec.name] = Topic(
                self.participant, msg.ros_topic(spec.name), spec.type, qos=spec.qos
            )
        return self._topics[spec.name]

    def writer(self, spec: TopicSpec) -> Any:
        return DataWriter(self.participant, self._topic(spec), qos=spec.qos)

    def reader(self, spec: TopicSpec) -> Reader:
        return Reader(self.participant, DataReader(self.participant, self._topic(spec), qos=spec.qos))


class Reader:
    """A data reader with a wait set: :meth:`take` waits up to a timeout for samples."""

    def __init__(self, participant: Any, reader: Any) -> None:
        self.reader = reader
        self._ws = WaitSet(participant)
        self._ws.attach(ReadCondition(reader, SampleState.Any | ViewState.Any | InstanceState.Any))

    def take(self, timeout: float) -> list[Any]:
        """The samples that arrived, waiting up to ``timeout`` s (wall) for the first (with
        Cyclone's ``InvalidSample`` notices of writers that went away: callers keep their type)."""
        got = self.reader.take(N=64)
        if got:
            return list(got)
        if timeout > 0.0:
            self._ws.wait(duration(seconds=timeout))
            return list(self.reader.take(N=64))
        return []

    def matched(self) -> int:
        """Writers matched to this reader."""
        return len(self.reader.get_matched_publications())


def wait_until(predicate: Any, timeout: float, step: float = 0.005) -> bool:
    """Poll ``predicate()`` until it is true or ``timeout`` s (wall) pass."""
    end = time.monotonic() + timeout
    while True:
        if predicate():
            return True
        if time.monotonic() >= end:
            return False
        time.sleep(step)


__all__ = [
    "CLOCK",
    "COMMAND",
    "IMU",
    "LATCHED_QOS",
    "LOOPBACK_CONFIG",
    "ODOM",
    "ODOM_TRUTH",
    "POSE",
    "RELIABLE_QOS",
    "ROBUSTNESS",
    "SCENE",
    "SENSOR_QOS",
    "SIM_INFO",
    "STATE",
    "TF",
    "TF_STATIC",
    "Bus",
    "Reader",
    "TopicSpec",
    "uav_odom",
    "wait_until",
]
