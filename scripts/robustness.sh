#!/usr/bin/env bash
# The robustness table: one controller under the paper's setting (i) (seen seed, the first success radius,
# reset before every goal) on its nominal plant, on the other backend, and on perturbed rapier physics
# (effective wheel-ground friction 0.4 / 0.7 / 1.0 / 1.5, chassis mass -30 % / +30 %, physical wheel radius
# -5 % / +5 %; the controller and the action pipeline keep the nominal robot), and under actuation faults on
# the nominal plant (steering-servo lag 0.05 / 0.1 / 0.3 s, command delay 1 / 3 steps, steering offset
# -0.02 / +0.02 rad, wheel-speed gain -10 % / +10 %), and, when the layout has a range scan, scan noise of
# 0.02 / 0.05 m on the nominal plant. A pose run's rows are at its first heading rung (0.2 rad). Among obstacles
# the table gives each condition's collision rate.
#
#   scripts/robustness.sh POLICY_OR_RUN_DIR|classical [--steps N] [--out DIR] [--config FILE]
#                         [--set SECTION.KEY=VALUE ...]
#
# A run directory gives its policy and config.toml; its physics.backend (the training backend) is the nominal
# row, the other backend the second. Each condition is one scripts/eval.sh run (--settings i, its own --set
# overrides, results in DIR/robustness/<condition>/), so the protocol and the process supervision are
# eval.sh's; `sim-proc robustness plan` lists the conditions and `sim-proc robustness table` assembles
# DIR/robustness.md and DIR/robustness.json from their eval.json files.
# --steps N sets the env steps per condition (default eval.steps_per_setting, 100 000).
# --out DIR defaults to the run directory, the policy file's directory, or runs/robustness-classical-<time>.
# --set overrides a key of the config for every condition, e.g. --set 'eval.d_th_values=[0.1]' for the table at
# 0.10 m (each condition's own overrides come after it).
# Exits non-zero at the first failed condition; eval.sh's lines above name the process that failed.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh

usage() { sed -n '2,21p' "$0"; }
[[ $# -ge 1 ]] || { usage >&2; exit 2; }
target="$1"; shift
case "$target" in -h|--help) usage; exit 0 ;; esac

out=""
config=""
steps=()
user_sets=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --steps)
            [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || usage_error "--steps needs a number of env steps"
            steps=(--steps "$2"); shift 2 ;;
        --out)
            need_value "a DIR" "$@"
            out="$2"; shift 2 ;;
        --config)
            need_value "a FILE" "$@"
            config="$2"; shift 2 ;;
        --set)
            need_value "a SECTION.KEY=VALUE" "$@"
            user_sets+=(--set "$2"); shift 2 ;;
        -h|--help)
            usage; exit 0 ;;
        *)
            usage_error "unknown argument '$1' (see --help)" ;;
    esac
done

# The same choice of config and output directory as eval.sh makes, so that the plan is made from the
# config the evaluations will load.
check_controller_target "$target"
if [[ "$target" == classical ]]; then
    out="${out:-runs/robustness-classical-$(date -u +%Y%m%d-%H%M%S)}"
elif [[ -d "$target" ]]; then
    [[ -z "$config" && -f "$target/config.toml" ]] && config="$target/config.toml"
    out="${out:-$target}"
else
    out="${out:-$(dirname "$target")}"
fi
[[ -z "$config" || -f "$config" ]] || usage_error "config file '$config' does not exist"
config_args=()
[[ -n "$config" ]] && config_args=(--config "$config")
config_args+=("${user_sets[@]}")
mkdir -p "$out" || exit 1

echo "robustness.sh: building (release)"
# The packages eval.sh and train.sh build, so that eval.sh's own build of each condition finds nothing to do.
build_release || { echo "robustness.sh: build failed" >&2; exit 1; }
bin=$(release_dir)
plan="$("$bin"/sim-proc robustness plan "${config_args[@]}")" || {
    echo "robustness.sh: sim-proc robustness plan failed (see its error above)" >&2; exit 1; }
total=$(wc -l <<< "$plan")
echo "robustness.sh: $target, config ${config:-<defaults>}, nominal backend (the config's physics.backend, a run's training backend) $(head -n 1 <<< "$plan" | cut -f 2), $total conditions, results in $out"

index=0
while IFS=$'\t' read -r name backend overrides; do
    index=$((index + 1))
    sets=()
    for o in $overrides; do sets+=(--set "$o"); done
    dir="$out/robustness/$name"
    rm -rf "$dir"  # a stale eval.json of an earlier run must not stand in for this one
    mkdir -p "$dir" || exit 1
    echo "robustness: condition $index/$total $name on $backend (${overrides})"
    # eval.sh's progress lines (SR so far) are shown under the condition's name; its table goes to its log.
    eval_labelled "$name" "$dir/eval-table.log" "$target" --settings i "${steps[@]}" --out "$dir" \
        "${config_args[@]}" "${sets[@]}"
    rc=$?
    if [[ $rc -ne 0 ]]; then
        echo "robustness.sh: condition $name failed (eval.sh status $rc; the lines above name the failed process; logs in $dir)" >&2
        exit 1
    fi
    last="$(grep '^progress' "$dir/eval-sim.log" | tail -n 1)"
    echo "robustness: condition $index/$total $name done: ${last#progress: }"
done <<< "$plan"

"$bin"/sim-proc robustness table --dir "$out" "${config_args[@]}" || {
    echo "robustness.sh: sim-proc robustness table failed (see its error above)" >&2; exit 1; }
echo "robustness.sh: done; $out/robustness.md, $out/robustness.json"
