#!/usr/bin/env bash
# Benchmark of a run across hosts against the same run on one host, side by side: N sims free-running into one
# learner, first all on one host (one actor), then each sim with its own actor and gateway on its own host and
# the learner with its gateway on another, over zenoh. Prints, per layout, the wall time, the learner's ingest
# (env steps per second) and update rate, their ratio to the one-host run, and, across hosts, how long the
# weights took from the learner host's gateway to each sim host (p50 / p99). The rates count over the learner's
# serving time (from its first budget granted to its last update: zenoh's connection set-up and the stop are not
# in it); the learner's waiting share is the part of it in which no update was owed and it waited for transitions.
# Then the CPU time of the learner host's gateway, which shares the learner's CPUs.
#
#   scripts/bench_hosts.sh [--sim-hosts N] [--envs-per-sim N] [--steps N] [--split-cores] [--bin-dir DIR]
#   scripts/bench_hosts.sh --soak MINUTES [--cuts N] [--sim-hosts N] [--envs-per-sim N]
#
# --sim-hosts (default 3) sims and hosts of sims, --envs-per-sim (default 4) envs each, --steps (default 40000)
# env steps per run, with the stress test's small networks (configs/stress.toml), so that moving transitions, not
# the updates, is what is measured. The hosts are network namespaces joined by veth links through a bridge, each
# with its own /dev/shm (a mount namespace), as in tests/tests/hosts.rs: it needs root (or CAP_SYS_ADMIN). The
# machine's CPU is printed first; with 2 cores, N sim hosts share them with the learner, as the one-host run does.
# --split-cores gives the learner host the first half of the CPUs and the sim hosts the other half, in both
# layouts (on one host: the learner on the first half, its actor and sims on the other), as if the learner host
# were a machine of its own: the across-hosts layout's extra actors and gateways then take nothing from the
# learner but its own gateway's share.
# --soak runs across the hosts for MINUTES instead, with --cuts N (default 20) cuts of a random sim host's link,
# 1-3 s each (zenoh's lease 1 s, so each cut closes the link and loses what was in flight on it), spread over the
# run and seeded; then stops the learner (SIGINT) and checks the counts: per sim, the learner stored exactly the
# transitions the sim sent, once (the learner itself stops at a gap or a repeat), and no actor read torn weights.
# It prints PASS or FAIL with the figures.
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh

sim_hosts=3
envs=4
steps=40000
bin_dir=""
soak_minutes=""
cuts=20
split_cores=""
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
        --soak)
            [[ $# -ge 2 && "$2" =~ ^[0-9]+([.][0-9]+)?$ ]] || usage_error "--soak needs minutes"
            soak_minutes="$2"; shift 2 ;;
        --cuts)
            [[ $# -ge 2 && "$2" =~ ^[0-9]+$ ]] || usage_error "--cuts needs a number"
            cuts="$2"; shift 2 ;;
        --split-cores) split_cores=1; shift ;;
        --bin-dir) need_value "a DIR" "$@"; bin_dir="$2"; shift 2 ;;
        -h|--help) sed -n '2,27p' "$0"; exit 0 ;;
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

cores=$(nproc)
learner_cpus="0-$(( cores - 1 ))"
sim_cpus="$learner_cpus"
if [[ -n "$split_cores" ]]; then
    (( cores >= 2 )) || usage_error "--split-cores needs 2 CPUs or more"
    learner_cpus="0-$(( cores / 2 - 1 ))"
    sim_cpus="$(( cores / 2 ))-$(( cores - 1 ))"
fi
# `on_host I learner|sims PROGRAM ARGS`, in the background: the program on host I and on the CPUs of the learner
# or of the sims (all of them without --split-cores), as the job itself (its pid is $!).
on_host() {
    local i=$1 cpus=$learner_cpus
    [[ "$2" == sims ]] && cpus=$sim_cpus
    shift 2
    exec taskset -c "$cpus" nsenter --mount="$mount_dir/h$i" --net="/run/netns/mnv${tag}h$i" "$@"
}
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

# `start_across_hosts DIR RUN CONFIG_ARGS...`: the learner and its gateway on host 0, a gateway, an actor and a
# sim on each other host, in the background; sets the caller's `learner` (its pid) and adds the others to its
# `pids`. Logs in DIR; the actors' and sims' counters in DIR/stats/.
start_across_hosts() {
    local dir=$1 run=$2 i
    shift 2
    mkdir -p "$dir/stats"
    on_host 0 learner "$bin_dir/gateway-proc" --side learner --host learner --run "$run" "$@" 2> "$dir/gateway-0.log" &
    pids+=($!)
    on_host 0 learner "$bin_dir/learner-proc" train --run "$run" --run-dir "$dir/run" "$@" 2> "$dir/learner.log" &
    learner=$!
    for ((i = 1; i <= sim_hosts; i++)); do
        on_host "$i" sims "$bin_dir/gateway-proc" --side sims --host "sims-$i" --run "$run" "$@" \
            2> "$dir/gateway-$i.log" &
        pids+=($!)
        on_host "$i" sims "$bin_dir/actor-proc" serve --run "$run" "${actor_args[@]}" \
            --stats "$dir/stats/actor-$i.json" \
            2> "$dir/actor-$i.log" &
        pids+=($!)
        on_host "$i" sims "$bin_dir/sim-proc" train --run "$run" --sim-id "$(( i - 1 ))" "$@" \
            --stats "$dir/stats/sim-$(( i - 1 )).json" 2> "$dir/sim-$i.log" &
        pids+=($!)
    done
}

# `cpu_seconds PID`: the CPU time the process took so far, in seconds.
cpu_seconds() {
    local stat
    read -r -a stat < "/proc/$1/stat" || { echo 0; return; }
    awk -v u="${stat[13]}" -v s="${stat[14]}" -v t="$(getconf CLK_TCK)" 'BEGIN{print (u + s) / t}'
}

# `layout one|hosts`: one run; prints "wall_seconds serving_seconds waiting_seconds env_steps updates".
run_layout() {
    local layout=$1 dir="$work/$1" run="bench-$1-$tag" pids=() learner start end i
    mkdir -p "$dir"
    start=$(date +%s.%N)
    if [[ "$layout" == one ]]; then
        on_host 0 learner "$bin_dir/learner-proc" train --run "$run" --run-dir "$dir/run" "${config_args[@]}" \
            2> "$dir/learner.log" &
        learner=$!
        on_host 0 sims "$bin_dir/actor-proc" serve --run "$run" "${actor_args[@]}" 2> "$dir/actor.log" &
        pids+=($!)
        for ((i = 0; i < sim_hosts; i++)); do
            on_host 0 sims "$bin_dir/sim-proc" train --run "$run" --sim-id "$i" "${config_args[@]}" \
                2> "$dir/sim-$i.log" &
            pids+=($!)
        done
    else
        start_across_hosts "$dir" "$run" "${config_args[@]}"
    fi
    wait "$learner" || { echo "bench_hosts.sh: the $layout learner failed:" >&2; tail -5 "$dir/learner.log" >&2; exit 1; }
    end=$(date +%s.%N)
    # The learner host's gateway (the first process across hosts) shares the learner's CPUs.
    if [[ "$layout" == hosts ]]; then cpu_seconds "${pids[0]}" > "$work/gateway.cpu"; fi
    sleep 1
    kill -TERM "${pids[@]}" 2>/dev/null
    wait "${pids[@]}" 2>/dev/null
    python3 -c 'import json,sys; s=json.load(open(sys.argv[1]))
print(sys.argv[2], s["serving_s"], s["waiting_s"], s["env_steps"], s["updates"])' \
        "$dir/run/learner_stats.json" "$(awk -v a="$start" -v b="$end" 'BEGIN{print b - a}')"
}

# `soak`: one run across the hosts with link cuts, then the counts (see --help).
soak() {
    local dir="$work/soak" run="soak-$tag" pids=() learner i t pick ms
    local total_ms=$(awk -v m="$soak_minutes" 'BEGIN{printf "%d", m * 60000}')
    mkdir -p "$dir/stats"
    local soak_args=("${config_args[@]}" --set "learner.total_steps=1000000000" --set "gateway.lease_ms=1000"
                     --set "gateway.host_timeout_ms=1000")
    start_across_hosts "$dir" "$run" "${soak_args[@]}"
    RANDOM=1
    # The cuts start after a tenth of the run and end before its last tenth, evenly spaced.
    local gap=$(( total_ms * 8 / 10 / (cuts > 0 ? cuts : 1) )) start_ms=$(( total_ms / 10 ))
    local t0=$(date +%s%3N)
    for ((c = 0; c < cuts; c++)); do
        t=$(( start_ms + c * gap ))
        while (( $(date +%s%3N) - t0 < t )); do sleep 0.1; done
        kill -0 "$learner" 2>/dev/null || break
        pick=$(( 1 + RANDOM % sim_hosts ))
        ms=$(( 1000 + RANDOM % 2000 ))
        ip -n "mnv${tag}h0" link set "to$pick" down
        sleep "$(awk -v m="$ms" 'BEGIN{print m / 1000}')"
        ip -n "mnv${tag}h0" link set "to$pick" up
        echo "bench_hosts.sh: $(( ($(date +%s%3N) - t0) / 1000 )) s: cut $(( c + 1 )) of $cuts: sims-$pick for $ms ms"
    done
    while (( $(date +%s%3N) - t0 < total_ms )) && kill -0 "$learner" 2>/dev/null; do sleep 0.5; done
    kill -INT "$learner" 2>/dev/null
    wait "$learner"
    local learner_status=$?
    sleep 2
    kill -TERM "${pids[@]}" 2>/dev/null
    wait "${pids[@]}" 2>/dev/null
    python3 - "$dir" "$sim_hosts" "$learner_status" <<'PY'
import json, sys, glob
d, n, status = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
learner = json.load(open(f"{d}/run/learner_stats.json"))
ok = status in (0, 130)
print(f"learner: exit {status}, {learner['env_steps']} env steps, {learner['updates']} updates")
print("| sim | sent | stored | lost | first..next (sim) | first..next (learner) |")
print("|---|---|---|---|---|---|")
for i in range(n):
    sim = json.load(open(f"{d}/stats/sim-{i}.json"))
    got = learner["sims"][i]
    stored = sum(r["stored"] for r in got["incarnations"])
    lost = sum(r.get("lost", 0) for r in got["incarnations"])
    sent = sim["next_seq"] - sim["first_seq"]
    same = (got["first_seq"], got["next_seq"]) == (sim["first_seq"], sim["next_seq"])
    ok &= same and stored == sent and lost == 0 and sim["clean_exit"]
    print(f"| {i} | {sent} | {stored} | {lost} | {sim['first_seq']}..{sim['next_seq']} | "
          f"{got['first_seq']}..{got['next_seq']} |")
torn = sum(json.load(open(f))["weights_torn"] for f in glob.glob(f"{d}/stats/actor-*.json"))
ok &= torn == 0
print(f"torn weights at the actors: {torn}")
print("bench_hosts.sh soak: " + ("PASS" if ok else "FAIL"))
sys.exit(0 if ok else 1)
PY
}

echo "bench_hosts.sh: CPU $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | sed 's/^ //'), $(nproc) cores;" \
     "$sim_hosts sims x $envs envs, $steps env steps per run, configs/stress.toml;" \
     "learner host on CPUs $learner_cpus, sims on CPUs $sim_cpus"
make_hosts
if [[ -n "$soak_minutes" ]]; then
    echo "bench_hosts.sh: soak of $soak_minutes min with $cuts cuts across $sim_hosts sim hosts"
    soak
    exit $?
fi
read -r w1 t1 q1 s1 u1 <<< "$(run_layout one)"
[[ -n "${u1:-}" ]] || exit 1
read -r w2 t2 q2 s2 u2 <<< "$(run_layout hosts)"
[[ -n "${u2:-}" ]] || exit 1
echo
echo "| layout | wall s | serving s | env steps/s | updates/s | learner waiting | ingest vs one host |"
echo "|---|---|---|---|---|---|---|"
row='BEGIN{printf "| %s | %.1f | %.1f | %.0f | %.0f | %.1f %% | %.2f |\n",
           name, w, t, s/t, u/t, 100*q/t, (s/t)/(s1/t1)}'
awk -v name="one host" -v w="$w1" -v t="$t1" -v q="$q1" -v s="$s1" -v u="$u1" -v t1="$t1" -v s1="$s1" "$row"
awk -v name="$sim_hosts sim hosts + learner host" -v w="$w2" -v t="$t2" -v q="$q2" -v s="$s2" -v u="$u2" \
    -v t1="$t1" -v s1="$s1" "$row"
echo
awk -v c="$(cat "$work/gateway.cpu")" -v t="$t2" \
    'BEGIN{printf "the learner host'"'"'s gateway: %.1f CPU s, %.1f %% of a CPU over the serving time\n", c, 100 * c / t}'
for ((i = 1; i <= sim_hosts; i++)); do
    grep -o "published [0-9]* weights versions.*p99 [0-9.]* ms" "$work/hosts/gateway-$i.log" | sed "s/^/sims-$i: /"
done
