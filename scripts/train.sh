#!/usr/bin/env bash
# Trains a policy with the three processes of the pipeline (sim-proc, actor-proc, learner-proc) in one unique
# run namespace, and shows the learner's progress: a bar redrawn in place when stderr is a terminal, its progress
# lines otherwise (learner.log has the lines either way).
#
#   scripts/train.sh [--preset quick|paper] [--config FILE] [--set SECTION.KEY=VALUE ...]
#                    [--run-dir DIR] [--resume DIR] [--check-steps N]
#
# --preset takes configs/<preset>.toml (default: quick); --config a file of your own (the later one wins). --resume DIR continues
# the run in DIR from its checkpoint, with DIR's resolved config.toml unless a config is given. The run
# directory (default runs/<run>) receives the resolved config, training.csv, TensorBoard events, checkpoint.safetensors,
# policy.safetensors and one log per process; nothing in it is ever removed. At the end the deterministic policy
# is evaluated on setting (i) for --check-steps env steps (default 20000; 0 skips it) and its SR printed.
#
# Ctrl-C (or SIGTERM) stops all three cleanly: the learner writes its checkpoint and policy first. The script
# exits 0 only when every process did, and names those that did not.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh

config=""
run_dir=""
resume=""
check_steps=20000
sets=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --preset)
            [[ $# -ge 2 ]] || { echo "train.sh: --preset needs quick or paper" >&2; exit 2; }
            config="configs/$2.toml"
            [[ -f "$config" ]] || { echo "train.sh: no preset '$2' ($config does not exist)" >&2; exit 2; }
            shift 2 ;;
        --config)
            [[ $# -ge 2 ]] || { echo "train.sh: --config needs a FILE" >&2; exit 2; }
            config="$2"; shift 2 ;;
        --set)
            [[ $# -ge 2 ]] || { echo "train.sh: --set needs SECTION.KEY=VALUE" >&2; exit 2; }
            sets+=(--set "$2"); shift 2 ;;
        --run-dir)
            [[ $# -ge 2 ]] || { echo "train.sh: --run-dir needs a DIR" >&2; exit 2; }
            run_dir="$2"; shift 2 ;;
        --resume)
            [[ $# -ge 2 ]] || { echo "train.sh: --resume needs a DIR" >&2; exit 2; }
            resume="$2"; shift 2 ;;
        --check-steps)
            [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || { echo "train.sh: --check-steps needs a number of env steps (0: none)" >&2; exit 2; }
            check_steps="$2"; shift 2 ;;
        -h|--help)
            sed -n '2,16p' "$0"; exit 0 ;;
        *)
            echo "train.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done

if [[ -n "$resume" ]]; then
    [[ -f "$resume/checkpoint.safetensors" ]] || { echo "train.sh: no checkpoint in $resume" >&2; exit 2; }
    run_dir="${run_dir:-$resume}"
    config="${config:-$resume/config.toml}"
fi
# A new run without a config takes the quick preset, the default the README promises.
[[ -z "$config" && -z "$resume" ]] && config="configs/quick.toml"
[[ -f "$config" ]] || { echo "train.sh: config file '$config' does not exist" >&2; exit 2; }

run="train-$(date -u +%Y%m%d-%H%M%S)-$$"
run_dir="${run_dir:-runs/$run}"
mkdir -p "$run_dir" || exit 1

echo "train.sh: building (release)"
build_release || { echo "train.sh: build failed" >&2; exit 1; }
bin=target/release

config_args=()
[[ -n "$config" ]] && config_args=(--config "$config")
learner_args=(train "${config_args[@]}" "${sets[@]}" --run "$run" --run-dir "$run_dir")
[[ -n "$resume" ]] && learner_args+=(--resume "$resume")
read -r -a actor_args <<< "$("$bin/learner-proc" train "${config_args[@]}" "${sets[@]}" --print-actor-args)" \
    || { echo "train.sh: the config is refused (see above)" >&2; exit 2; }

# On a terminal the learner draws its progress bar there itself, with its messages and closing line, and its
# stderr goes to learner.log alone; elsewhere (a pipe, a file, CI) its progress lines are shown as they come.
progress=lines
if [[ -t 2 ]] && { : > /dev/tty; } 2> /dev/null; then progress=bar; fi
learner_args+=(--progress "$progress")
clear_bar() { [[ $progress == bar ]] && printf '\r\033[K' >&2; }

echo "train.sh: run $run, run dir $run_dir, config ${config:-<defaults>}"
if [[ $progress == bar ]]; then
    "$bin/learner-proc" "${learner_args[@]}" 2>> "$run_dir/learner.log" &
else
    "$bin/learner-proc" "${learner_args[@]}" 2> >(tee -a "$run_dir/learner.log" | grep --line-buffered -E "^(progress|learner-proc)" >&2) &
fi
learner=$!
"$bin/actor-proc" serve --run "$run" "${actor_args[@]}" 2>> "$run_dir/actor.log" &
actor=$!
"$bin/sim-proc" train "${config_args[@]}" "${sets[@]}" --run "$run" 2>> "$run_dir/sim.log" &
sim=$!

declare -A name=([$learner]=learner-proc [$actor]=actor-proc [$sim]=sim-proc)
declare -A status=()

stop_all() {
    for pid in "$sim" "$learner" "$actor"; do
        [[ -z "${status[$pid]+x}" ]] && kill -INT "$pid" 2>/dev/null
    done
}
trap 'clear_bar; echo "train.sh: stopping all three" >&2; stop_all' INT TERM

# Until all three have ended: the learner ends the run (it tells the sim to stop); the actor is then told.
while [[ ${#status[@]} -lt 3 ]]; do
    running=()
    for pid in "$learner" "$actor" "$sim"; do [[ -z "${status[$pid]+x}" ]] && running+=("$pid"); done
    wait -n -p done_pid "${running[@]}"
    rc=$?
    [[ -z "${done_pid:-}" ]] && continue
    status[$done_pid]=$rc
    if [[ $rc -ne 0 ]]; then
        clear_bar
        echo "train.sh: ${name[$done_pid]} exited with status $rc (its log: $run_dir/${name[$done_pid]%-proc}.log)" >&2
        stop_all
    elif [[ $done_pid == "$learner" || $done_pid == "$sim" ]]; then
        [[ -z "${status[$actor]+x}" && -n "${status[$learner]+x}" && -n "${status[$sim]+x}" ]] && kill -TERM "$actor" 2>/dev/null
        # A learner that finished leaves the sim its stop; a sim that ended alone stops the run.
        [[ $done_pid == "$sim" && -z "${status[$learner]+x}" ]] && kill -INT "$learner" 2>/dev/null
    fi
    unset done_pid
done

failed=()
for pid in "$learner" "$actor" "$sim"; do
    [[ ${status[$pid]} -ne 0 ]] && failed+=("${name[$pid]} (status ${status[$pid]})")
done
if [[ ${#failed[@]} -gt 0 ]]; then
    echo "train.sh: failed: ${failed[*]}; logs in $run_dir" >&2
    exit 1
fi
echo "train.sh: done; run directory $run_dir (training.csv, checkpoint.safetensors, policy.safetensors, logs)"

# The training window's success is the stochastic policy's; the deployed one is deterministic. Measure that one
# on setting (i) of the paper's protocol (seen seed, the run's d_th, 300-step limit) for --check-steps env steps.
if [[ "$check_steps" -gt 0 ]]; then
    echo "train.sh: checking the deterministic policy: setting (i), $check_steps env steps (scripts/eval.sh; --check-steps 0 skips this)"
    scripts/eval.sh "$run_dir" --settings i --steps "$check_steps" --out "$run_dir/check" > "$run_dir/check.log" 2>&1 \
        || { echo "train.sh: the check failed; see $run_dir/check.log" >&2; exit 1; }
    awk -F'|' -v md="$run_dir/check/eval.md" '/^\| \(i\) seen/ {
        for (i = 2; i < NF; i++) gsub(/^ +| +$/, "", $i)
        printf "train.sh: deterministic policy, setting (i), seed %s, d_th %s cm: SR %s %% of %s goals, AE %s m, SPL %s, SPL_RS %s (%s)\n", $3, $5, $10, $9, $11, $12, $13, md
        exit
    }' "$run_dir/check/eval.md"
fi
