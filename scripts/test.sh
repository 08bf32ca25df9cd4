#!/usr/bin/env bash
# The project's test command. The multi-process tests in `tests/` start the real sim-proc, actor-proc and
# learner-proc binaries, so those are built first, in the same (release) profile the tests run in.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked --workspace --bins
cargo test --release --locked --workspace "$@"
