#!/usr/bin/env bash
# Stress test of the pipeline: several sim-proc processes with several envs each, actor-proc and learner-proc in
# free-running mode for a bounded time, with SIGKILL and restart of a sim and of the actor at random (seeded)
# moments; then a report of what each process counted and a check of the invariants.
#
#   scripts/stress.sh [--minutes N] [--sims K] [--envs-per-sim E] [--seed S] [--run-dir DIR] [--bin-dir DIR]
#
# Defaults: 10 minutes, 2 sims of 4 envs (2 cores: the learner, the actor and two sims share them), seed 1, the
# config configs/stress.toml (small networks, kinematic physics). About 2 sim kills and 1 actor kill per minute
# (at least one of each), between 20 % and 85 % of the time, at least 2 s apart. --bin-dir takes the binaries
# from DIR instead of building them (the test suite does).
#
# The report (stdout and DIR/report.md): transitions sent / received / lost in flight at a kill per sim,
# duplicates, torn or stale weight reads, observation-to-action latency p50 / p99, peak RSS (VmHWM) of each
# process kind against its bound. The exit status is 0 only when every invariant held; the report names those
# that broke. Run directory (default runs/<run>): logs, stats/ (each process's counters), learner_stats.json,
# processes.tsv (how each process ended and its VmHWM), kills.tsv, script_broken.txt, report.md.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh

minutes=10
sims=2
envs=4
seed=1
run_dir=""
bin_dir=""
# Peak-memory bounds (MiB of VmHWM) per process kind. Measured after half a minute: learner 49, actor 10, sim 34
# (mostly iceoryx2's mapped segments); the learner's replay buffer of 100 000 transitions adds about 15 when
# full. The bounds leave room for that and the allocator, and catch a leak over a long run.
learner_mib=256
actor_mib=64
sim_mib=96

usage() { sed -n '2,17p' "$0"; }
need() { [[ $# -ge 2 ]] || { echo "stress.sh: $1 needs a value (see --help)" >&2; exit 2; }; }
while [[ $# -gt 0 ]]; do
    case "$1" in
        --minutes) need "$@"; minutes="$2"; shift 2 ;;
        --sims) need "$@"; sims="$2"; shift 2 ;;
        --envs-per-sim) need "$@"; envs="$2"; shift 2 ;;
        --seed) need "$@"; seed="$2"; shift 2 ;;
        --run-dir) need "$@"; run_dir="$2"; shift 2 ;;
        --bin-dir) need "$@"; bin_dir="$2"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) echo "stress.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
[[ "$minutes" =~ ^[0-9]+([.][0-9]+)?$ ]] && awk "BEGIN{exit !($minutes > 0)}" \
    || { echo "stress.sh: --minutes $minutes is not a positive number" >&2; exit 2; }
# Each sim's services hold its ports, a dead predecessor's and its successor's: 8 ports per service allow 6 sims.
[[ "$sims" =~ ^[1-6]$ ]] || { echo "stress.sh: --sims $sims must be 1 to 6" >&2; exit 2; }
[[ "$envs" =~ ^[1-9][0-9]*$ ]] || { echo "stress.sh: --envs-per-sim $envs must be a positive integer" >&2; exit 2; }
[[ "$seed" =~ ^[0-9]+$ ]] || { echo "stress.sh: --seed $seed must be a non-negative integer" >&2; exit 2; }

if [[ -z "$bin_dir" ]]; then
    echo "stress.sh: building (release)"
    build_release || { echo "stress.sh: build failed" >&2; exit 1; }
    bin_dir=target/release
fi
for b in sim-proc actor-proc learner-proc stress-report; do
    [[ -x "$bin_dir/$b" ]] || { echo "stress.sh: $bin_dir/$b is missing: build the workspace's binaries" >&2; exit 2; }
done

run="stress-$(date -u +%Y%m%d-%H%M%S)-$$"
run_dir="${run_dir:-runs/$run}"
mkdir -p "$run_dir/stats" || exit 1
: > "$run_dir/processes.tsv"
: > "$run_dir/kills.tsv"
config=configs/stress.toml
config_args=(--config "$config" --set "pipeline.num_sims=$sims" --set "pipeline.num_envs=$envs"
             --set "task.seed=$seed" --set "learner.seed=$seed")
read -r -a actor_args <<< "$("$bin_dir/learner-proc" train "${config_args[@]}" --print-actor-args)" \
    || { echo "stress.sh: the config is refused (see above)" >&2; exit 2; }

now_ms() { local t=${EPOCHREALTIME/./}; echo $(( t / 1000 )); }
duration_ms=$(awk "BEGIN{printf \"%d\", $minutes * 60000}")

# The kill plan, from the seed alone.
RANDOM=$seed
n_sim_kills=$(awk "BEGIN{n = int($minutes * 2 + 0.5); print (n < 1 ? 1 : n)}")
n_actor_kills=$(awk "BEGIN{n = int($minutes + 0.5); print (n < 1 ? 1 : n)}")
lo=$(( duration_ms / 5 ))
hi=$(( duration_ms * 85 / 100 ))
plan=()
for ((i = 0; i < n_sim_kills + n_actor_kills; i++)); do
    t=$(( lo + (RANDOM * 32768 + RANDOM) % (hi - lo) ))
    if (( i < n_sim_kills )); then target="sim:$(( RANDOM % sims ))"; else target=actor; fi
    plan+=("$t $target")
done
mapfile -t plan < <(printf '%s\n' "${plan[@]}" | sort -n)
last=-2000
for i in "${!plan[@]}"; do
    read -r t target <<< "${plan[$i]}"
    (( t < last + 2000 )) && t=$(( last + 2000 ))
    plan[$i]="$t $target"
    last=$t
done

declare -A label_of=() hwm=()
declare -a sim_pid=() sim_n=()
actor_pid=""
actor_n=0
learner_pid=""

sample_mem() {
    local pid v
    for pid in "$@"; do
        v=$(awk '/^VmHWM:/ {print $2}' "/proc/$pid/status" 2>/dev/null)
        [[ -n "$v" ]] && (( v > ${hwm[$pid]:-0} )) && hwm[$pid]=$v
    done
}
live_pids() { echo "$learner_pid" "$actor_pid" "${sim_pid[@]}"; }
record_end() {
    printf '%s\t%s\t%s\t%s\n' "${label_of[$1]}" "$1" "$2" "${hwm[$1]:-0}" >> "$run_dir/processes.tsv"
}
start_sim() {
    local i=$1 label
    sim_n[$i]=$(( ${sim_n[$i]:-0} + 1 ))
    label="sim-$i-${sim_n[$i]}"
    "$bin_dir/sim-proc" train "${config_args[@]}" --run "$run" --sim-id "$i" \
        --stats "$run_dir/stats/$label.json" 2>> "$run_dir/sim-$i.log" &
    sim_pid[$i]=$!
    label_of[$!]=$label
}
start_actor() {
    actor_n=$(( actor_n + 1 ))
    "$bin_dir/actor-proc" serve --run "$run" "${actor_args[@]}" \
        --stats "$run_dir/stats/actor-$actor_n.json" 2>> "$run_dir/actor.log" &
    actor_pid=$!
    label_of[$!]="actor-$actor_n"
}
kill_now() {
    local pid=$1
    sample_mem "$pid"
    kill -KILL "$pid" 2>/dev/null
    wait "$pid" 2>/dev/null
    record_end "$pid" killed
    printf '%s\t%s\t%s\n' "$(( $(now_ms) - t0 ))" "${label_of[$pid]}" "$pid" >> "$run_dir/kills.tsv"
    echo "stress.sh: $(( ($(now_ms) - t0) / 1000 )) s: SIGKILL ${label_of[$pid]} (pid $pid), restarting it"
}
# Waits up to $2 s for $1 to exit, sampling its memory; records how it ended.
finish() {
    local pid=$1 deadline=$(( $(now_ms) + $2 * 1000 )) status
    while kill -0 "$pid" 2>/dev/null && (( $(now_ms) < deadline )); do
        sample_mem "$pid"
        sleep 0.1
    done
    if kill -0 "$pid" 2>/dev/null; then
        echo "stress.sh: ${label_of[$pid]} (pid $pid) did not stop within $2 s; killing it" >&2
        kill -KILL "$pid" 2>/dev/null
        wait "$pid" 2>/dev/null
        record_end "$pid" "exit=124"
        return
    fi
    wait "$pid"
    status=$?
    record_end "$pid" "exit=$status"
}

echo "stress.sh: run $run, run dir $run_dir, $minutes min, $sims sims x $envs envs, seed $seed, config $config"
echo "stress.sh: kill plan (ms after the start): ${plan[*]}"
"$bin_dir/learner-proc" train "${config_args[@]}" --run "$run" --run-dir "$run_dir" --progress-interval-s 30 \
    2> >(tee -a "$run_dir/learner.log" | grep --line-buffered -E "^(progress|learner-proc: (dead|simulator gone|stopped|run))" >&2) &
learner_pid=$!
label_of[$learner_pid]=learner
start_actor
for ((i = 0; i < sims; i++)); do start_sim "$i"; done
t0=$(now_ms)

failed=""
next=0
last_sample=0
interrupted=""
trap 'interrupted=1' INT TERM
while (( $(now_ms) - t0 < duration_ms )) && [[ -z "$failed" && -z "$interrupted" ]]; do
    sleep 0.2
    elapsed=$(( $(now_ms) - t0 ))
    if (( elapsed - last_sample >= 1000 )); then
        # shellcheck disable=SC2046
        sample_mem $(live_pids)
        last_sample=$elapsed
    fi
    for pid in $(live_pids); do
        if ! kill -0 "$pid" 2>/dev/null; then
            wait "$pid"
            status=$?
            record_end "$pid" "exit=$status"
            failed="${label_of[$pid]} (pid $pid) exited on its own with status $status"
            [[ $pid == "$learner_pid" ]] && learner_pid=""
            [[ $pid == "$actor_pid" ]] && actor_pid=""
            for i in "${!sim_pid[@]}"; do [[ ${sim_pid[$i]} == "$pid" ]] && unset 'sim_pid[i]'; done
            break
        fi
    done
    [[ -n "$failed" ]] && break
    while (( next < ${#plan[@]} )); do
        read -r t target <<< "${plan[$next]}"
        (( t <= elapsed )) || break
        next=$(( next + 1 ))
        if [[ $target == actor ]]; then
            kill_now "$actor_pid"
            start_actor
        else
            i=${target#sim:}
            kill_now "${sim_pid[$i]}"
            start_sim "$i"
        fi
    done
done
[[ -n "$failed" ]] && echo "stress.sh: $failed; stopping the run" >&2
[[ -n "$interrupted" ]] && echo "stress.sh: interrupted; stopping the run" >&2

# The clean end: the learner stops the sims (its Stop) and takes in their last transitions; then the actor.
# shellcheck disable=SC2046
sample_mem $(live_pids)
if [[ -n "$learner_pid" ]]; then
    kill -INT "$learner_pid" 2>/dev/null
    finish "$learner_pid" 120
fi
for pid in "${sim_pid[@]}"; do
    # Without a learner to stop them (it failed), the sims are told directly.
    [[ -z "$learner_pid" ]] && kill -INT "$pid" 2>/dev/null
    finish "$pid" 30
done
if [[ -n "$actor_pid" ]]; then
    kill -TERM "$actor_pid" 2>/dev/null
    finish "$actor_pid" 30
fi

command="scripts/stress.sh --minutes $minutes --sims $sims --envs-per-sim $envs --seed $seed"
{
    echo "# Stress run $run"
    echo
    echo "\`$command\`: $sims sims x $envs envs, the actor and the learner free-running for $minutes min on"
    echo "$(nproc) cores, config \`$config\` (actor 2 x 32, critics 2 x 256, kinematic physics, max_lead_steps 400);"
    echo "$(wc -l < "$run_dir/kills.tsv") SIGKILLs with restart (kills.tsv)."
    echo
} > "$run_dir/report.head"
# What only the script sees, for the report to name with the rest.
leftover=$(find /dev/shm -maxdepth 1 -name "mnv_${run}_*" 2>/dev/null | wc -l)
{
    (( leftover > 0 )) && echo "shared memory: $leftover files of the run left in /dev/shm after every process stopped"
    [[ -n "$failed" ]] && echo "clean run: $failed"
    [[ -n "$interrupted" ]] && echo "complete run: interrupted before its time"
} > "$run_dir/script_broken.txt"
"$bin_dir/stress-report" "$run_dir" "$learner_mib" "$actor_mib" "$sim_mib" > "$run_dir/report.body"
rc=$?
cat "$run_dir/report.head" "$run_dir/report.body" > "$run_dir/report.md"
rm -f "$run_dir/report.head" "$run_dir/report.body"
cat "$run_dir/report.md"
if (( rc != 0 )); then
    echo "stress.sh: FAILED; logs and counters in $run_dir" >&2
    exit 1
fi
echo "stress.sh: passed; run directory $run_dir"
