#!/usr/bin/env bash
# Tables II and III at a small budget: trains one policy per reward and baseline from configs/quick.toml (the
# rows and their overrides: `target/release/sim-proc study plan`), evaluates each with the paper's protocol,
# and assembles both tables.
#
#   scripts/study.sh [--seeds N] [--rows NAME,...] [--steps N] [--eval-steps N] [--jobs N] [--out DIR]
#
# Each row trains with `learner-proc train --in-process` (the serial loop, bit for bit the three processes in
# lockstep, on the kinematic plant; one thread per row, --jobs rows at a time, default 2) for --steps env steps
# (default: the quick preset's total_steps). Then, per row, through the real processes (scripts/eval.sh):
# settings (i)-(iii) on the kinematic plant it trained on (table III) and the table-II benchmark (seed 10,
# continual goals, d_th 0.15 m) on rapier; and the classical controller on the same benchmark.
# --eval-steps N sets the env steps per evaluation run (default 100 000, the paper's). --seeds N (default 1)
# trains every row N times: seed 1 with the preset's learner seed in DIR/<row>, seed k with learner.seed=k in
# DIR/seed-<k>/<row>; the tables then give each cell's mean, standard deviation and worst seed, and say which
# differences between rows are established (a bootstrap over seeds and goals). The wall time per seed on 2
# cores is in docs/RESULTS.md. --rows hs,her-sparse trains, evaluates and tabulates only the rows named (the
# names `sim-proc study plan` prints), e.g. to give two rows more seeds first.
#
# Writes DIR (default runs/study): <row>/ (training run: config.toml, training.csv, policy.safetensors,
# train.log), <row>/eval/, <row>/eval-benchmark/, the same under seed-<k>/ for further seeds,
# classical/eval-benchmark/, and DIR/study.md and DIR/study.json with both tables. Rerunning continues: a row
# with a policy is not trained again, one stopped part way continues from its checkpoint (written every
# pipeline.checkpoint_interval steps and at Ctrl-C), and an evaluation newer than its policy is kept. Exits
# non-zero at the first failed step, naming it and its log.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh
restore_sigint "$@"

usage() { sed -n '2,25p' "$0"; }
steps=""
seeds=1
rows=()
eval_steps=()
jobs=2
out="runs/study"
while [[ $# -gt 0 ]]; do
    case "$1" in
        --steps)
            [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage_error "--steps needs a number of env steps"
            steps="$2"; shift 2 ;;
        --seeds)
            [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage_error "--seeds needs a positive number of training seeds"
            seeds="$2"; shift 2 ;;
        --rows)
            need_value "a comma-separated list of row names" "$@"
            rows=(--rows "$2"); shift 2 ;;
        --eval-steps)
            [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage_error "--eval-steps needs a number of env steps"
            eval_steps=(--steps "$2"); shift 2 ;;
        --jobs)
            [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage_error "--jobs needs a positive number"
            jobs="$2"; shift 2 ;;
        --out)
            need_value "a DIR" "$@"
            out="$2"; shift 2 ;;
        -h|--help)
            usage; exit 0 ;;
        *)
            usage_error "unknown argument '$1' (see --help)" ;;
    esac
done
mkdir -p "$out" || exit 1

echo "study.sh: building (release)"
# The packages eval.sh and train.sh build, so that eval.sh's own build finds nothing to do.
build_release || { echo "study.sh: build failed" >&2; exit 1; }
bin=$(release_dir)
plan="$("$bin"/sim-proc study plan --seeds "$seeds" "${rows[@]}")" || { echo "study.sh: sim-proc study plan failed" >&2; exit 1; }
total=$(wc -l <<< "$plan")
step_set=()
[[ -n "$steps" ]] && step_set=(--set "learner.total_steps=$steps")
echo "study.sh: $total trainings ($seeds seed(s) per row) from configs/quick.toml${steps:+, $steps steps each}," \
    "$jobs at a time; results in $out"

pids=()
names=()
trap 'echo "study.sh: interrupted; stopping ${names[*]:-nothing}" >&2; kill -TERM "${pids[@]}" 2>/dev/null; wait; exit 130' INT TERM

# Waits until fewer than $1 trainings run; reports each that ended, and fails the script if one failed.
reap() {
    while :; do
        local still=() still_names=() i
        for i in "${!pids[@]}"; do
            if kill -0 "${pids[$i]}" 2>/dev/null; then
                still+=("${pids[$i]}"); still_names+=("${names[$i]}")
            else
                wait "${pids[$i]}"; local rc=$?
                local dir="$out/${names[$i]}"
                if [[ $rc -ne 0 ]]; then
                    echo "study.sh: training ${names[$i]} failed (status $rc); see $dir/train.log:" >&2
                    tail -n 5 "$dir/train.log" >&2
                    kill -TERM "${still[@]}" 2>/dev/null
                    exit 1
                fi
                echo "study: ${names[$i]} trained: $(tail -n 1 "$dir/train.log")"
            fi
        done
        pids=("${still[@]}"); names=("${still_names[@]}")
        (( ${#pids[@]} < $1 )) && return
        sleep 5
        if (( SECONDS - last_status >= 60 )); then
            last_status=$SECONDS
            for i in "${!names[@]}"; do
                echo "study:   ${names[$i]}: $(grep '^progress' "$out/${names[$i]}/train.log" | tail -n 1 | sed 's/^progress: //')"
            done
        fi
    done
}
last_status=$SECONDS

while IFS=$'\t' read -r name overrides; do
    dir="$out/$name"
    if [[ -f "$dir/policy.safetensors" ]]; then
        echo "study: $name already trained ($dir/policy.safetensors), not trained again"
        continue
    fi
    reap "$jobs"
    sets=()
    for o in $overrides; do sets+=(--set "$o"); done
    # A row stopped part way (Ctrl-C, the end of a session) continues from its checkpoint.
    if [[ -f "$dir/checkpoint.safetensors" ]]; then
        where=(--resume "$dir")
        echo "study: resuming $name from $dir/checkpoint.safetensors; log $dir/train.log"
    else
        rm -rf "$dir"; mkdir -p "$dir" || exit 1
        where=(--run-dir "$dir")
        echo "study: training $name (${overrides:-quick preset as is}); log $dir/train.log"
    fi
    RAYON_NUM_THREADS=1 "$bin"/learner-proc train --in-process --config configs/quick.toml \
        "${step_set[@]}" "${sets[@]}" "${where[@]}" --progress-interval-s 30 \
        >> "$dir/train.log" 2>&1 < /dev/null &
    pids+=($!); names+=("$name")
done <<< "$plan"
reap 1

# One evaluation through scripts/eval.sh, kept when it is newer than the policy it evaluated.
evaluate() {
    local what="$1" target="$2" eval_out="$3"; shift 3
    local stamp="$target/policy.safetensors"
    [[ "$target" == classical ]] && stamp="configs/quick.toml"
    if [[ -f "$eval_out/eval.json" && "$eval_out/eval.json" -nt "$stamp" ]]; then
        echo "study: $what already evaluated ($eval_out/eval.json)"
        return 0
    fi
    rm -rf "$eval_out"; mkdir -p "$eval_out" || return 1
    echo "study: evaluating $what"
    scripts/eval.sh "$target" "$@" "${eval_steps[@]}" --out "$eval_out" > "$eval_out/eval-table.log" 2>&1 < /dev/null
    local rc=$?
    if [[ $rc -ne 0 ]]; then
        echo "study.sh: evaluating $what failed (eval.sh status $rc); see $eval_out/eval-table.log:" >&2
        tail -n 5 "$eval_out/eval-table.log" >&2
        return 1
    fi
    echo "study: $what: $(grep '^progress' "$eval_out/eval-sim.log" | tail -n 1 | sed 's/^progress: //')"
}

while IFS=$'\t' read -r name _; do
    evaluate "$name, settings i-iii on kinematic" "$out/$name" "$out/$name/eval" \
        --settings i,ii,iii --backend kinematic || exit 1
    evaluate "$name, table-II benchmark on rapier" "$out/$name" "$out/$name/eval-benchmark" \
        --settings benchmark --backend rapier || exit 1
done <<< "$plan"
evaluate "the classical controller, table-II benchmark on rapier" classical "$out/classical/eval-benchmark" \
    --settings benchmark --backend rapier --config configs/quick.toml || exit 1

"$bin"/sim-proc study table --dir "$out" --seeds "$seeds" "${rows[@]}" || { echo "study.sh: sim-proc study table failed (see its error above)" >&2; exit 1; }
echo "study.sh: done in $((SECONDS / 60)) min (this invocation; rows done before were not redone); $out/study.md, $out/study.json"
