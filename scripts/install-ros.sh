#!/usr/bin/env bash
# Installs the Debian packages that the robot bridge and its test use: ROS 1's master (rosmaster), rospy,
# rostopic and the standard message packages (definitions and Python interfaces), and the two build
# dependencies of its ROS client (openssl-sys wants libssl-dev and pkg-config). Idempotent and quiet: it does
# nothing when everything is present. Needs root (or sudo) and Debian 12's archive.
set -euo pipefail

packages=(
    libssl-dev pkg-config
    ros-core
    python3-rospy
    python3-rostopic
    ros-std-msgs python3-std-msgs
    ros-geometry-msgs python3-geometry-msgs
    ros-nav-msgs python3-nav-msgs
    ros-sensor-msgs python3-sensor-msgs
)

missing=()
for p in "${packages[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done
if [ ${#missing[@]} -eq 0 ]; then
    exit 0
fi

sudo_cmd=()
if [ "$(id -u)" -ne 0 ]; then
    sudo_cmd=(sudo)
fi
export DEBIAN_FRONTEND=noninteractive
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
echo "install-ros: installed ${missing[*]}"
