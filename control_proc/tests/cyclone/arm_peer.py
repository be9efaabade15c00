"""An arm on ROS 2 written against Eclipse Cyclone DDS (the C library behind one of ROS 2's
standard middlewares), independently of the project's Rust wire: ROS 2's wire names
(`rt/` topics, `<pkg>::msg::dds_::<Type>_` types, CDR) are spelled out here from the .msg
definitions.

It plays a twist-driven arm: every TwistStamped received on rt/dinobot/twist is printed as
one JSON line on stdout (values, frame id, stamp), and the tool pose it integrates from them
is published as PoseStamped on rt/dinobot/tool_pose at 250 Hz, in base_link, the tool
pointing down (half a turn about x). It runs until stdin closes.
"""

import json
import sys
import threading
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import float64, int32, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3
    angular: Vector3


@dataclass
class TwistStamped(IdlStruct, typename="geometry_msgs::msg::dds_::TwistStamped_"):
    header: Header
    twist: Twist


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64
    y: float64
    z: float64


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64
    y: float64
    z: float64
    w: float64


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point
    orientation: Quaternion


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header
    pose: Pose


def now_stamp():
    ns = time.time_ns()
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def main():
    start = [float(v) for v in sys.argv[1:4]] if len(sys.argv) >= 4 else [0.0, 0.0, 0.43]
    participant = DomainParticipant(0)
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(10))
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    twists = DataReader(participant, Topic(participant, "rt/dinobot/twist", TwistStamped), qos=reliable)
    poses = DataWriter(participant, Topic(participant, "rt/dinobot/tool_pose", PoseStamped), qos=best_effort)

    done = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), done.set()), daemon=True).start()

    position = list(start)
    velocity = [0.0, 0.0, 0.0]
    last = time.monotonic()
    while not done.is_set():
        for t in twists.take(N=100):
            if not isinstance(t, TwistStamped):
                continue
            lin, ang = t.twist.linear, t.twist.angular
            values = [lin.x, lin.y, lin.z, ang.x, ang.y, ang.z]
            stamp_ns = t.header.stamp.sec * 1_000_000_000 + t.header.stamp.nanosec
            print(json.dumps({"twist": values, "frame": t.header.frame_id,
                              "stamp_ns": stamp_ns, "received_ns": time.time_ns()}), flush=True)
            # The tool frame is the base's turned half a turn about x: y and z flip.
            velocity = [lin.x, -lin.y, -lin.z]
        now = time.monotonic()
        dt, last = now - last, now
        position = [p + v * dt for p, v in zip(position, velocity)]
        poses.write(PoseStamped(
            header=Header(stamp=now_stamp(), frame_id="base_link"),
            pose=Pose(position=Point(*position), orientation=Quaternion(1.0, 0.0, 0.0, 0.0)),
        ))
        time.sleep(0.004)


if __name__ == "__main__":
    main()
