"""The RR100 stand-in that the bridge's tests drive, without its ROS: the project's kinematic model, a laser ray
cast against circles and walls, the test protocol on stdin and stdout, and the loop that publishes the robot's
state every period through a ROS transport (`robot_standin.py`: ROS 1 with rospy; `robot_standin_ros2.py`: ROS 2
with Eclipse Cyclone DDS).

Each 1/40 s of wall time it integrates the last twist command with the exact arc of
`shared::robot::kinematic_step` and publishes the joint states (front wheels and steering joints, as the double-
Ackermann mapping `shared::robot::double_ackermann` sets them) then the odometry (pose in `odom`, twist in
`base_link`). The twist command is turned back into the centre command (omega_c, phi_c) it came from.

With --scan-rays N it also publishes a LaserScan every --scan-every steps: N rays over the full circle from -pi,
from a laser mounted at --scan-offset X Y YAW in base_link (frame `laser`), ray cast exactly against the circles
(--scan-circle X Y R) and wall segments (--scan-wall X0 Y0 X1 Y1) of the odom frame, where the robot starts at the
origin facing +x. A ray that meets nothing within --scan-range-max reads +inf (REP 117).

Test protocol: lines on stdin, `goal X Y [HEADING]` (publish a goal pose X, Y metres ahead/left of the robot,
turned by HEADING rad, default 0, frame base_link), `goal_point X Y` (the same as a PointStamped, no heading),
`pause S` (publish no joint states for S seconds, as a robot whose joint driver hangs), `pause_scan S` (publish no
scans for S seconds), `nan_odometry S` (publish odometry with a NaN position for S seconds, as a diverged
filter does), `clock_shift S` (add S seconds to every stamp from now on) and `quit`; lines on stdout,
`ready`, `cmd T V W` for every command (T: wall time of arrival, s), `state T X Y YAW` after every step (T: wall
time of publication), `joints T` and `scan T` after every joint state and scan published, `goal T GX GY GYAW` with
the goal in the odom frame, `paused T` and `unpaused T`, `scan_paused T` and `scan_unpaused T`, `nan_started T` and `nan_ended T`, `clock_shifted T S`.

Robot constants (`shared::robot`) come from the command line: --l --w --r --dt.
"""

import argparse
import copy
import math
import sys
import threading
import time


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



def arguments(description):
    """The stand-in's command line, common to both ROS versions."""
    parser = argparse.ArgumentParser(description=description)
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
    parser.add_argument("--goal-every", type=float, nargs=3, default=None, metavar=("S", "X", "Y"),
                        help="a goal X, Y m from the robot every S seconds of wall time, left and right in turn "
                             "(for a benchmark that keeps the robot driving)")
    return parser


JOINT_NAMES = ["front_left_wheel", "front_right_wheel", "front_left_steering_joint", "front_right_steering_joint"]


def goal_in_odom(robot, gx, gy, heading):
    """A goal given in the robot's frame, in the odom frame (for the `goal` line)."""
    c, s = math.cos(robot.yaw), math.sin(robot.yaw)
    return robot.x + c * gx - s * gy, robot.y + s * gx + c * gy, robot.yaw + heading


def run(robot, args, transport):
    """The stand-in's loop until `quit` or the end of stdin. `transport` publishes: `stamp()` (the robot's clock,
    s), `joints(stamp, names, position, velocity)`, `odometry(stamp, robot)`, `scan(stamp, ranges, increment)`,
    `goal(gx, gy, heading, announce)` (calling `announce()` just before it publishes) and `point(gx, gy)` (both in
    base_link; they wait for a subscriber), and `shutdown()`;
    it calls `robot.command(v, yaw_rate)` and prints `cmd` lines for the commands it receives."""
    paused_until = [0.0]
    scan_paused_until = [0.0]
    nan_until = [0.0]
    # Added to every stamp from a "clock_shift S" on: the robot's clock set back or forward.
    clock_shift = [0.0]
    done = threading.Event()

    def read_stdin():
        for line in sys.stdin:
            parts = line.split()
            if parts[:1] == ["pause"]:
                paused_until[0] = time.time() + float(parts[1])
            elif parts[:1] == ["pause_scan"]:
                scan_paused_until[0] = time.time() + float(parts[1])
            elif parts[:1] == ["nan_odometry"]:
                nan_until[0] = time.time() + float(parts[1])
            elif parts[:1] == ["clock_shift"]:
                clock_shift[0] += float(parts[1])
                out("clock_shifted %.6f %.3f" % (time.time(), clock_shift[0]))
            elif parts[:1] == ["goal"]:
                heading = float(parts[3]) if len(parts) > 3 else 0.0
                gx, gy = float(parts[1]), float(parts[2])
                transport.goal(gx, gy, heading, lambda: out(
                    "goal %.6f %.9f %.9f %.9f" % ((time.time(),) + goal_in_odom(robot, gx, gy, heading))))
            elif parts[:1] == ["goal_point"]:
                transport.point(float(parts[1]), float(parts[2]))
            elif parts[:1] == ["quit"]:
                break
        done.set()

    threading.Thread(target=read_stdin, daemon=True).start()
    if args.goal_every is not None:
        every, gx, gy = args.goal_every

        def goals():
            side = 1.0
            while not done.wait(every):
                transport.goal(gx, side * gy, 0.0, lambda: None)
                side = -side

        threading.Thread(target=goals, daemon=True).start()
    out("ready")
    was_paused = False
    was_scan_paused = False
    was_nan = False
    steps = 0
    next_tick = time.monotonic()
    while not done.is_set():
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
        now = transport.stamp() + clock_shift[0]
        if not paused:
            transport.joints(now, JOINT_NAMES, [0.0, 0.0, robot.steer[0], robot.steer[1]],
                             [robot.wheel_speed[0], robot.wheel_speed[1], robot.steer_rate[0], robot.steer_rate[1]])
            out("joints %.6f" % time.time())
        nan = time.time() < nan_until[0]
        if nan != was_nan:
            out("%s %.6f" % ("nan_started" if nan else "nan_ended", time.time()))
            was_nan = nan
        if nan:
            diverged = copy.copy(robot)
            diverged.x = math.nan
            transport.odometry(now, diverged)
        else:
            transport.odometry(now, robot)
        out("state %.6f %.9f %.9f %.9f" % (time.time(), robot.x, robot.y, robot.yaw))
        if args.scan_rays > 0 and not scan_paused and steps % args.scan_every == 0:
            ranges, increment = laser_ranges((robot.x, robot.y, robot.yaw), args)
            transport.scan(now, ranges, increment)
            out("scan %.6f" % time.time())
        # A fixed-rate grid on the monotonic clock, as rospy.Rate; after a stall it restarts instead of bursting.
        next_tick += args.dt
        wait = next_tick - time.monotonic()
        if wait > 0:
            time.sleep(wait)
        else:
            next_tick = time.monotonic()
    transport.shutdown()
