#!/usr/bin/env bash
# Time to a good policy, the quick preset's figure of merit: trains the quick preset (or resumes its run), with a
# policy snapshot every --every env steps, then evaluates the snapshots in order on setting (i) at d_th 0.15 and
# 0.10 m and reports the first whose deterministic policy reaches SR >= 97 % at 0.15 m and >= 90 % at 0.10 m:
# its env steps and the training wall time at which the learner wrote it (from the learner's own progress
# lines; the build is excluded), with the CPU and the matrix-product kernel the learner used.
#
#   scripts/time_to_policy.sh [--run-dir DIR] [--seed N] [--steps N] [--every N] [--eval-steps N] [--from N]
#                             [--average K] [--preset NAME] [--curve] [--set SECTION.KEY=VALUE ...] [--bin-dir DIR]
#                   (defaults runs/ttp-<seed>, 1, 100000, 10000, 100000 as the protocol, 0, none, quick, off,
#                    a release build)
#
# --from N evaluates only the snapshots from N env steps on (each evaluation takes minutes; the first found is
# then the first among those). --average K also evaluates, at each snapshot, the element-wise mean of the last K
# snapshots' weights (as scripts/select.sh makes it; available at that snapshot's time) and reports its first
# time beside the single snapshot's. --set changes the quick preset for a new run (a candidate of the study in
# docs/RESULTS.md); a resumed run keeps the config it was started with. --preset trains another preset (a new
# run); --curve evaluates every snapshot instead of stopping at the first that meets the target: a learning
# curve, e.g. `--preset paper --steps 600000 --every 100000 --curve`. The SR of each snapshot evaluated is drawn
# to DIR/ttp-curve.svg, the targets dashed.
#
# A run directory that holds a checkpoint is resumed (to --steps), and snapshots evaluated before (their
# ttp-eval/<step>/eval.json) are read again, not redone: the benchmark survives Ctrl-C like the training does.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh
if [[ "${1:-}" == "-h" || "${1:-}" == "--help" ]]; then sed -n '2,23p' "$0"; exit 0; fi
exec python3 scripts/time_to_policy.py "$@"
