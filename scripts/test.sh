#!/usr/bin/env bash
# The project's test command: installs what the tests need (scripts/install-deps.sh: the ROS 1 master and
# messages for the bridge's test, numpy and tensorboard for the Python tests; nothing when they are there),
# builds the workspace in release mode, and runs the suite. The multi-process tests in `tests/` start the real
# sim-proc, actor-proc and learner-proc binaries, so those are built first, in the same (release) profile the
# tests run in. Its arguments are passed on to the test run (for example a test name to filter on).
set -euo pipefail
cd "$(dirname "$0")/.."
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then sed -n '2,6p' "$0"; exit 0; fi
command -v cargo >/dev/null 2>&1 || { echo "test.sh: cargo not found; install a stable Rust toolchain (rustup, 1.89 or newer)" >&2; exit 1; }
. scripts/lib.sh
bash scripts/install-deps.sh
build_release
cargo test --release --locked --workspace "$@"
