#!/usr/bin/env bash
# Trains a policy with the three processes of the pipeline (sim-proc, actor-proc, learner-proc) in one unique
# run namespace, and shows the learner's progress: a bar redrawn in place when stderr is a terminal, its progress
# lines otherwise (learner.log has the lines either way).
#
#   scripts/train.sh [--preset quick|paper|pose] [--config FILE] [--set SECTION.KEY=VALUE ...]
#                    [--run-dir DIR] [--resume DIR] [--check-steps N] [--select] [--bin-dir DIR]
#
# --preset takes configs/<preset>.toml (default: quick); --config a file of your own (the later one wins). --resume DIR continues
# the run in DIR from its checkpoint, with DIR's resolved config.toml unless a config is given. The run
# directory (default runs/<run>) receives the resolved config, written once before any process starts and read by
# all three, training.csv, TensorBoard events, checkpoint.safetensors, policy.safetensors and one log per process;
# nothing in it is ever removed, and a directory in use or holding another run is refused before anything is
# written. At the end the deterministic policy is evaluated on setting (i) for --check-steps env steps (default
# 20000; 0 skips it) and its SR printed. --select then chooses the run's policy with scripts/select.sh (the last
# three snapshots and their mean, on validation goals) into DIR/selected/, the policy to evaluate and deploy (the
# pose preset's). --bin-dir DIR takes the binaries from DIR instead of building them.
#
# Ctrl-C, or SIGTERM (`timeout`), to the script, its whole process group or one of the three stops the run: the
# learner writes its checkpoint and policy, every process ends, and the script exits 130 (SIGINT) or 143
# (SIGTERM) with one line saying how to continue (scripts/train.sh --resume DIR). Ctrl-Z suspends everything and
# `fg` continues it. The status is 0 only for a run that reached its learner.total_steps, and 1 when a process
# failed: the script names it and shows the end of its log (its error) on the console.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh
restore_sigint "$@"

config=""
run_dir=""
resume=""
check_steps=20000
bin_dir=""
select=""
sets=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --preset)
            need_value "quick or paper" "$@"
            config="configs/$2.toml"
            [[ -f "$config" ]] || usage_error "no preset '$2' ($config does not exist)"
            shift 2 ;;
        --config)
            need_value "a FILE" "$@"
            config="$2"; shift 2 ;;
        --set)
            need_value "SECTION.KEY=VALUE" "$@"
            sets+=(--set "$2"); shift 2 ;;
        --run-dir)
            need_value "a DIR" "$@"
            run_dir="$2"; shift 2 ;;
        --resume)
            need_value "a DIR" "$@"
            resume="$2"; shift 2 ;;
        --check-steps)
            [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || usage_error "--check-steps needs a number of env steps (0: none)"
            check_steps="$2"; shift 2 ;;
        --bin-dir)
            need_value "a DIR" "$@"
            bin_dir="$2"; shift 2 ;;
        --select)
            select=1; shift ;;
        -h|--help)
            sed -n '2,23p' "$0"; exit 0 ;;
        *)
            usage_error "unknown argument '$1' (see --help)" ;;
    esac
done

if [[ -n "$resume" ]]; then
    [[ -f "$resume/checkpoint.safetensors" ]] || usage_error "no checkpoint in $resume"
    run_dir="${run_dir:-$resume}"
    config="${config:-$resume/config.toml}"
fi
# A new run without a config takes the quick preset, the default the README promises.
[[ -z "$config" && -z "$resume" ]] && config="configs/quick.toml"
[[ -f "$config" ]] || usage_error "config file '$config' does not exist"

run="train-$(date -u +%Y%m%d-%H%M%S)-$$"
run_dir="${run_dir:-runs/$run}"

if [[ -n "$bin_dir" ]]; then
    bin=$bin_dir
else
    echo "train.sh: building (release)"
    build_release || { echo "train.sh: build failed" >&2; exit 1; }
    bin=$(release_dir)
fi

# The run directory's decisions come first, before any process or file of the run exists: the learner refuses a
# directory in use, another run's directory and a resume its checkpoint refuses, naming why (an unwritable
# directory too); otherwise it writes the resolved config once, atomically, and prints its hash. All three
# processes then read that one file.
config_args=()
[[ -n "$config" ]] && config_args=(--config "$config")
prepare_args=(prepare "${config_args[@]}" "${sets[@]}" --run "$run" --run-dir "$run_dir")
[[ -n "$resume" ]] && prepare_args+=(--resume "$resume")
hash=$("$bin/learner-proc" "${prepare_args[@]}") || { echo "train.sh: nothing was started" >&2; exit 1; }
run_config=(--config "$run_dir/config.toml")
learner_args=(train "${run_config[@]}" --config-hash "$hash" --run "$run" --run-dir "$run_dir")
[[ -n "$resume" ]] && learner_args+=(--resume "$resume")

# On a terminal the learner draws its progress bar there itself, with its messages and closing line; elsewhere
# (a pipe, a file, CI) its progress lines are shown as they come. Either way it writes learner.log itself.
progress=$(progress_mode)
learner_args+=(--progress "$progress")
clear_bar() { [[ $progress == bar ]] && printf '\r\033[K' >&2; }

# Where this run's part of each log starts (the logs of a resumed run go on): a failure shows what follows.
declare -A log_start=()
for log in learner actor sim; do log_start[$log]=$(log_size "$run_dir/$log.log"); done

# A SIGINT or SIGTERM (Ctrl-C, `timeout`, to the script or its whole process group) is passed to the three,
# again every half second until they have ended (see supervise): the learner writes its checkpoint and policy
# and exits 130 or 143, and so does the script. Ctrl-Z and `fg` stop and continue everything, as in any tool.
learner="" actor="" sim=""
declare -A status=()
stop_signal=""
stop_all() { resend_signal=$1; signal_running "$1" "$sim" "$learner" "$actor"; }
on_signal() { stop_signal=$1; clear_bar; stop_all "$1"; }
trap 'on_signal INT' INT
trap 'on_signal TERM' TERM

echo "train.sh: run $run, run dir $run_dir, config $run_dir/config.toml (hash $hash, from ${config:-<defaults>})"
"$bin/learner-proc" "${learner_args[@]}" 2>> "$run_dir/learner.log" &
learner=$!
follower=""
if [[ $progress == lines ]]; then
    # The lines are read back from the log, so that no pipe lies between the learner and its log: a filter
    # that died would take the learner's messages with it. The follower outlives a Ctrl-C and ends with the
    # learner.
    (
        trap '' INT TERM
        tail -c "+$(( log_start[learner] + 1 ))" -s 0.2 -F --pid="$learner" "$run_dir/learner.log" 2> /dev/null \
            | grep --line-buffered -E "^(progress|learner-proc)" >&2
    ) &
    follower=$!
fi
"$bin/actor-proc" serve --run "$run" "${run_config[@]}" 2>> "$run_dir/actor.log" &
actor=$!
"$bin/sim-proc" train "${run_config[@]}" --run "$run" 2>> "$run_dir/sim.log" &
sim=$!
# A signal that came while they were being started.
[[ -n $stop_signal ]] && stop_all "$stop_signal"

declare -A name=([$learner]=learner-proc [$actor]=actor-proc [$sim]=sim-proc)
ended_early=""

# A failed process: its status and the end of its log in this run, so that the reason is on the console.
report_failure() {
    local pid=$1 rc=$2 log=${name[$1]%-proc} how="exited with status $2"
    (( rc > 128 )) && how="was ended by SIG$(kill -l "$rc") (status $rc)"
    echo "train.sh: ${name[$pid]} $how; the end of its log $run_dir/$log.log:" >&2
    log_end "$run_dir/$log.log" "${log_start[$log]}" | sed 's/^/    /' >&2
}

# The learner ends the run: complete (status 0) or stopped (130, 143) with its checkpoint and policy written;
# either way the sim ends on the learner's Stop, and the actor is told when both have ended. A sim that ends
# otherwise, or an actor, before the learner ends the run: the learner is told to stop.
sim_read_stop() { log_part "$run_dir/sim.log" "${log_start[sim]}" | grep -q "on the learner's stop"; }
on_exit() {
    local pid=$1 rc=$2
    [[ $pid == "$learner" && -n $follower ]] && wait "$follower" 2> /dev/null
    case $rc in
        0|130|143) ;;
        *) clear_bar; report_failure "$pid" "$rc" ;;
    esac
    if [[ $pid == "$learner" ]]; then
        [[ $rc -ne 0 ]] && stop_all "${stop_signal:-INT}"
    elif still_running "$learner" && ! { [[ $pid == "$sim" && $rc -eq 0 ]] && sim_read_stop; }; then
        [[ -z $ended_early ]] && ended_early=${name[$pid]}
        stop_all "${stop_signal:-INT}"
    fi
    still_running "$actor" && ! still_running "$learner" && ! still_running "$sim" && kill -TERM "$actor" 2> /dev/null
    return 0
}
supervise "$learner" "$actor" "$sim"
trap - INT TERM
# iceoryx2's node counter of the run, which the last process to leave removes; a process stopped while another
# was still joining may leave it. Anything else left is reported.
rm -f /dev/shm/mnv_"${run}"_*.global_mgmt
leftover=(/dev/shm/mnv_"${run}"_*)
[[ -e "${leftover[0]}" ]] && echo "train.sh: ${#leftover[@]} shared-memory file(s) of run $run left in /dev/shm: ${leftover[*]}" >&2

failed=()
for pid in "$learner" "$actor" "$sim"; do
    case ${status[$pid]} in
        0|130|143) ;;
        *) failed+=("${name[$pid]} (status ${status[$pid]})") ;;
    esac
done
if [[ ${#failed[@]} -gt 0 ]]; then
    echo "train.sh: failed: ${failed[*]}; logs in $run_dir" >&2
    exit 1
fi

# Not complete (or stopped at its end): one line with what was kept and how to go on, and 130 / 143.
learner_rc=${status[$learner]}
if [[ -n $stop_signal || $learner_rc -ne 0 ]]; then
    if [[ -n $stop_signal ]]; then
        why="SIG$stop_signal"; code=$(( 128 + $(kill -l "$stop_signal") ))
    elif [[ -n $ended_early ]]; then
        why="$ended_early ending before the run did"; code=$learner_rc
    else
        why="SIG$(kill -l "$learner_rc") to learner-proc"; code=$learner_rc
    fi
    written=$(log_part "$run_dir/learner.log" "${log_start[learner]}" \
        | sed -n 's/.*checkpoint and policy written to .* (\([0-9]* env steps\).*/\1/p' | tail -n 1)
    if [[ $learner_rc -eq 0 ]]; then
        echo "train.sh: stopped by $why after the run reached its total_steps; checkpoint and policy in $run_dir" >&2
    elif [[ -n $written ]]; then
        echo "train.sh: stopped by $why at $written, checkpoint and policy written to $run_dir; continue the run with: scripts/train.sh --resume $run_dir" >&2
    elif [[ -f "$run_dir/checkpoint.safetensors" ]]; then
        echo "train.sh: stopped by $why before the learner wrote anything; its earlier checkpoint is kept; continue the run with: scripts/train.sh --resume $run_dir" >&2
    else
        echo "train.sh: stopped by $why before the learner had started; nothing to resume; start the run again" >&2
    fi
    exit "$code"
fi
echo "train.sh: done; run directory $run_dir (training.csv, checkpoint.safetensors, policy.safetensors, logs)"

# The deterministic policy's result on setting (i), from the check's eval.json (eval.md is its table for people).
report_check() {
    python3 - "$1/eval.json" "$1/eval.md" <<'PY' || echo "train.sh: the check's results are in $1/eval.md" >&2
import json, sys
path, md = sys.argv[1], sys.argv[2]
with open(path) as f:
    report = json.load(f)
r = next(r for r in report["runs"] if r["run"]["setting"] == "seen")
run, s = r["run"], r["summary"]
print(f"train.sh: deterministic policy, setting (i), seed {run['seed']}, d_th {100 * run['d_th']:.0f} cm: "
      f"SR {100 * s['success_rate']:.0f} % of {s['goals']} goals, AE {s['ae_mean']:.2f} ({s['ae_std']:.2f}) m, "
      f"SPL {s['spl']:.2f}, SPL_RS {s['spl_rs']:.2f} ({md})")
PY
}

# The training window's success is the stochastic policy's; the deployed one is deterministic. Measure that one
# on setting (i) of the paper's protocol (seen seed, the run's d_th, 300-step limit) for --check-steps env steps.
if [[ "$check_steps" -gt 0 ]]; then
    echo "train.sh: checking the deterministic policy: setting (i), $check_steps env steps (scripts/eval.sh; --check-steps 0 skips this)"
    scripts/eval.sh "$run_dir" --settings i --steps "$check_steps" --out "$run_dir/check" > "$run_dir/check.log" 2>&1 \
        || { echo "train.sh: the check failed; see $run_dir/check.log" >&2; exit 1; }
    report_check "$run_dir/check"
fi

if [[ -n "$select" ]]; then
    echo "train.sh: choosing the policy: scripts/select.sh $run_dir (the last snapshots and their mean on validation goals)"
    scripts/select.sh "$run_dir" > "$run_dir/select.log" 2>&1 \
        || { echo "train.sh: the selection failed; see $run_dir/select.log" >&2; exit 1; }
    sed -n '/^| candidate/,/^[^|]/{/^|/p}' "$run_dir/select.log"
    sed -n 's/^sim-proc: wrote .*; \(the candidate .*\)$/train.sh: \1/p' "$run_dir/select.log"
    echo "train.sh: evaluate it with scripts/eval.sh $run_dir/selected"
fi
