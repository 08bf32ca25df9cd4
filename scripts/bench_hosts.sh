#!/usr/bin/env bash
# Benchmark of a run across hosts against the same run on one host, side by side: N sims free-running into one
# learner, first all on one host (one actor), then each sim with its own actor and gateway on its own host and
# the learner with its gateway on another, over zenoh. Prints, per layout, the wall time, the learner's ingest
# (env steps per second) and update rate, their ratio to the one-host run, and, across hosts, how long the
# weights took from the learner host's gateway to each sim host (p50 / p99).
#
#   scripts/bench_hosts.sh [--sim-hosts N] [--envs-per-sim N] [--steps N] [--bin-dir DIR]
#
# --sim-hosts (default 3) sims and hosts of sims, --envs-per-sim (default 4) envs each, --steps (default 40000)
# env steps per run, with the stress test's small networks (configs/stress.toml), so that moving transitions, not
# the updates, is what is measured. The hosts are network namespaces joined by veth links through a bridge, each
# with its own /dev/shm (a mount namespace), as in tests/tests/hosts.rs: it needs root (or CAP_SYS_ADMIN). The
# machine's CPU is printed first; with 2 cores, N sim hosts share them with the learner, as the one-host run does.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh

sim_hosts=3
envs=4
steps=40000
bin_dir=""
while [[ $# -gt 0 ]]; do
    case "$1" in
        --sim-hosts)
            [[ $# -ge 2 && "$2" =~ ^[1-6]$ ]] || usage_error "--sim-hosts needs 1-6"
            sim_hosts="$2"; shift 2 ;;
        --envs-per-sim)
            [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage_error "--envs-per-sim needs a positive number"
            envs="$2"; shift 2 ;;
        --steps)
            [[ $# -ge 2 && "$2" =~ ^[1-9][0-9]*$ ]] || usage_error "--steps needs a positive number"
            steps="$2"; shift 2 ;;
        --bin-dir) need_value "a DIR" "$@"; bin_dir="$2"; shift 2 ;;
        -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
        *) usage_error "unknown argument '$1' (see --help)" ;;
    esac
done
[[ $(id -u) -eq 0 ]] || usage_error "the hosts are network and mount namespaces: run as root"
if [[ -z "$bin_dir" ]]; then
    build_release || { echo "bench_hosts.sh: build failed" >&2; exit 1; }
    bin_dir=$(release_dir)
fi
# Absolute: a process entering a host's mount namespace does not keep this directory.
bin_dir=$(cd "$bin_dir" && pwd)

tag="b$$"
work=$(mktemp -d)
mount_dir="/run/mnv-bench-$tag"
subnet="10.78.$(( $$ % 200 ))"
cleanup() {
    trap '' INT TERM
    for ((i = 0; i <= sim_hosts; i++)); do
        umount "$mount_dir/h$i" 2>/dev/null
        ip netns delete "mnv${tag}h$i" 2>/dev/null
    done
    umount "$mount_dir" 2>/dev/null
    rm -rf "$mount_dir" "$work"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

# `on_host I PROGRAM ARGS`, in the background: the program on host I, as the job itself (its pid is $!).
on_host() { local i=$1; shift; exec nsenter --mount="$mount_dir/h$i" --net="/run/netns/mnv${tag}h$i" "$@"; }
make_hosts() {
    mkdir -p "$mount_dir" && mount --bind "$mount_dir" "$mount_dir" && mount --make-private "$mount_dir" || exit 1
    for ((i = 0; i <= sim_hosts; i++)); do
        local ns="mnv${tag}h$i"
        ip netns add "$ns" && touch "$mount_dir/h$i" || exit 1
        unshare --mount="$mount_dir/h$i" --propagation private sh -c \
            'mount -t tmpfs none /dev/shm && mkdir -p /tmp/iceoryx2 && mount -t tmpfs none /tmp/iceoryx2' || exit 1
        ip -n "$ns" link set lo up
        if (( i == 0 )); then
            ip -n "$ns" link add br0 type bridge
            ip -n "$ns" addr add "$subnet.1/24" dev br0
            ip -n "$ns" link set br0 up
        else
            ip link add "to$i" netns "mnv${tag}h0" type veth peer name eth0 netns "$ns" || exit 1
            ip -n "mnv${tag}h0" link set "to$i" master br0 up
            ip -n "$ns" addr add "$subnet.$(( i + 1 ))/24" dev eth0
            ip -n "$ns" link set eth0 up
        fi
    done
}

config_args=(--config "$PWD/configs/stress.toml" --set "pipeline.num_sims=$sim_hosts" --set "pipeline.num_envs=$envs"
             --set "learner.total_steps=$steps" --set "gateway.endpoint=\"tcp/$subnet.1:7447\"")
read -r -a actor_args <<< "$("$bin_dir/learner-proc" train "${config_args[@]}" --print-actor-args)" \
    || usage_error "the config is refused (see above)"

# `layout one|hosts`: one run; prints "seconds env_steps updates".
run_layout() {
    local layout=$1 dir="$work/$1" run="bench-$1-$tag" pids=() learner start end i
    mkdir -p "$dir"
    start=$(date +%s.%N)
    if [[ "$layout" == one ]]; then
        on_host 0 "$bin_dir/learner-proc" train --run "$run" --run-dir "$dir/run" "${config_args[@]}" \
            2> "$dir/learner.log" &
        learner=$!
        on_host 0 "$bin_dir/actor-proc" serve --run "$run" "${actor_args[@]}" 2> "$dir/actor.log" &
        pids+=($!)
        for ((i = 0; i < sim_hosts; i++)); do
            on_host 0 "$bin_dir/sim-proc" train --run "$run" --sim-id "$i" "${config_args[@]}" 2> "$dir/sim-$i.log" &
            pids+=($!)
        done
    else
        on_host 0 "$bin_dir/gateway-proc" --side learner --host learner --run "$run" "${config_args[@]}" \
            2> "$dir/gateway-0.log" &
        pids+=($!)
        on_host 0 "$bin_dir/learner-proc" train --run "$run" --run-dir "$dir/run" "${config_args[@]}" \
            2> "$dir/learner.log" &
        learner=$!
        for ((i = 1; i <= sim_hosts; i++)); do
            on_host "$i" "$bin_dir/gateway-proc" --side sims --host "sims-$i" --run "$run" "${config_args[@]}" \
                2> "$dir/gateway-$i.log" &
            pids+=($!)
            on_host "$i" "$bin_dir/actor-proc" serve --run "$run" "${actor_args[@]}" 2> "$dir/actor-$i.log" &
            pids+=($!)
            on_host "$i" "$bin_dir/sim-proc" train --run "$run" --sim-id "$(( i - 1 ))" "${config_args[@]}" \
                2> "$dir/sim-$i.log" &
            pids+=($!)
        done
    fi
    wait "$learner" || { echo "bench_hosts.sh: the $layout learner failed:" >&2; tail -5 "$dir/learner.log" >&2; exit 1; }
    end=$(date +%s.%N)
    sleep 1
    kill -TERM "${pids[@]}" 2>/dev/null
    wait "${pids[@]}" 2>/dev/null
    python3 -c 'import json,sys; s=json.load(open(sys.argv[1])); print(sys.argv[2], s["env_steps"], s["updates"])' \
        "$dir/run/learner_stats.json" "$(awk -v a="$start" -v b="$end" 'BEGIN{print b - a}')"
}

echo "bench_hosts.sh: CPU $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores;" \
     "$sim_hosts sims x $envs envs, $steps env steps per run, configs/stress.toml"
make_hosts
read -r t1 s1 u1 <<< "$(run_layout one)"
[[ -n "${u1:-}" ]] || exit 1
read -r t2 s2 u2 <<< "$(run_layout hosts)"
[[ -n "${u2:-}" ]] || exit 1
echo
echo "| layout | wall s | env steps/s | updates/s | ingest vs one host |"
echo "|---|---|---|---|---|"
awk -v t="$t1" -v s="$s1" -v u="$u1" 'BEGIN{printf "| one host | %.1f | %.0f | %.0f | 1.00 |\n", t, s/t, u/t}'
awk -v t="$t2" -v s="$s2" -v u="$u2" -v t1="$t1" -v s1="$s1" -v n="$sim_hosts" \
    'BEGIN{printf "| %d sim hosts + learner host | %.1f | %.0f | %.0f | %.2f |\n", n, t, s/t, u/t, (s/t)/(s1/t1)}'
echo
for ((i = 1; i <= sim_hosts; i++)); do
    grep -o "published [0-9]* weights versions.*p99 [0-9.]* ms" "$work/hosts/gateway-$i.log" | sed "s/^/sims-$i: /"
done
