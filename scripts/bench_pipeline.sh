#!/usr/bin/env bash
# Updates per second of lockstep training through the three processes against the serial in-process loop
# (learner-proc train --in-process), same config, same networks, kinematic backend; prints both and the ratio.
#
#   scripts/bench_pipeline.sh [--steps N] [--critic-width W] [--actor-width W] [--batch B]
set -uo pipefail
cd "$(dirname "$0")/.."
steps=3000 critic=256 actor=64 batch=256
while [[ $# -gt 0 ]]; do
    case "$1" in
        --steps) steps="$2"; shift 2 ;;
        --critic-width) critic="$2"; shift 2 ;;
        --actor-width) actor="$2"; shift 2 ;;
        --batch) batch="$2"; shift 2 ;;
        *) echo "bench_pipeline.sh: unknown argument '$1'" >&2; exit 2 ;;
    esac
done
cargo build --release -p sim-proc -p actor-proc -p learner-proc >/dev/null 2>&1 || { echo "build failed" >&2; exit 1; }
bin=target/release
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
sets=(--set physics.backend=kinematic --set learner.total_steps="$steps" --set learner.learning_starts=100
      --set learner.batch_size="$batch" --set learner.crossq.critic_width="$critic"
      --set learner.crossq.actor_width="$actor" --set learner.buffer_size="$steps"
      --set pipeline.checkpoint_interval=100000000)
echo "config: kinematic, $steps env steps, learning_starts 100, batch $batch, critics 2 x $critic, actor 2 x $actor; load $(cut -d' ' -f1-3 /proc/loadavg)"

serial=$("$bin/learner-proc" train "${sets[@]}" --in-process --run-dir "$work/serial" | grep -o 'updates_per_s=[0-9.]*' | cut -d= -f2)
echo "in-process loop:            updates_per_s=$serial"

run="bench-$$"
read -r -a actor_args <<< "$("$bin/learner-proc" train "${sets[@]}" --print-actor-args)"
"$bin/learner-proc" train "${sets[@]}" --run "$run" --run-dir "$work/pipe" --progress-interval-s 1000 2> "$work/learner.log" &
learner=$!
"$bin/actor-proc" serve --run "$run" "${actor_args[@]}" 2> "$work/actor.log" &
actor=$!
"$bin/sim-proc" train "${sets[@]}" --run "$run" 2> "$work/sim.log" &
sim=$!
wait "$learner"; lrc=$?
wait "$sim"; src=$?
kill -TERM "$actor"; wait "$actor"
if [[ $lrc -ne 0 || $src -ne 0 ]]; then
    echo "pipeline failed (learner $lrc, sim $src):" >&2; tail -n 5 "$work"/*.log >&2; exit 1
fi
piped=$(grep -o 'updates_per_s=[0-9.]*' "$work/learner.log" | cut -d= -f2)
echo "lockstep, three processes:  updates_per_s=$piped"
awk -v a="$piped" -v b="$serial" 'BEGIN { printf "pipeline / in-process: %.3f (%+.1f %%)\n", a / b, 100 * (a / b - 1) }'
