#!/usr/bin/env bash
# Chooses a run's policy among the last snapshots its learner exported (RUN_DIR/policies/policy-<steps>.safetensors)
# and their average, as SB3's EvalCallback keeps its best model: each of the last K snapshots and their
# element-wise mean (stochastic weight averaging, written as RUN_DIR/policies/average-<steps>-....safetensors)
# is evaluated on setting (i) with the goals of eval.validation_seed (a seed none of the protocol's settings
# uses) at the run's own success test (task.d_th, and task.heading_th for poses); the one with the highest SR
# (of equal SRs the later, then the average) is copied with the run's config.toml into RUN_DIR/selected/, which
# scripts/eval.sh and scripts/robustness.sh take as a run directory.
#
#   scripts/select.sh RUN_DIR [--last K] [--steps N]
#
# --last K: the K latest snapshots (default 3; the average needs 2 or more). --steps N: env steps of each
# validation evaluation (default 50 000). Writes RUN_DIR/selection/<candidate>/ (each evaluation),
# RUN_DIR/selection.md and .json, and RUN_DIR/selected/. Exits non-zero at the first failed evaluation.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh

usage() { sed -n '2,13p' "$0"; }
[[ $# -ge 1 ]] || { usage >&2; exit 2; }
run="$1"; shift
case "$run" in -h|--help) usage; exit 0 ;; esac

last=3
steps=50000
while [[ $# -gt 0 ]]; do
    case "$1" in
        --last)
            [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage_error "--last needs a number of snapshots"
            last="$2"; shift 2 ;;
        --steps)
            [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage_error "--steps needs a number of env steps"
            steps="$2"; shift 2 ;;
        -h|--help)
            usage; exit 0 ;;
        *)
            usage_error "unknown argument '$1' (see --help)" ;;
    esac
done
[[ -f "$run/config.toml" ]] || usage_error "no config.toml in '$run': give a run directory of scripts/train.sh"
mapfile -t snapshots < <(ls "$run"/policies/policy-*.safetensors 2>/dev/null \
    | sed -E 's/.*policy-([0-9]+)\.safetensors$/\1/' | sort -n | tail -n "$last")
[[ ${#snapshots[@]} -gt 0 ]] || usage_error "no snapshots in $run/policies (the learner writes one at every checkpoint)"

echo "select.sh: building (release)"
build_release || { echo "select.sh: build failed" >&2; exit 1; }
bin=$(release_dir)
overrides="$("$bin"/sim-proc selection plan --config "$run/config.toml")" || {
    echo "select.sh: sim-proc selection plan failed (see its error above)" >&2; exit 1; }
sets=()
while read -r o; do sets+=(--set "$o"); done <<< "$overrides"
echo "select.sh: $run, snapshots ${snapshots[*]}, validation: $(tr '\n' ' ' <<< "$overrides")"

candidates=()
for s in "${snapshots[@]}"; do candidates+=("policy-$s"); done
if [[ ${#snapshots[@]} -ge 2 ]]; then
    average="$("$bin"/sim-proc selection average --run "$run" --snapshots "$(IFS=,; echo "${snapshots[*]}")")" || {
        echo "select.sh: sim-proc selection average failed (see its error above)" >&2; exit 1; }
    candidates+=("$average")
fi
rm -rf "$run/selection"  # candidates of an earlier selection must not stand beside these
for name in "${candidates[@]}"; do
    dir="$run/selection/$name"
    mkdir -p "$dir" || exit 1
    eval_labelled "$name" "$dir/eval-table.log" "$run/policies/$name.safetensors" \
        --config "$run/config.toml" --settings i --steps "$steps" --out "$dir" "${sets[@]}"
    rc=$?
    if [[ $rc -ne 0 ]]; then
        echo "select.sh: the evaluation of $name failed (eval.sh status $rc; logs in $dir)" >&2
        exit 1
    fi
done

"$bin"/sim-proc selection table --run "$run" --config "$run/config.toml" || {
    echo "select.sh: sim-proc selection table failed (see its error above)" >&2; exit 1; }
echo "select.sh: done; $run/selection.md, $run/selected/"
