#!/usr/bin/python3
"""A stand-in for the RR100 on the ROS 1 side: the project's kinematic model behind the robot's topics.

It is a real rospy node, so the bridge's test talks to real ROS 1 (rosmaster, TCPROS, rospy's serialisation).
Each 1/40 s of wall time it integrates the last /cmd_vel command with the exact arc of
`shared::robot::kinematic_step` and publishes /joint_states (front wheels and steering joints, as the double-
Ackermann mapping `shared::robot::double_ackermann` sets them) then /odometry/filtered (pose in `odom`, twist in
`base_link`). The twist command is turned back into the centre command (omega_c, phi_c) it came from.

With --scan-rays N it also publishes a sensor_msgs/LaserScan on /scan every --scan-every steps: N rays over the
full circle from -pi, from a laser mounted at --scan-offset X Y YAW in base_link (frame `laser`), ray cast exactly
against the circles (--scan-circle X Y R) and wall segments (--scan-wall X0 Y0 X1 Y1) of the odom frame, where the
robot starts at the origin facing +x. A ray that meets nothing within --scan-range-max reads +inf (REP 117).

Test protocol: lines on stdin, `goal X Y [HEADING]` (publish a goal pose X, Y metres ahead/left of the robot,
turned by HEADING rad, default 0, frame base_link), `goal_point X Y` (the same as a PointStamped, no heading),
`pause S` (publish no joint states for S seconds, as a robot whose joint driver hangs), `pause_scan S` (publish no
scans for S seconds) and `quit`; lines on stdout, `ready`,
`cmd T V W` for every command (T: wall time of arrival, s), `state T X Y YAW` after every step (T: wall time of
publication), `scan T` after every scan published, `goal T GX GY GYAW` with the goal in the odom frame, `paused T`
and `unpaused T`, `scan_paused T` and `scan_unpaused T`.

Robot constants (SPEC section 1) come from the command line: --l --w --r --dt.
"""

import argparse
import math
import sys
import threading
import time

import rospy
from geometry_msgs.msg import PointStamped, PoseStamped, Twist
from nav_msgs.msg import Odometry
from sensor_msgs.msg import JointState, LaserScan


def out(line):
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def double_ackermann(l, w, omega_c, phi_c):
    """Port of shared::robot::double_ackermann: front (steer, speed) of the left and right wheels."""
    s, c = math.sin(abs(phi_c)), math.cos(abs(phi_c))
    phi_i = math.atan2(2.0 * l * s, 2.0 * l * c - w * s)
    phi_o = math.atan2(2.0 * l * s, 2.0 * l * c + w * s)
    ratio_i = math.sqrt((l * c - 0.5 * w * s) ** 2 + (l * s) ** 2) / l
    ratio_o = math.sqrt((l * c + 0.5 * w * s) ** 2 + (l * s) ** 2) / l
    if phi_c == 0.0:
        omega_i, omega_o = omega_c, omega_c
    else:
        omega_i, omega_o = omega_c * ratio_i, omega_c * ratio_o
    if phi_c >= 0.0:
        return (phi_i, phi_o), (omega_i, omega_o)
    return (-phi_o, -phi_i), (omega_o, omega_i)


def ray_circle(ox, oy, dx, dy, cx, cy, r):
    """Distance along the unit ray (ox, oy) + t (dx, dy) to the circle, or None."""
    fx, fy = ox - cx, oy - cy
    b = fx * dx + fy * dy
    disc = b * b - (fx * fx + fy * fy - r * r)
    if disc < 0.0:
        return None
    root = math.sqrt(disc)
    for t in (-b - root, -b + root):
        if t > 0.0:
            return t
    return None


def ray_segment(ox, oy, dx, dy, x0, y0, x1, y1):
    """Distance along the unit ray to the segment (x0, y0)-(x1, y1), or None."""
    ex, ey = x1 - x0, y1 - y0
    denom = dx * ey - dy * ex
    if abs(denom) < 1e-12:
        return None
    wx, wy = x0 - ox, y0 - oy
    t = (wx * ey - wy * ex) / denom
    u = (wx * dy - wy * dx) / denom
    if t > 0.0 and 0.0 <= u <= 1.0:
        return t
    return None


def laser_ranges(robot_pose, args):
    """The ranges of the laser's rays from the robot's pose (x, y, yaw), +inf where nothing is within range."""
    x, y, yaw = robot_pose
    off_x, off_y, off_yaw = args.scan_offset
    c, s = math.cos(yaw), math.sin(yaw)
    ox, oy = x + c * off_x - s * off_y, y + s * off_x + c * off_y
    increment = 2.0 * math.pi / args.scan_rays
    ranges = []
    for i in range(args.scan_rays):
        a = yaw + off_yaw - math.pi + i * increment
        dx, dy = math.cos(a), math.sin(a)
        hits = [ray_circle(ox, oy, dx, dy, *circle) for circle in args.scan_circle]
        hits += [ray_segment(ox, oy, dx, dy, *wall) for wall in args.scan_wall]
        best = min((h for h in hits if h is not None), default=math.inf)
        ranges.append(best if best <= args.scan_range_max else math.inf)
    return ranges, increment


class Robot:
    def __init__(self, l, w, r, dt):
        self.l, self.w, self.r, self.dt = l, w, r, dt
        self.x = self.y = self.yaw = 0.0
        self.v = self.yaw_rate = 0.0
        self.omega_c = self.phi_c = 0.0
        self.steer = (0.0, 0.0)
        self.steer_rate = (0.0, 0.0)
        self.wheel_speed = (0.0, 0.0)
        self.lock = threading.Lock()

    def command(self, v, yaw_rate):
        """The centre command behind a twist: v = r*omega_c*cos(phi_c), yaw rate = r*omega_c*sin(phi_c)/l."""
        with self.lock:
            if v == 0.0:
                # No forward speed: the wheels stop (|phi_c| < pi/2 on this robot, so no turn on the spot).
                self.omega_c, self.phi_c = 0.0, 0.0
            else:
                self.phi_c = math.atan(yaw_rate * self.l / v)
                self.omega_c = v / (self.r * math.cos(self.phi_c))

    def step(self):
        """Port of shared::robot::kinematic_step over one period."""
        with self.lock:
            omega_c, phi_c = self.omega_c, self.phi_c
        dt = self.dt
        v = self.r * omega_c * math.cos(phi_c)
        yaw_rate = self.r * omega_c * math.sin(phi_c) / self.l
        half_turn = 0.5 * yaw_rate * dt
        sinc = 1.0 if abs(half_turn) < 1e-9 else math.sin(half_turn) / half_turn
        heading = self.yaw + half_turn
        self.x += v * dt * sinc * math.cos(heading)
        self.y += v * dt * sinc * math.sin(heading)
        self.yaw += yaw_rate * dt
        self.v, self.yaw_rate = v, yaw_rate
        steer, speed = double_ackermann(self.l, self.w, omega_c, phi_c)
        self.steer_rate = tuple((n - o) / dt for n, o in zip(steer, self.steer))
        self.steer, self.wheel_speed = steer, speed


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--l", type=float, required=True)
    parser.add_argument("--w", type=float, required=True)
    parser.add_argument("--r", type=float, required=True)
    parser.add_argument("--dt", type=float, required=True)
    parser.add_argument("--scan-rays", type=int, default=0, help="0: no scan")
    parser.add_argument("--scan-every", type=int, default=2, help="a scan every this many steps")
    parser.add_argument("--scan-offset", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("X", "Y", "YAW"))
    parser.add_argument("--scan-range-max", type=float, default=10.0)
    parser.add_argument("--scan-circle", type=float, nargs=3, action="append", default=[], metavar=("X", "Y", "R"))
    parser.add_argument("--scan-wall", type=float, nargs=4, action="append", default=[],
                        metavar=("X0", "Y0", "X1", "Y1"))
    args = parser.parse_args()

    robot = Robot(args.l, args.w, args.r, args.dt)
    rospy.init_node("rr100_standin", disable_signals=True)
    odom_pub = rospy.Publisher("/odometry/filtered", Odometry, queue_size=10)
    joints_pub = rospy.Publisher("/joint_states", JointState, queue_size=10)
    goal_pub = rospy.Publisher("/move_base_simple/goal", PoseStamped, queue_size=4)
    point_pub = rospy.Publisher("/clicked_point", PointStamped, queue_size=4)
    scan_pub = rospy.Publisher("/scan", LaserScan, queue_size=4) if args.scan_rays > 0 else None

    def on_cmd(msg):
        out("cmd %.6f %.9f %.9f" % (time.time(), msg.linear.x, msg.angular.z))
        robot.command(msg.linear.x, msg.angular.z)

    rospy.Subscriber("/cmd_vel", Twist, on_cmd, queue_size=100)

    def wait_for_subscriber(pub):
        deadline = time.time() + 10.0
        while pub.get_num_connections() == 0 and time.time() < deadline:
            time.sleep(0.01)

    def publish_goal(gx, gy, heading):
        wait_for_subscriber(goal_pub)
        c, s = math.cos(robot.yaw), math.sin(robot.yaw)
        out("goal %.6f %.9f %.9f %.9f" % (
            time.time(), robot.x + c * gx - s * gy, robot.y + s * gx + c * gy, robot.yaw + heading))
        m = PoseStamped()
        m.header.stamp = rospy.Time.now()
        m.header.frame_id = "base_link"
        m.pose.position.x, m.pose.position.y = gx, gy
        m.pose.orientation.z, m.pose.orientation.w = math.sin(heading / 2), math.cos(heading / 2)
        goal_pub.publish(m)

    def publish_point(gx, gy):
        wait_for_subscriber(point_pub)
        m = PointStamped()
        m.header.stamp = rospy.Time.now()
        m.header.frame_id = "base_link"
        m.point.x, m.point.y = gx, gy
        point_pub.publish(m)

    paused_until = [0.0]
    scan_paused_until = [0.0]
    # Added to every stamp from a "clock_shift S" on: the robot's clock set back or forward.
    clock_shift = [0.0]

    def read_stdin():
        for line in sys.stdin:
            parts = line.split()
            if parts[:1] == ["pause"]:
                paused_until[0] = time.time() + float(parts[1])
            elif parts[:1] == ["pause_scan"]:
                scan_paused_until[0] = time.time() + float(parts[1])
            elif parts[:1] == ["clock_shift"]:
                clock_shift[0] += float(parts[1])
                out("clock_shifted %.6f %.3f" % (time.time(), clock_shift[0]))
            elif parts[:1] == ["goal"]:
                heading = float(parts[3]) if len(parts) > 3 else 0.0
                publish_goal(float(parts[1]), float(parts[2]), heading)
            elif parts[:1] == ["goal_point"]:
                publish_point(float(parts[1]), float(parts[2]))
            elif parts[:1] == ["quit"]:
                break
        rospy.signal_shutdown("stdin closed")

    threading.Thread(target=read_stdin, daemon=True).start()
    out("ready")
    rate = rospy.Rate(1.0 / args.dt)
    was_paused = False
    was_scan_paused = False
    steps = 0
    while not rospy.is_shutdown():
        robot.step()
        steps += 1
        paused = time.time() < paused_until[0]
        if paused != was_paused:
            out("%s %.6f" % ("paused" if paused else "unpaused", time.time()))
            was_paused = paused
        scan_paused = time.time() < scan_paused_until[0]
        if scan_paused != was_scan_paused:
            out("%s %.6f" % ("scan_paused" if scan_paused else "scan_unpaused", time.time()))
            was_scan_paused = scan_paused
        now = rospy.Time.now() + rospy.Duration.from_sec(clock_shift[0])
        js = JointState()
        js.header.stamp = now
        js.name = ["front_left_wheel", "front_right_wheel", "front_left_steering_joint", "front_right_steering_joint"]
        js.position = [0.0, 0.0, robot.steer[0], robot.steer[1]]
        js.velocity = [robot.wheel_speed[0], robot.wheel_speed[1], robot.steer_rate[0], robot.steer_rate[1]]
        if not paused:
            joints_pub.publish(js)
            out("joints %.6f" % time.time())
        od = Odometry()
        od.header.stamp = now
        od.header.frame_id = "odom"
        od.child_frame_id = "base_link"
        od.pose.pose.position.x, od.pose.pose.position.y = robot.x, robot.y
        od.pose.pose.orientation.z = math.sin(0.5 * robot.yaw)
        od.pose.pose.orientation.w = math.cos(0.5 * robot.yaw)
        od.twist.twist.linear.x = robot.v
        od.twist.twist.angular.z = robot.yaw_rate
        odom_pub.publish(od)
        out("state %.6f %.9f %.9f %.9f" % (time.time(), robot.x, robot.y, robot.yaw))
        if scan_pub is not None and not scan_paused and steps % args.scan_every == 0:
            sc = LaserScan()
            sc.header.stamp = now
            sc.header.frame_id = "laser"
            sc.ranges, sc.angle_increment = laser_ranges((robot.x, robot.y, robot.yaw), args)
            sc.angle_min = -math.pi
            sc.angle_max = -math.pi + (args.scan_rays - 1) * sc.angle_increment
            sc.scan_time = args.dt * args.scan_every
            sc.range_min, sc.range_max = 0.05, args.scan_range_max
            scan_pub.publish(sc)
            out("scan %.6f" % time.time())
        try:
            rate.sleep()
        except rospy.ROSInterruptException:
            break


if __name__ == "__main__":
    main()
