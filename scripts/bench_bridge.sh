#!/usr/bin/env bash
# The robot bridge's command latency, from an odometry message's arrival to the command published for its
# control step, p50 / p99 / max over N control steps at 40 Hz, over ROS 1 and ROS 2 in one run, with K busy
# loops taking the cores from it. The robot is the tests' stand-in (tests/tests/robot_standin.py on rosmaster,
# robot_standin_ros2.py on Eclipse Cyclone DDS in a network namespace of its own), sent a new goal every 2 s so
# that it always drives; the actor is `actor-proc serve --classical`. Needs what scripts/install-deps.sh installs,
# and root for the namespace.
#
#   scripts/bench_bridge.sh [--steps N] [--load K] [--ros 1|2|both] [--realtime-priority P]
#                                                          (defaults 10000, 2, both, 0: the default scheduler)
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then sed -n '2,9p' "$0"; exit 0; fi
build_release >/dev/null 2>&1 || { echo "$script_name: the release build failed" >&2; exit 1; }
exec python3 scripts/bench_bridge.py --bin-dir "$(release_dir)" "$@"
