#!/usr/bin/env bash
# Stress test of the pipeline: several sim-proc processes with several envs each, actor-proc and learner-proc in
# free-running mode for a bounded time, with faults at random (seeded) moments: SIGKILL and restart of a sim and
# of the actor, SIGSTOP then SIGCONT of any process, and SIGINT of the learner then a resume from its checkpoint;
# then a report of what each process counted and a check of the invariants.
#
#   scripts/stress.sh [--minutes N] [--sims K] [--envs-per-sim E] [--seed S] [--run-dir DIR] [--bin-dir DIR]
#
# Defaults: 10 minutes, 2 sims of 4 envs (2 cores: the learner, the actor and two sims share them), seed 1, the
# config configs/stress.toml (small networks, kinematic physics). Per minute about 2 sim kills, 1 actor kill
# and 1 SIGSTOP of 1-2 s (of a sim, the actor or the learner, then SIGCONT); one learner interrupt and resume
# per 5 minutes; at least one of each kind. The faults fall between 20 % and 85 % of the time, at least 2 s
# apart. --bin-dir takes the binaries from DIR instead of building them (the test suite does).
#
# The report (stdout and DIR/report.md): transitions sent / received / lost in flight at a kill per sim,
# duplicates, torn or stale weight reads, observation-to-action latency p50 / p99, peak RSS (VmHWM) of each
# process kind against its bound. The exit status is 0 only when every invariant held; the report names those
# that broke. Run directory (default runs/<run>): logs, stats/ (each process's counters), learner_stats.json,
# processes.tsv (how each process ended and its VmHWM), kills.tsv, faults.tsv (stops and resumes),
# script_broken.txt, report.md.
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
while [[ $# -gt 0 ]]; do
    case "$1" in
        --minutes) need_value "a value (see --help)" "$@"; minutes="$2"; shift 2 ;;
        --sims) need_value "a value (see --help)" "$@"; sims="$2"; shift 2 ;;
        --envs-per-sim) need_value "a value (see --help)" "$@"; envs="$2"; shift 2 ;;
        --seed) need_value "a value (see --help)" "$@"; seed="$2"; shift 2 ;;
        --run-dir) need_value "a value (see --help)" "$@"; run_dir="$2"; shift 2 ;;
        --bin-dir) need_value "a value (see --help)" "$@"; bin_dir="$2"; shift 2 ;;
        -h|--help) usage; exit 0 ;;
        *) usage_error "unknown argument '$1' (see --help)" ;;
    esac
done
[[ "$minutes" =~ ^[0-9]+([.][0-9]+)?$ ]] && awk "BEGIN{exit !($minutes > 0)}" \
    || usage_error "--minutes $minutes is not a positive number"
# Each sim's services hold its ports, a dead predecessor's and its successor's: 8 ports per service allow 6 sims.
[[ "$sims" =~ ^[1-6]$ ]] || usage_error "--sims $sims must be 1 to 6"
[[ "$envs" =~ ^[1-9][0-9]*$ ]] || usage_error "--envs-per-sim $envs must be a positive integer"
[[ "$seed" =~ ^[0-9]+$ ]] || usage_error "--seed $seed must be a non-negative integer"

if [[ -z "$bin_dir" ]]; then
    echo "stress.sh: building (release)"
    build_release || { echo "stress.sh: build failed" >&2; exit 1; }
    bin_dir=$(release_dir)
fi
for b in sim-proc actor-proc learner-proc stress-report; do
    [[ -x "$bin_dir/$b" ]] || usage_error "$bin_dir/$b is missing: build the workspace's binaries"
done

run="stress-$(date -u +%Y%m%d-%H%M%S)-$$"
run_dir="${run_dir:-runs/$run}"
mkdir -p "$run_dir/stats" || exit 1
: > "$run_dir/processes.tsv"
: > "$run_dir/kills.tsv"
: > "$run_dir/faults.tsv"
config=configs/stress.toml
config_args=(--config "$config" --set "pipeline.num_sims=$sims" --set "pipeline.num_envs=$envs"
             --set "task.seed=$seed" --set "learner.seed=$seed")
read -r -a actor_args <<< "$("$bin_dir/learner-proc" train "${config_args[@]}" --print-actor-args)" \
    || usage_error "the config is refused (see above)"

now_ms() { local t=${EPOCHREALTIME/./}; echo $(( t / 1000 )); }
duration_ms=$(awk "BEGIN{printf \"%d\", $minutes * 60000}")

# The kill plan, from the seed alone.
RANDOM=$seed
n_sim_kills=$(awk "BEGIN{n = int($minutes * 2 + 0.5); print (n < 1 ? 1 : n)}")
n_actor_kills=$(awk "BEGIN{n = int($minutes + 0.5); print (n < 1 ? 1 : n)}")
n_stops=$n_actor_kills
n_resumes=$(awk "BEGIN{n = int($minutes / 5 + 0.5); print (n < 1 ? 1 : n)}")
stop_targets=(actor learner)
for ((i = 0; i < sims; i++)); do stop_targets+=("sim:$i"); done
lo=$(( duration_ms / 5 ))
hi=$(( duration_ms * 85 / 100 ))
plan=()
for ((i = 0; i < n_sim_kills + n_actor_kills + n_stops + n_resumes; i++)); do
    t=$(( lo + (RANDOM * 32768 + RANDOM) % (hi - lo) ))
    if (( i < n_sim_kills )); then target="sim:$(( RANDOM % sims ))"
    elif (( i < n_sim_kills + n_actor_kills )); then target=actor
    elif (( i < n_sim_kills + n_actor_kills + n_stops )); then
        target="stop:${stop_targets[$(( RANDOM % ${#stop_targets[@]} ))]}:$(( 1000 + RANDOM % 1000 ))"
    else target=resume
    fi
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
learner_n=0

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
# The learner; `start_learner --resume DIR` continues from the checkpoint in DIR. Its log filter ignores Ctrl-C
# and SIGTERM, so that the learner's last lines still reach learner.log after one.
start_learner() {
    learner_n=$(( learner_n + 1 ))
    "$bin_dir/learner-proc" train "${config_args[@]}" --run "$run" --run-dir "$run_dir" --progress-interval-s 30 "$@" \
        2> >(trap "" INT TERM; tee -a "$run_dir/learner.log" | grep --line-buffered -E "^(progress|learner-proc: (dead|simulator gone|stopped|run|resumed))" >&2) &
    learner_pid=$!
    label_of[$learner_pid]="learner-$learner_n"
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
# `stop_for PID MS`: SIGSTOP, MS milliseconds, SIGCONT (as Ctrl-Z and `fg` do to one process).
stop_for() {
    local pid=$1 ms=$2
    kill -STOP "$pid" 2>/dev/null
    echo "stress.sh: $(( ($(now_ms) - t0) / 1000 )) s: SIGSTOP ${label_of[$pid]} (pid $pid) for $ms ms, then SIGCONT"
    sleep "$(awk "BEGIN{print $ms / 1000}")"
    kill -CONT "$pid" 2>/dev/null
    printf '%s\t%s\t%s\tstop %s ms\n' "$(( $(now_ms) - t0 ))" "${label_of[$pid]}" "$pid" "$ms" >> "$run_dir/faults.tsv"
}
# SIGINT to the learner, which stops the sims and writes its checkpoint; then a new learner resumes from it and
# new sims continue where the learner says. The actor stays. Each life's stats are kept for the report.
interrupt_and_resume() {
    echo "stress.sh: $(( ($(now_ms) - t0) / 1000 )) s: SIGINT ${label_of[$learner_pid]} (pid $learner_pid), then --resume"
    printf '%s\t%s\t%s\tinterrupt and resume\n' "$(( $(now_ms) - t0 ))" "${label_of[$learner_pid]}" "$learner_pid" >> "$run_dir/faults.tsv"
    kill -INT "$learner_pid" 2>/dev/null
    finish "$learner_pid" 120 130
    for i in "${!sim_pid[@]}"; do finish "${sim_pid[$i]}" 30; done
    mv "$run_dir/learner_stats.json" "$run_dir/stats/learner-$learner_n.json" \
        || { failed="the interrupted learner wrote no learner_stats.json"; return; }
    start_learner --resume "$run_dir"
    for ((i = 0; i < sims; i++)); do start_sim "$i"; done
}
# Waits up to $2 s for $1 to exit, sampling its memory; records how it ended, status $3 (when given) as the
# clean end it was asked for.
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
    [[ -n "${3:-}" && $status -eq $3 ]] && status=0
    record_end "$pid" "exit=$status"
}

echo "stress.sh: run $run, run dir $run_dir, $minutes min, $sims sims x $envs envs, seed $seed, config $config"
echo "stress.sh: kill plan (ms after the start): ${plan[*]}"
start_learner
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
        elif [[ $target == resume ]]; then
            interrupt_and_resume
        elif [[ $target == stop:* ]]; then
            read -r who ms <<< "$(echo "${target#stop:}" | sed 's/:\([0-9]*\)$/ \1/')"
            case "$who" in
                actor) stop_for "$actor_pid" "$ms" ;;
                learner) stop_for "$learner_pid" "$ms" ;;
                sim:*) stop_for "${sim_pid[${who#sim:}]}" "$ms" ;;
            esac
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
    # Stopped before its total_steps, with its checkpoint and policy written, the learner exits 130.
    finish "$learner_pid" 120 130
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
    echo "$(wc -l < "$run_dir/kills.tsv") SIGKILLs with restart (kills.tsv); $(grep -c $'\tstop' "$run_dir/faults.tsv")"\
         "SIGSTOP / SIGCONT and $(grep -c $'\tinterrupt' "$run_dir/faults.tsv") learner SIGINT and resume (faults.tsv)."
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
