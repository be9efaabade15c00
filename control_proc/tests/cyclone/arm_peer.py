"""An arm on ROS 2 written against Eclipse Cyclone DDS (the C library behind one of ROS 2's
standard middlewares), independently of the project's Rust wire: ROS 2's wire names
(`rt/` topics, `<pkg>::msg::dds_::<Type>_` types, CDR) are spelled out here from the .msg
definitions.

It plays a twist-driven arm: every TwistStamped received on rt/dinobot/twist is printed as
one JSON line on stdout (values, frame id, stamp), and the tool pose it integrates from them
is published as PoseStamped on rt/dinobot/tool_pose at 250 Hz, in base_link, the tool
pointing down (half a turn about x). It runs until stdin closes.

With `--camera`, it is also the wrist camera, as the RealSense driver publishes it: at
30 Hz a 64x48 rgb8 colour image, a 16UC1 depth image registered to it (400 mm everywhere)
and their CameraInfo, all stamped LAG_MS before they are sent with the pose the arm had
then (a camera's latency); the image's first two bytes number it. Each image is printed as
a JSON line too: its number, the position it was taken at and the newest position.
"""

import collections
import json
import sys
import threading
import time
from dataclasses import dataclass

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl.types import array, float64, int32, sequence, uint8, uint32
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


@dataclass
class Image(IdlStruct, typename="sensor_msgs::msg::dds_::Image_"):
    header: Header
    height: uint32
    width: uint32
    encoding: str
    is_bigendian: uint8
    step: uint32
    data: sequence[uint8]


@dataclass
class RegionOfInterest(IdlStruct, typename="sensor_msgs::msg::dds_::RegionOfInterest_"):
    x_offset: uint32
    y_offset: uint32
    height: uint32
    width: uint32
    do_rectify: bool


@dataclass
class CameraInfo(IdlStruct, typename="sensor_msgs::msg::dds_::CameraInfo_"):
    header: Header
    height: uint32
    width: uint32
    distortion_model: str
    d: sequence[float64]
    k: array[float64, 9]
    r: array[float64, 9]
    p: array[float64, 12]
    binning_x: uint32
    binning_y: uint32
    roi: RegionOfInterest


WIDTH, HEIGHT, FX, CX, CY = 64, 48, 60.0, 31.5, 23.5
DEPTH_MM = 400
LAG_MS = 50


class Camera:
    """The wrist camera's three topics."""

    def __init__(self, participant, qos):
        topic = lambda name, ty: Topic(participant, name, ty)
        self.color = DataWriter(participant, topic("rt/camera/color/image_raw", Image), qos=qos)
        self.depth = DataWriter(
            participant, topic("rt/camera/aligned_depth_to_color/image_raw", Image), qos=qos)
        self.info = DataWriter(participant, topic("rt/camera/color/camera_info", CameraInfo), qos=qos)
        self.count = 0

    def publish(self, stamp, position, newest):
        self.count += 1
        frame = "camera_color_optical_frame"
        header = Header(stamp=stamp, frame_id=frame)
        rgb = bytearray((i * 7) % 251 for i in range(WIDTH * HEIGHT * 3))
        rgb[0], rgb[1] = self.count & 0xFF, self.count >> 8
        depth = DEPTH_MM.to_bytes(2, "little") * (WIDTH * HEIGHT)
        self.info.write(CameraInfo(
            header=header, height=HEIGHT, width=WIDTH, distortion_model="plumb_bob",
            d=[0.0] * 5, k=[FX, 0.0, CX, 0.0, FX, CY, 0.0, 0.0, 1.0],
            r=[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
            p=[FX, 0.0, CX, 0.0, 0.0, FX, CY, 0.0, 0.0, 0.0, 1.0, 0.0],
            binning_x=0, binning_y=0,
            roi=RegionOfInterest(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)))
        self.color.write(Image(header=header, height=HEIGHT, width=WIDTH, encoding="rgb8",
                               is_bigendian=0, step=WIDTH * 3, data=bytes(rgb)))
        self.depth.write(Image(header=header, height=HEIGHT, width=WIDTH, encoding="16UC1",
                               is_bigendian=0, step=WIDTH * 2, data=depth))
        print(json.dumps({"image": self.count, "position": position, "newest": newest}), flush=True)


def now_stamp():
    ns = time.time_ns()
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def main():
    args = [a for a in sys.argv[1:] if a != "--camera"]
    start = [float(v) for v in args[:3]] if len(args) >= 3 else [0.0, 0.0, 0.43]
    participant = DomainParticipant(0)
    reliable = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)), Policy.History.KeepLast(10))
    best_effort = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(5))
    twists = DataReader(participant, Topic(participant, "rt/dinobot/twist", TwistStamped), qos=reliable)
    poses = DataWriter(participant, Topic(participant, "rt/dinobot/tool_pose", PoseStamped), qos=best_effort)

    camera = Camera(participant, best_effort) if "--camera" in sys.argv else None
    poses_sent = collections.deque(maxlen=250)
    next_image = time.monotonic()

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
        stamp = now_stamp()
        poses.write(PoseStamped(
            header=Header(stamp=stamp, frame_id="base_link"),
            pose=Pose(position=Point(*position), orientation=Quaternion(1.0, 0.0, 0.0, 0.0)),
        ))
        poses_sent.append((time.time_ns(), stamp, list(position)))
        if camera and now >= next_image:
            next_image = now + 1 / 30
            # The newest pose sent at least LAG_MS ago: the image shows the arm as it was then.
            lagged = [p for p in poses_sent if p[0] <= time.time_ns() - LAG_MS * 1_000_000]
            if lagged:
                camera.publish(lagged[-1][1], lagged[-1][2], list(position))
        time.sleep(0.004)


if __name__ == "__main__":
    main()
