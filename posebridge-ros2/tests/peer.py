"""An independent ROS 2 peer for posebridge-ros2's tests: Eclipse Cyclone DDS (the PyPI
wheel ships libddsc) with the ROS 2 message types declared as IDL structs under rosidl's
DDS names, on ROS 2's `rt/` / `rq/` / `rr/` topics. No ROS install.

It plays the robot: publishes sensor_msgs/JointState (starting at --start, then wherever
each trajectory's point said, at the point's time), optionally camera frames as
sensor_msgs/CompressedImage, and records every trajectory_msgs/JointTrajectory and status
message as JSON lines on stdout. Commands on stdin: `estop`, `resume` (std_srvs/Trigger
calls), `images off`, `quit`.
"""

import argparse
import json
import sys
import threading
import time
from dataclasses import dataclass, field

from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.internal import InvalidSample
from cyclonedds.idl.types import float64, int32, sequence, uint8, uint32
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32
    nanosec: uint32


@dataclass
class Duration(IdlStruct, typename="builtin_interfaces::msg::dds_::Duration_"):
    sec: int32
    nanosec: uint32


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time
    frame_id: str


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header
    name: sequence[str]
    position: sequence[float64]
    velocity: sequence[float64]
    effort: sequence[float64]


@dataclass
class JointTrajectoryPoint(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectoryPoint_"):
    positions: sequence[float64]
    velocities: sequence[float64]
    accelerations: sequence[float64]
    effort: sequence[float64]
    time_from_start: Duration


@dataclass
class JointTrajectory(IdlStruct, typename="trajectory_msgs::msg::dds_::JointTrajectory_"):
    header: Header
    joint_names: sequence[str]
    points: sequence[JointTrajectoryPoint]


@dataclass
class CompressedImage(IdlStruct, typename="sensor_msgs::msg::dds_::CompressedImage_"):
    header: Header
    format: str
    data: sequence[uint8]


@dataclass
class String(IdlStruct, typename="std_msgs::msg::dds_::String_"):
    data: str


@dataclass
class TriggerRequest(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Request_"):
    structure_needs_at_least_one_member: uint8


@dataclass
class TriggerResponse(IdlStruct, typename="std_srvs::srv::dds_::Trigger_Response_"):
    success: bool
    message: str


# XCDR1, as ROS 2's RMWs (and RustDDS) use.
CDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)
RELIABLE = Qos(
    Policy.Reliability.Reliable(duration(seconds=1)),
    Policy.Durability.Volatile,
    Policy.History.KeepLast(100),
    CDR1,
)
SENSOR = Qos(
    Policy.Reliability.BestEffort,
    Policy.Durability.Volatile,
    Policy.History.KeepLast(1),
    CDR1,
)

lock = threading.Lock()


def emit(obj):
    with lock:
        sys.stdout.write(json.dumps(obj) + "\n")
        sys.stdout.flush()


def now_us():
    return time.time_ns() // 1000


def stamp(us):
    return Time(sec=us // 1_000_000, nanosec=(us % 1_000_000) * 1000)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, required=True)
    ap.add_argument("--names", required=True, help="controller joint names, comma-separated")
    ap.add_argument("--start", required=True, help="initial positions, comma-separated")
    ap.add_argument("--image", help="a JPEG to publish as the camera")
    ap.add_argument("--image-hz", type=float, default=15.0)
    ap.add_argument("--js-hz", type=float, default=50.0)
    ap.add_argument("--no-velocity", action="store_true")
    ap.add_argument("--traj-topic", default="/joint_trajectory_controller/joint_trajectory")
    ap.add_argument("--js-topic", default="/joint_states")
    ap.add_argument("--image-topic", default="/camera/image_raw/compressed")
    ap.add_argument("--status-topic", default="/posebridge_ros2/status")
    ap.add_argument("--estop-service", default="/posebridge_ros2/estop")
    ap.add_argument("--resume-service", default="/posebridge_ros2/resume")
    a = ap.parse_args()

    names = a.names.split(",")
    current = [float(x) for x in a.start.split(",")]
    dp = DomainParticipant(a.domain)
    traj_r = DataReader(dp, Topic(dp, "rt" + a.traj_topic, JointTrajectory, qos=RELIABLE), qos=RELIABLE)
    status_r = DataReader(dp, Topic(dp, "rt" + a.status_topic, String, qos=RELIABLE), qos=RELIABLE)
    js_w = DataWriter(dp, Topic(dp, "rt" + a.js_topic, JointState, qos=RELIABLE), qos=RELIABLE)
    img_w = DataWriter(dp, Topic(dp, "rt" + a.image_topic, CompressedImage, qos=SENSOR), qos=SENSOR)
    services = {}
    for verb, name in (("estop", a.estop_service), ("resume", a.resume_service)):
        rq = DataWriter(dp, Topic(dp, "rq" + name + "Request", TriggerRequest, qos=RELIABLE), qos=RELIABLE)
        rr = DataReader(dp, Topic(dp, "rr" + name + "Reply", TriggerResponse, qos=RELIABLE), qos=RELIABLE)
        services[verb] = (rq, rr)
    image = open(a.image, "rb").read() if a.image else None
    state = {"images": image is not None, "quit": False}

    def commands():
        for line in sys.stdin:
            cmd = line.strip()
            if cmd in services:
                rq, rr = services[cmd]
                sent = now_us()
                rq.write(TriggerRequest(structure_needs_at_least_one_member=0))
                deadline = time.time() + 5
                reply = None
                while reply is None and time.time() < deadline:
                    for r in rr.take(N=1):
                        if not isinstance(r, InvalidSample):
                            reply = r
                    time.sleep(0.002)
                emit({"t": cmd, "sent_us": sent, "recv_us": now_us(),
                      "success": None if reply is None else bool(reply.success),
                      "message": None if reply is None else reply.message})
            elif cmd == "images off":
                state["images"] = False
                emit({"t": "images_off", "us": now_us()})
            elif cmd == "quit":
                break
        state["quit"] = True

    threading.Thread(target=commands, daemon=True).start()
    emit({"t": "ready", "us": now_us()})
    next_js = next_img = time.time()
    schedule = []
    while not state["quit"]:
        t = time.time()
        for tr in traj_r.take(N=100):
            if isinstance(tr, InvalidSample):  # a writer went away: no data
                continue
            recv = now_us()
            p = tr.points[0] if tr.points else None
            emit({
                "t": "traj", "recv_us": recv, "names": list(tr.joint_names),
                "stamp_us": tr.header.stamp.sec * 1_000_000 + tr.header.stamp.nanosec // 1000,
                "points": len(tr.points),
                "positions": list(p.positions) if p else [],
                "velocities": list(p.velocities) if p else [],
                "tfs_us": (p.time_from_start.sec * 1_000_000 + p.time_from_start.nanosec // 1000) if p else None,
            })
            if p:
                # The simulated robot executes each point exactly, at its time.
                due = tr.header.stamp.sec * 1_000_000 + tr.header.stamp.nanosec // 1000 + \
                    p.time_from_start.sec * 1_000_000 + p.time_from_start.nanosec // 1000
                # Points are due in order: the stream's execution times increase.
                schedule.append((due, list(p.positions)))
        while schedule and schedule[0][0] <= now_us():
            current = schedule.pop(0)[1]
        for s in status_r.take(N=100):
            if isinstance(s, InvalidSample):
                continue
            emit({"t": "status", "recv_us": now_us(), "status": json.loads(s.data)})
        if t >= next_js:
            next_js += 1.0 / a.js_hz
            us = now_us()
            js_w.write(JointState(
                header=Header(stamp=stamp(us), frame_id=""),
                name=names, position=current,
                velocity=[] if a.no_velocity else [0.0] * len(names), effort=[]))
        if state["images"] and t >= next_img:
            next_img += 1.0 / a.image_hz
            us = now_us()
            img_w.write(CompressedImage(header=Header(stamp=stamp(us), frame_id="camera"),
                                        format="jpeg", data=image))
        time.sleep(0.001)


if __name__ == "__main__":
    main()
