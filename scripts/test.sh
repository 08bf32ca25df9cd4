#!/usr/bin/env bash
# The project's test command. The multi-process tests in `tests/` start the real sim-proc, actor-proc and
# learner-proc binaries, so those are built first, in the same (release) profile the tests run in.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh
# The Python policy reader's test needs numpy; the TensorBoard read-back tests need tensorboard's own reader.
python3 -c "import numpy" 2>/dev/null || python3 -m pip install --quiet numpy
python3 -c "import tensorboard" 2>/dev/null || python3 -m pip install --quiet tensorboard
build_release
cargo test --release --locked --workspace "$@"
