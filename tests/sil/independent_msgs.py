"""payloadstl_msgs/Robustness written here from its .msg file, independently of the project's
classes (no ``from __future__ import annotations``: Cyclone DDS reads the field types)."""

from dataclasses import dataclass, field

import cyclonedds.idl.annotations as annotate
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, uint32


@dataclass
@annotate.final
class Stamp(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


@dataclass
@annotate.final
class Head(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Stamp = field(default_factory=Stamp)
    frame_id: str = ""


@dataclass
@annotate.final
class Interval(IdlStruct, typename="payloadstl_msgs::msg::dds_::Robustness_"):
    header: Head = field(default_factory=Head)
    lo: float64 = 0.0
    hi: float64 = 0.0
    verdict: str = ""
    b: float64 = 0.0
