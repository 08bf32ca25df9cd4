#!/usr/bin/env bash
# Installs what the test suite needs beyond a Rust toolchain, and does nothing when it is all there:
# - Debian packages: ROS 1's master (rosmaster), rospy, rostopic and the standard message packages, which the
#   robot bridge's test talks to, and the two build dependencies of its ROS client (openssl-sys wants
#   libssl-dev and pkg-config); the openssl command, which makes the certificates of the test across hosts over
#   TLS; iproute2 and util-linux, whose ip, nsenter and unshare make its hosts. Needs root (or sudo) and
#   Debian 12's archive.
# - Python packages: numpy (the Python policy reader and its test) and tensorboard (whose own reader checks
#   the learner's event files).
# scripts/test.sh runs it first; run it alone to set up a machine.
set -euo pipefail

debian_packages=(
    libssl-dev pkg-config
    openssl iproute2 util-linux
    ros-core
    python3-rospy
    python3-rostopic
    ros-std-msgs python3-std-msgs
    ros-geometry-msgs python3-geometry-msgs
    ros-nav-msgs python3-nav-msgs
    ros-sensor-msgs python3-sensor-msgs
)
python_packages=(numpy tensorboard cyclonedds)

missing=()
for p in "${debian_packages[@]}"; do
    if ! dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed"; then
        missing+=("$p")
    fi
done
if [ ${#missing[@]} -gt 0 ]; then
    sudo_cmd=()
    if [ "$(id -u)" -ne 0 ]; then
        command -v sudo >/dev/null || { echo "install-deps: Debian packages ${missing[*]} are missing; run this as root or install sudo" >&2; exit 1; }
        sudo_cmd=(sudo)
    fi
    export DEBIAN_FRONTEND=noninteractive
    "${sudo_cmd[@]}" apt-get update -qq
    "${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
    echo "install-deps: installed ${missing[*]}"
fi

command -v python3 >/dev/null || { echo "install-deps: python3 not found; the Python tests need Python 3 with pip" >&2; exit 1; }
missing=()
for p in "${python_packages[@]}"; do
    python3 -c "import $p" 2>/dev/null || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    python3 -m pip install --quiet "${missing[@]}" \
        || { echo "install-deps: 'python3 -m pip install ${missing[*]}' failed; install them for this python3 by hand" >&2; exit 1; }
    echo "install-deps: installed Python packages ${missing[*]}"
fi
