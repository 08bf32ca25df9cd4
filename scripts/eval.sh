#!/usr/bin/env bash
# Evaluates a controller with the paper's protocol (`docs/evaluation.md`) through two real processes in one unique
# run namespace: the controller (`actor-proc serve`, a policy or the classical controller) and the evaluating
# simulator (`sim-proc eval`), talking over the run's observation / action services.
#
#   scripts/eval.sh POLICY_OR_RUN_DIR|classical [--settings i,ii,iii,iv,benchmark] [--backend rapier|kinematic]
#                   [--steps N] [--out DIR] [--config FILE] [--set SECTION.KEY=VALUE ...]
#
# A run directory gives its policy.safetensors and config.toml (the policy file's metadata gives the network;
# the config the task, robot and eval keys), and its training.csv is drawn too. A policy file alone runs with
# --config or the defaults; `classical` runs shared::classical from the controller process.
# --steps N sets eval.steps_per_setting (default 100 000 per run of the protocol).
#
# Writes into --out (default: the run directory, the policy file's directory, or runs/eval-classical-<time>):
# eval.md (table III's layout, one line per run, and how the missed goals ended), eval.json (aggregates and one
# record per goal), eval_config.toml, figures/ (trajectories per run, training curves) and the logs eval-sim.log and
# eval-controller.log. Progress (run, goals, SR so far) is shown while it runs: a bar redrawn in place when stderr
# is a terminal, the progress lines otherwise (eval-sim.log has the lines either way).
# Ctrl-C stops both processes. Exits 0 only when both did; otherwise names the one that failed.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh
restore_sigint "$@"

usage() { sed -n '2,19p' "$0"; }
[[ $# -ge 1 ]] || { usage >&2; exit 2; }
target="$1"; shift
case "$target" in -h|--help) usage; exit 0 ;; esac

out=""
config=""
sim_args=()
sets=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --settings|--backend)
            need_value "a value (see --help)" "$@"
            sim_args+=("$1" "$2"); shift 2 ;;
        --steps)
            [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || usage_error "--steps needs a number of env steps"
            sets+=(--set "eval.steps_per_setting=$2"); shift 2 ;;
        --out)
            need_value "a DIR" "$@"
            out="$2"; shift 2 ;;
        --config)
            need_value "a FILE" "$@"
            config="$2"; shift 2 ;;
        --set)
            need_value "SECTION.KEY=VALUE" "$@"
            sets+=(--set "$2"); shift 2 ;;
        -h|--help)
            usage; exit 0 ;;
        *)
            usage_error "unknown argument '$1' (see --help)" ;;
    esac
done

stamp="$(date -u +%Y%m%d-%H%M%S)"
training_csv=""
check_controller_target "$target"
if [[ "$target" == classical ]]; then
    controller_args=(--classical)
    label="classical"
    out="${out:-runs/eval-classical-$stamp}"
elif [[ -d "$target" ]]; then
    policy="$target/policy.safetensors"
    [[ -z "$config" && -f "$target/config.toml" ]] && config="$target/config.toml"
    [[ -f "$target/training.csv" ]] && training_csv="$target/training.csv"
    controller_args=(--policy "$policy" --deterministic)
    label="policy $policy"
    out="${out:-$target}"
elif [[ -f "$target" ]]; then
    controller_args=(--policy "$target" --deterministic)
    label="policy $target"
    out="${out:-$(dirname "$target")}"
fi
[[ -z "$config" || -f "$config" ]] || usage_error "config file '$config' does not exist"
mkdir -p "$out" || exit 1

echo "eval.sh: building (release)"
# The same packages as train.sh builds, so that switching between the two scripts does not rebuild.
build_release || { echo "eval.sh: build failed" >&2; exit 1; }
bin=$(release_dir)

run="eval-$stamp-$$"
config_args=()
[[ -n "$config" ]] && config_args=(--config "$config")
sim_args+=(--run "$run" --out "$out" --controller "$label")
[[ -n "$training_csv" ]] && sim_args+=(--training-csv "$training_csv")

echo "eval.sh: run $run, $label, config ${config:-<defaults>}, results in $out"
"$bin/actor-proc" serve --run "$run" "${controller_args[@]}" "${config_args[@]}" "${sets[@]}" \
    2>> "$out/eval-controller.log" &
controller=$!
# The table goes to stdout; progress and errors to both the terminal and the log. On a terminal the simulator
# draws its progress bar there itself, with its messages and closing lines, and its stderr goes to the log alone.
# The filter ignores Ctrl-C and SIGTERM, so that the simulator's last lines still reach the log after one.
progress=$(progress_mode)
sim_args+=(--progress "$progress")
if [[ $progress == bar ]]; then
    "$bin/sim-proc" eval "${sim_args[@]}" "${config_args[@]}" "${sets[@]}" 2>> "$out/eval-sim.log" &
else
    "$bin/sim-proc" eval "${sim_args[@]}" "${config_args[@]}" "${sets[@]}" \
        2> >(trap "" INT TERM; tee -a "$out/eval-sim.log" | grep --line-buffered -E "^(progress|sim-proc|error)" >&2) &
fi
sim=$!

declare -A name=([$controller]="actor-proc (controller)" [$sim]="sim-proc eval")
declare -A log=([$controller]="$out/eval-controller.log" [$sim]="$out/eval-sim.log")
declare -A status=()
trap '[[ $progress == bar ]] && printf "\r\033[K" >&2; echo "eval.sh: stopping both processes" >&2; signal_running INT "$sim" "$controller"' INT TERM

# The evaluation ends the run; the controller is then told to stop. A controller that dies first is noticed
# by the simulator, which fails naming it.
on_exit() {
    local pid=$1 rc=$2
    if [[ $rc -ne 0 ]]; then
        echo "eval.sh: ${name[$pid]} exited with status $rc; the end of its log ${log[$pid]}:" >&2
        tail -n 3 "${log[$pid]}" | sed 's/^/    /' >&2
    fi
    if [[ $pid == "$sim" ]] && still_running "$controller"; then
        kill -TERM "$controller" 2>/dev/null
    elif [[ $pid == "$controller" ]] && still_running "$sim"; then
        # Give the simulator its own error (it names the missing controller), then stop it.
        sleep 3
        kill -INT "$sim" 2>/dev/null
    fi
    return 0
}
supervise "$sim" "$controller"
wait  # the log filter

# Both processes are gone; files of this run's namespace left by a crash are of no use to anyone.
leftover=(/dev/shm/mnv_"${run}"_*)
if [[ -e "${leftover[0]}" ]]; then
    echo "eval.sh: removing ${#leftover[@]} shared-memory file(s) left by run $run" >&2
    rm -f "${leftover[@]}"
fi

failed=()
for pid in "$sim" "$controller"; do
    [[ ${status[$pid]} -ne 0 ]] && failed+=("${name[$pid]} (status ${status[$pid]}, log ${log[$pid]})")
done
if [[ ${#failed[@]} -gt 0 ]]; then
    echo "eval.sh: failed: ${failed[*]}" >&2
    exit 1
fi
echo "eval.sh: done; $out/eval.md, $out/eval.json, figures in $out/figures"
