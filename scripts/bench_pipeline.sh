#!/usr/bin/env bash
# Updates per second of lockstep training through the three processes against the serial in-process loop
# (learner-proc train --in-process), same config, same networks, kinematic backend. The two alternate --repeat
# times (the machine is shared and its speed drifts between runs); prints every pair, the medians and their ratio.
#
#   scripts/bench_pipeline.sh [--repeat N] [--steps N] [--critic-width W] [--actor-width W] [--batch B]
#                             [--set KEY=VALUE ...]   (config overrides for both loops, e.g. pipeline.realtime_priority=10)
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh
repeat=5 steps=3000 critic=256 actor=64 batch=256 extra=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --repeat) repeat="$2"; shift 2 ;;
        --steps) steps="$2"; shift 2 ;;
        --critic-width) critic="$2"; shift 2 ;;
        --actor-width) actor="$2"; shift 2 ;;
        --batch) batch="$2"; shift 2 ;;
        --set) extra+=(--set "$2"); shift 2 ;;
        -h|--help) sed -n '2,7p' "$0"; exit 0 ;;
        *) usage_error "unknown argument '$1'" ;;
    esac
done
build_release >/dev/null 2>&1 || { echo "build failed" >&2; exit 1; }
bin=$(release_dir)
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
sets=(--set physics.backend=kinematic --set learner.total_steps="$steps" --set learner.learning_starts=100
      --set learner.batch_size="$batch" --set learner.crossq.critic_width="$critic"
      --set learner.crossq.actor_width="$actor" --set learner.buffer_size="$steps"
      --set pipeline.checkpoint_interval=100000000 "${extra[@]}")
echo "config: kinematic, $steps env steps, learning_starts 100, batch $batch, critics 2 x $critic, actor 2 x $actor${extra:+, ${extra[*]}};" \
     "$repeat alternating pairs; load $(cut -d' ' -f1-3 /proc/loadavg)"

# "updates_per_s=R (from ...), U ms per update ..." -> "R U"
rate_and_update_ms() {
    grep -o 'updates_per_s=[0-9.]*.*ms per update' | sed 's/updates_per_s=//; s/ (from.*, / /; s/ ms per update//'
}

# Each run in a directory of its own: a learner refuses a directory that holds another run.
in_process() {
    "$bin/learner-proc" train "${sets[@]}" --in-process --run-dir "$work/serial-$1" --progress-interval-s 1000 | rate_and_update_ms
}

three_processes() {
    local run="bench-$$-$1"
    local actor_args learner actor sim lrc src
    read -r -a actor_args <<< "$("$bin/learner-proc" train "${sets[@]}" --print-actor-args)"
    "$bin/learner-proc" train "${sets[@]}" --run "$run" --run-dir "$work/pipe-$1" --progress-interval-s 1000 \
        2> "$work/learner.log" &
    learner=$!
    "$bin/actor-proc" serve --run "$run" "${actor_args[@]}" 2> "$work/actor.log" &
    actor=$!
    "$bin/sim-proc" train "${sets[@]}" --run "$run" 2> "$work/sim.log" &
    sim=$!
    wait "$learner"; lrc=$?
    wait "$sim"; src=$?
    kill -TERM "$actor"; wait "$actor"
    if [[ $lrc -ne 0 || $src -ne 0 ]]; then
        echo "pipeline failed (learner $lrc, sim $src):" >&2; tail -n 5 "$work"/*.log >&2; return 1
    fi
    # The learner's closing line also gives its time per update: the rest is what the processes cost.
    rate_and_update_ms < "$work/learner.log"
}

serial_all=() piped_all=() change_all=()
for ((i = 1; i <= repeat; i++)); do
    read -r serial serial_update <<< "$(in_process "$i")" || exit 1
    read -r piped piped_update <<< "$(three_processes "$i")" || exit 1
    [[ -n "$serial" && -n "$piped" ]] || { echo "a run printed no updates_per_s" >&2; exit 1; }
    serial_all+=("$serial") piped_all+=("$piped")
    change_all+=("$(awk -v a="$piped" -v b="$serial" 'BEGIN { print 100 * (a / b - 1) }')")
    awk -v i="$i" -v a="$piped" -v b="$serial" -v ua="$piped_update" -v ub="$serial_update" 'BEGIN {
        printf "pair %d: in-process %.1f, three processes %.1f updates/s (%+.1f %%); ms per step: %.3f (%.3f updating) in-process, %.3f (%.3f updating) through the processes\n",
               i, b, a, 100 * (a / b - 1), 1000 / b, ub, 1000 / a, ua }'
done
median() { printf '%s\n' "$@" | sort -g | awk '{ v[NR] = $1 } END { print (NR % 2) ? v[(NR + 1) / 2] : (v[NR / 2] + v[NR / 2 + 1]) / 2 }'; }
serial=$(median "${serial_all[@]}")
piped=$(median "${piped_all[@]}")
echo "in-process loop:            updates_per_s=$serial (median)"
echo "lockstep, three processes:  updates_per_s=$piped (median)"
awk -v a="$piped" -v b="$serial" 'BEGIN { printf "pipeline / in-process, ratio of the medians: %.3f (%+.1f %%)\n", a / b, 100 * (a / b - 1) }'
# The machine's speed drifts from run to run and the two runs of a pair are the closest in time: the change within
# a pair is the less drift-prone figure.
printf 'pipeline against in-process, median of the %d pairs: %+.1f %%\n' "$repeat" "$(median "${change_all[@]}")"
