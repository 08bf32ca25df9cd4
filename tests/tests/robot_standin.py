#!/usr/bin/python3
"""A stand-in for the RR100 on the ROS 1 side: the model and protocol of `standin.py` behind the robot's topics.

It is a real rospy node, so the bridge's test talks to real ROS 1 (rosmaster, TCPROS, rospy's serialisation):
/joint_states, /odometry/filtered and /scan (with --scan-rays) out, /cmd_vel (geometry_msgs/Twist) in, goals on
/move_base_simple/goal and /clicked_point.
"""

import math
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import standin  # noqa: E402

import rospy  # noqa: E402
from geometry_msgs.msg import PointStamped, PoseStamped, Twist  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from sensor_msgs.msg import JointState, LaserScan  # noqa: E402


class Ros1:
    def __init__(self, robot, args):
        self.args = args
        rospy.init_node("rr100_standin", disable_signals=True)
        self.odom_pub = rospy.Publisher("/odometry/filtered", Odometry, queue_size=10)
        self.joints_pub = rospy.Publisher("/joint_states", JointState, queue_size=10)
        self.goal_pub = rospy.Publisher("/move_base_simple/goal", PoseStamped, queue_size=4)
        self.point_pub = rospy.Publisher("/clicked_point", PointStamped, queue_size=4)
        self.scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=4) if args.scan_rays > 0 else None

        def on_cmd(msg):
            standin.out("cmd %.6f %.9f %.9f" % (time.time(), msg.linear.x, msg.angular.z))
            robot.command(msg.linear.x, msg.angular.z)

        rospy.Subscriber("/cmd_vel", Twist, on_cmd, queue_size=100)

    @staticmethod
    def wait_for_subscriber(pub):
        deadline = time.time() + 10.0
        while pub.get_num_connections() == 0 and time.time() < deadline:
            time.sleep(0.01)

    def stamp(self):
        return rospy.Time.now().to_sec()

    def goal(self, gx, gy, heading, announce):
        self.wait_for_subscriber(self.goal_pub)
        announce()
        m = PoseStamped()
        m.header.stamp = rospy.Time.now()
        m.header.frame_id = "base_link"
        m.pose.position.x, m.pose.position.y = gx, gy
        m.pose.orientation.z, m.pose.orientation.w = math.sin(heading / 2), math.cos(heading / 2)
        self.goal_pub.publish(m)

    def point(self, gx, gy):
        self.wait_for_subscriber(self.point_pub)
        m = PointStamped()
        m.header.stamp = rospy.Time.now()
        m.header.frame_id = "base_link"
        m.point.x, m.point.y = gx, gy
        self.point_pub.publish(m)

    def joints(self, stamp, names, position, velocity):
        js = JointState()
        js.header.stamp = rospy.Time.from_sec(stamp)
        js.name, js.position, js.velocity = names, position, velocity
        self.joints_pub.publish(js)

    def odometry(self, stamp, robot):
        od = Odometry()
        od.header.stamp = rospy.Time.from_sec(stamp)
        od.header.frame_id = "odom"
        od.child_frame_id = "base_link"
        od.pose.pose.position.x, od.pose.pose.position.y = robot.x, robot.y
        od.pose.pose.orientation.z = math.sin(0.5 * robot.yaw)
        od.pose.pose.orientation.w = math.cos(0.5 * robot.yaw)
        od.twist.twist.linear.x = robot.v
        od.twist.twist.angular.z = robot.yaw_rate
        self.odom_pub.publish(od)

    def scan(self, stamp, ranges, increment):
        args = self.args
        sc = LaserScan()
        sc.header.stamp = rospy.Time.from_sec(stamp)
        sc.header.frame_id = "laser"
        sc.ranges, sc.angle_increment = ranges, increment
        sc.angle_min = -math.pi
        sc.angle_max = -math.pi + (args.scan_rays - 1) * increment
        sc.scan_time = args.dt * args.scan_every
        sc.range_min, sc.range_max = 0.05, args.scan_range_max
        self.scan_pub.publish(sc)

    def shutdown(self):
        rospy.signal_shutdown("stdin closed")


def main():
    args = standin.arguments(__doc__.splitlines()[0]).parse_args()
    robot = standin.Robot(args.l, args.w, args.r, args.dt)
    standin.run(robot, args, Ros1(robot, args))


if __name__ == "__main__":
    main()
