#!/usr/bin/env python3
"""A stand-in for the RR100 on the ROS 2 side: the model and protocol of `standin.py` behind the robot's ROS 2
topics, spoken by Eclipse Cyclone DDS (the `cyclonedds` package), an implementation independent of the bridge's
RustDDS and the default DDS of ROS 2 Galactic and Jazzy.

Topics as a ROS 2 RR100 has them, with ROS 2's type names and QoS: /odometry/filtered (nav_msgs/msg/Odometry),
/joint_states (sensor_msgs/msg/JointState) and /scan (sensor_msgs/msg/LaserScan, with --scan-rays) published best
effort, as sensor drivers do; /cmd_vel (geometry_msgs/msg/Twist) subscribed reliable; goals published reliable
on /goal_pose (geometry_msgs/msg/PoseStamped, rviz2's "2D Goal Pose") and /clicked_point. The DDS domain is
ROS_DOMAIN_ID (default 0).

With --sim-time START it runs on a simulator's clock: every step publishes rosgraph_msgs/msg/Clock on /clock,
START + steps * dt seconds, and stamps its messages with it.

The message types below are written from the ROS 2 `.msg` definitions, as the bridge's `ros2_msgs.rs` is;
that the two agree is what the chain test shows.
"""

import math
import os
import sys
import threading
import time
from dataclasses import dataclass, field

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import standin  # noqa: E402

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.idl import IdlStruct  # noqa: E402
from cyclonedds.idl.types import array, float32, float64, int32, sequence, uint32  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402


@dataclass
class Time(IdlStruct, typename="builtin_interfaces::msg::dds_::Time_"):
    sec: int32 = 0
    nanosec: uint32 = 0


def time_of(seconds):
    sec = math.floor(seconds)
    return Time(sec=int(sec), nanosec=min(int((seconds - sec) * 1e9), 999_999_999))


@dataclass
class Header(IdlStruct, typename="std_msgs::msg::dds_::Header_"):
    stamp: Time = field(default_factory=Time)
    frame_id: str = ""


@dataclass
class Vector3(IdlStruct, typename="geometry_msgs::msg::dds_::Vector3_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Point(IdlStruct, typename="geometry_msgs::msg::dds_::Point_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0


@dataclass
class Quaternion(IdlStruct, typename="geometry_msgs::msg::dds_::Quaternion_"):
    x: float64 = 0.0
    y: float64 = 0.0
    z: float64 = 0.0
    w: float64 = 1.0


@dataclass
class Pose(IdlStruct, typename="geometry_msgs::msg::dds_::Pose_"):
    position: Point = field(default_factory=Point)
    orientation: Quaternion = field(default_factory=Quaternion)


@dataclass
class Twist(IdlStruct, typename="geometry_msgs::msg::dds_::Twist_"):
    linear: Vector3 = field(default_factory=Vector3)
    angular: Vector3 = field(default_factory=Vector3)


@dataclass
class PoseWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::PoseWithCovariance_"):
    pose: Pose = field(default_factory=Pose)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class TwistWithCovariance(IdlStruct, typename="geometry_msgs::msg::dds_::TwistWithCovariance_"):
    twist: Twist = field(default_factory=Twist)
    covariance: array[float64, 36] = field(default_factory=lambda: [0.0] * 36)


@dataclass
class Odometry(IdlStruct, typename="nav_msgs::msg::dds_::Odometry_"):
    header: Header = field(default_factory=Header)
    child_frame_id: str = ""
    pose: PoseWithCovariance = field(default_factory=PoseWithCovariance)
    twist: TwistWithCovariance = field(default_factory=TwistWithCovariance)


@dataclass
class JointState(IdlStruct, typename="sensor_msgs::msg::dds_::JointState_"):
    header: Header = field(default_factory=Header)
    name: sequence[str] = field(default_factory=list)
    position: sequence[float64] = field(default_factory=list)
    velocity: sequence[float64] = field(default_factory=list)
    effort: sequence[float64] = field(default_factory=list)


@dataclass
class LaserScan(IdlStruct, typename="sensor_msgs::msg::dds_::LaserScan_"):
    header: Header = field(default_factory=Header)
    angle_min: float32 = 0.0
    angle_max: float32 = 0.0
    angle_increment: float32 = 0.0
    time_increment: float32 = 0.0
    scan_time: float32 = 0.0
    range_min: float32 = 0.0
    range_max: float32 = 0.0
    ranges: sequence[float32] = field(default_factory=list)
    intensities: sequence[float32] = field(default_factory=list)


@dataclass
class PoseStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PoseStamped_"):
    header: Header = field(default_factory=Header)
    pose: Pose = field(default_factory=Pose)


@dataclass
class PointStamped(IdlStruct, typename="geometry_msgs::msg::dds_::PointStamped_"):
    header: Header = field(default_factory=Header)
    point: Point = field(default_factory=Point)


@dataclass
class Clock(IdlStruct, typename="rosgraph_msgs::msg::dds_::Clock_"):
    clock: Time = field(default_factory=Time)


SENSOR = Qos(Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5))
RELIABLE = Qos(Policy.Reliability.Reliable(max_blocking_time=duration(milliseconds=100)),
               Policy.Durability.Volatile, Policy.History.KeepLast(10))


class Ros2:
    def __init__(self, robot, args):
        self.args = args
        self.dp = DomainParticipant(int(os.environ.get("ROS_DOMAIN_ID", "0")))

        def writer(name, kind, qos):
            return DataWriter(self.dp, Topic(self.dp, "rt" + name, kind, qos=qos), qos=qos)

        self.odom_pub = writer("/odometry/filtered", Odometry, SENSOR)
        self.joints_pub = writer("/joint_states", JointState, SENSOR)
        self.scan_pub = writer("/scan", LaserScan, SENSOR) if args.scan_rays > 0 else None
        self.goal_pub = writer("/goal_pose", PoseStamped, RELIABLE)
        self.point_pub = writer("/clicked_point", PointStamped, RELIABLE)
        self.clock_pub = writer("/clock", Clock, SENSOR) if args.sim_time is not None else None
        self.sim_steps = 0
        cmd = DataReader(self.dp, Topic(self.dp, "rt/cmd_vel", Twist, qos=RELIABLE), qos=RELIABLE)

        def read_commands():
            # A blocking read loop in its own thread: each command is printed as it arrives.
            for msg in cmd.take_iter():
                standin.out("cmd %.6f %.9f %.9f" % (time.time(), msg.linear.x, msg.angular.z))
                robot.command(msg.linear.x, msg.angular.z)

        threading.Thread(target=read_commands, daemon=True).start()

    @staticmethod
    def wait_for_subscriber(pub):
        deadline = time.time() + 10.0
        while not pub.get_matched_subscriptions() and time.time() < deadline:
            time.sleep(0.01)

    def stamp(self):
        if self.clock_pub is None:
            return time.time()
        self.sim_steps += 1
        now = self.args.sim_time + self.sim_steps * self.args.dt
        self.clock_pub.write(Clock(clock=time_of(now)))
        return now

    def goal(self, gx, gy, heading, announce):
        self.wait_for_subscriber(self.goal_pub)
        announce()
        m = PoseStamped(header=Header(stamp=time_of(time.time()), frame_id="base_link"))
        m.pose.position.x, m.pose.position.y = gx, gy
        m.pose.orientation.z, m.pose.orientation.w = math.sin(heading / 2), math.cos(heading / 2)
        self.goal_pub.write(m)

    def point(self, gx, gy):
        self.wait_for_subscriber(self.point_pub)
        self.point_pub.write(PointStamped(header=Header(stamp=time_of(time.time()), frame_id="base_link"),
                                          point=Point(x=gx, y=gy)))

    def joints(self, stamp, names, position, velocity):
        self.joints_pub.write(JointState(header=Header(stamp=time_of(stamp)), name=names, position=position,
                                         velocity=velocity))

    def odometry(self, stamp, robot):
        od = Odometry(header=Header(stamp=time_of(stamp), frame_id="odom"), child_frame_id="base_link")
        od.pose.pose.position.x, od.pose.pose.position.y = robot.x, robot.y
        od.pose.pose.orientation.z = math.sin(0.5 * robot.yaw)
        od.pose.pose.orientation.w = math.cos(0.5 * robot.yaw)
        od.twist.twist.linear.x = robot.v
        od.twist.twist.angular.z = robot.yaw_rate
        self.odom_pub.write(od)

    def scan(self, stamp, ranges, increment):
        args = self.args
        self.scan_pub.write(LaserScan(
            header=Header(stamp=time_of(stamp), frame_id="laser"), angle_min=-math.pi,
            angle_max=-math.pi + (args.scan_rays - 1) * increment, angle_increment=increment,
            scan_time=args.dt * args.scan_every, range_min=0.05, range_max=args.scan_range_max, ranges=ranges))

    def shutdown(self):
        pass


def main():
    parser = standin.arguments(__doc__.splitlines()[0])
    parser.add_argument("--sim-time", type=float, default=None, metavar="START",
                        help="publish /clock from START s and stamp with it")
    args = parser.parse_args()
    robot = standin.Robot(args.l, args.w, args.r, args.dt)
    standin.run(robot, args, Ros2(robot, args))


if __name__ == "__main__":
    main()
