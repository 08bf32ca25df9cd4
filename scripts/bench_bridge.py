#!/usr/bin/env python3
"""Runs the bridge latency benchmark of scripts/bench_bridge.sh (which builds the binaries and documents it)."""
import argparse
import os
import platform
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STANDINS = os.path.join(ROOT, "tests", "tests")
GOALS = ["--goal-every", "2.0", "2.0", "0.4"]
LATENCY = re.compile(r"over (\d+) steps: p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms")


def cpu_model():
    for line in open("/proc/cpuinfo"):
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor() or "unknown CPU"


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Procs:
    """The processes of one measurement, ended (SIGINT, then SIGKILL) in reverse order."""

    def __init__(self, log_dir):
        self.log_dir, self.procs = log_dir, []

    def start(self, name, argv, env=None, stdin=None):
        log = open(os.path.join(self.log_dir, name + ".log"), "w")
        p = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT, env=env, stdin=stdin)
        self.procs.append((name, p))
        return p

    def wait_for(self, name, text, timeout):
        path = os.path.join(self.log_dir, name + ".log")
        deadline = time.time() + timeout
        while time.time() < deadline:
            if text in open(path).read():
                return
            time.sleep(0.05)
        sys.exit(f"bench_bridge: {name} printed no {text!r} within {timeout} s; its log:\n{open(path).read()}")

    def log(self, name):
        return open(os.path.join(self.log_dir, name + ".log")).read()

    def stop(self):
        for _, p in reversed(self.procs):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
                try:
                    p.wait(5)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
        self.procs = []


def robot_arguments(bin_dir):
    """The stand-in's robot constants: the bridge's own defaults ([robot] of `bridge-proc --print-config`)."""
    import tomllib
    text = subprocess.run([os.path.join(bin_dir, "bridge-proc"), "--run", "x", "--print-config"],
                          capture_output=True, text=True, check=True).stdout
    robot = tomllib.loads(text)["robot"]
    return [a for k in ("l", "w", "r", "dt") for a in ("--" + k, str(robot[k]))]


def measure(ros, steps, bin_dir, work, priority):
    run = f"benchbridge{ros}-{os.getpid()}"
    log_dir = os.path.join(work, f"ros{ros}")
    os.makedirs(log_dir)
    procs = Procs(log_dir)
    config = os.path.join(log_dir, "bridge.toml")
    prefix, env = [], dict(os.environ)
    netns = None
    try:
        if ros == 1:
            port = free_port()
            home = os.path.join(log_dir, "ros_home")
            env.update(ROS_MASTER_URI=f"http://127.0.0.1:{port}", ROS_IP="127.0.0.1", ROS_HOME=home,
                       ROS_LOG_DIR=os.path.join(home, "log"))
            env.pop("ROS_HOSTNAME", None)
            procs.start("rosmaster", ["rosmaster", "--core", "-p", str(port)], env)
            deadline = time.time() + 20
            while socket.socket().connect_ex(("127.0.0.1", port)) != 0:
                if time.time() > deadline:
                    sys.exit("bench_bridge: rosmaster did not listen")
                time.sleep(0.05)
            ros_table = "[ros]\nversion = 1\n"
            standin = ["/usr/bin/python3", os.path.join(STANDINS, "robot_standin.py")]
        else:
            netns = run
            subprocess.run(["ip", "netns", "add", netns], check=True)
            subprocess.run(["ip", "-n", netns, "link", "set", "lo", "up"], check=True)
            prefix = ["ip", "netns", "exec", netns]
            env["ROS_DOMAIN_ID"] = "17"
            ros_table = "[ros]\nversion = 2\ndomain_id = 17\n"
            standin = ["python3", os.path.join(STANDINS, "robot_standin_ros2.py")]
        open(config, "w").write(ros_table + f"[task]\nmax_episode_steps = 1000\n[safety]\nrealtime_priority = {priority}\n")
        actor = [os.path.join(bin_dir, "actor-proc"), "serve", "--run", run, "--classical"]
        if priority:
            actor += ["--realtime-priority", str(priority)]
        procs.start("actor", prefix + actor, env)
        procs.wait_for("actor", "serving", 30)
        procs.start("bridge", prefix + [os.path.join(bin_dir, "bridge-proc"), "--run", run, "--config", config],
                    env)
        procs.wait_for("bridge", "connected to", 30)
        procs.start("standin", prefix + standin + robot_arguments(bin_dir) + GOALS, env, stdin=subprocess.PIPE)
        procs.wait_for("bridge", "new goal", 30)
        started = time.time()
        # The goals keep the robot driving: one control step per period.
        duration = steps * 0.025 * 1.05 + 2
        tty = sys.stderr.isatty()
        while time.time() - started < duration:
            time.sleep(1)
            elapsed = time.time() - started
            if tty or int(elapsed) % 30 == 0:
                goals = procs.log("bridge").count("new goal")
                print(f"{chr(13) if tty else ''}  ROS {ros}: {elapsed:4.0f} of {duration:.0f} s, {goals} goals",
                      end="" if tty else "\n", file=sys.stderr)
        if tty:
            print(file=sys.stderr)
        procs.stop()
        found = LATENCY.search(procs.log("bridge"))
        if not found:
            sys.exit(f"bench_bridge: the bridge reported no latency; its log:\n{procs.log('bridge')}")
        return [float(v) for v in found.groups()]
    finally:
        procs.stop()
        if netns:
            subprocess.run(["ip", "netns", "delete", netns])


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--bin-dir", required=True)
    parser.add_argument("--steps", type=int, default=10_000)
    parser.add_argument("--load", type=int, default=2, help="busy loops beside the bridge")
    parser.add_argument("--ros", choices=["1", "2", "both"], default="both")
    parser.add_argument("--realtime-priority", type=int, default=0,
                        help="SCHED_FIFO priority of the bridge and the actor (safety.realtime_priority); 0: none")
    args = parser.parse_args()
    if args.steps < 100 or args.load < 0:
        sys.exit("bench_bridge: --steps must be at least 100 and --load at least 0")
    versions = [1, 2] if args.ros == "both" else [int(args.ros)]
    work = tempfile.mkdtemp(prefix="bench_bridge.")
    load = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(args.load)]
    try:
        rows = []
        for ros in versions:
            rows.append((ros, measure(ros, args.steps, args.bin_dir, work, args.realtime_priority)))
    finally:
        for p in load:
            p.kill()
    scheduler = f"SCHED_FIFO {args.realtime_priority}" if args.realtime_priority else "the default scheduler"
    print(f"\nCPU: {cpu_model()}, {os.cpu_count()} cores, {args.load} busy loops beside the bridge; bridge and actor "
          f"on {scheduler}; robot.dt 25 ms (goal: p99 under 10 %, 2.5 ms)\n")
    print("| transport | steps | p50 ms | p99 ms | max ms |")
    print("|---|---|---|---|---|")
    for ros, (n, p50, p99, worst) in rows:
        print(f"| ROS {ros} ({'roslibrust, TCPROS' if ros == 1 else 'ros2-client, RustDDS'}) | {n:.0f} | "
              f"{p50:.3f} | {p99:.3f} | {worst:.3f} |")
    shutil.rmtree(work)


if __name__ == "__main__":
    main()
