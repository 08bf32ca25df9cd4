#!/usr/bin/env bash
# Starts this machine's share of a run across several hosts (docs/hosts.md): the learner host, a sim host, or
# the robot's computer.
#
#   scripts/host.sh learner --config FILE [--set SECTION.KEY=VALUE ...] --run NAME [--run-dir DIR] [--host NAME]
#   scripts/host.sh sims --config FILE [--set SECTION.KEY=VALUE ...] --run NAME --sim-ids 0,1 [--host NAME]
#   scripts/host.sh robot --config FILE [--set SECTION.KEY=VALUE ...] --run NAME [--bridge-config BRIDGE.toml]
#                         [--goal X,Y[,HEADING]] [--host NAME]
#
# Every host takes the same config file and --set options (the hosts compare their configs' hashes and refuse
# a host whose config differs), with pipeline.timing = "free-running", pipeline.num_sims = the sims over all
# hosts, and gateway.endpoint = the learner host's address, e.g. --set gateway.endpoint='"tcp/10.0.0.1:7447"'.
# `learner` starts gateway-proc (listening on the endpoint) and learner-proc train (run directory --run-dir,
# default runs/<run>); `sims` starts gateway-proc (connecting to the endpoint), one actor-proc and one
# sim-proc train per sim id of --sim-ids (each sim id on exactly one host); `robot` starts gateway-proc
# (connecting), actor-proc serve --deterministic on the learner's newest weights as they arrive, and bridge-proc
# (docs/bridge.md; --bridge-config is the bridge's own file, --goal a first goal): the robot drives with each
# new policy, watching it improve; it sends no transitions, so the run needs its sims elsewhere.
# --bin-dir DIR takes the binaries from DIR instead of building them. --host NAME names this host in the
# gateways' messages (default: the machine's host name). Logs: DIR/gateway.log and the learner's in DIR on the
# learner host, runs/<run>-<host>/ on the others. The script ends when the run does: the learner stops at
# learner.total_steps and tells every host; Ctrl-C stops this host's processes (a robot's bridge first, which
# commands it to zero speed; the learner writes its checkpoint: resume with learner-proc train --resume DIR on
# the learner host, as with scripts/train.sh).
set -uo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh

[[ "${1:-}" == -h || "${1:-}" == --help ]] && { sed -n '2,24p' "$0"; exit 0; }
[[ $# -ge 1 ]] || usage_error "say which side this host is: learner, sims or robot (see --help)"
side="$1"; shift
[[ "$side" == learner || "$side" == sims || "$side" == robot ]] ||
    usage_error "the side is learner, sims or robot, not '$side'"
bridge_config=""
goal=""
config=""
run=""
run_dir=""
sim_ids=""
bin_dir=""
host="$(hostname -s 2>/dev/null | tr -c 'A-Za-z0-9_\n-' '-')"
sets=()
while [[ $# -gt 0 ]]; do
    case "$1" in
        --config) need_value "a FILE" "$@"; config="$2"; shift 2 ;;
        --set) need_value "SECTION.KEY=VALUE" "$@"; sets+=(--set "$2"); shift 2 ;;
        --run) need_value "a run NAME" "$@"; run="$2"; shift 2 ;;
        --run-dir) need_value "a DIR" "$@"; run_dir="$2"; shift 2 ;;
        --sim-ids)
            [[ $# -ge 2 && "$2" =~ ^[0-9]+(,[0-9]+)*$ ]] || usage_error "--sim-ids needs sim ids such as 0,1"
            sim_ids="$2"; shift 2 ;;
        --host) need_value "a NAME" "$@"; host="$2"; shift 2 ;;
        --bridge-config) need_value "a BRIDGE.toml" "$@"; bridge_config="$2"; shift 2 ;;
        --goal) need_value "X,Y or X,Y,HEADING" "$@"; goal="$2"; shift 2 ;;
        --bin-dir) need_value "a DIR" "$@"; bin_dir="$2"; shift 2 ;;
        -h|--help) sed -n '2,24p' "$0"; exit 0 ;;
        *) usage_error "unknown argument '$1' (see --help)" ;;
    esac
done
[[ -n "$config" ]] || usage_error "--config FILE is needed (the same file on every host)"
[[ -n "$run" ]] || usage_error "--run NAME is needed (the same name on every host)"
[[ "$side" != sims || -n "$sim_ids" ]] || usage_error "a sim host needs --sim-ids (e.g. 0,1)"
[[ "$side" == sims || -z "$sim_ids" ]] || usage_error "--sim-ids is for a sim host"
[[ "$side" == robot || ( -z "$bridge_config" && -z "$goal" ) ]] ||
    usage_error "--bridge-config and --goal are for the robot"
[[ -z "$bridge_config" || -f "$bridge_config" ]] || usage_error "bridge config $bridge_config not found"
if [[ -z "$bin_dir" ]]; then
    build_release || { echo "host.sh: build failed" >&2; exit 1; }
    bin_dir=$(release_dir)
fi
config_args=(--config "$config" "${sets[@]}")

pids=()
bridge=""
# The bridge first, on a robot: its last command is a stop, sent while its actor still answers.
stop_bridge() {
    [[ -n "$bridge" ]] || return 0
    kill -INT "$bridge" 2>/dev/null
    wait "$bridge" 2>/dev/null
}
stop_all() {
    trap '' INT TERM
    stop_bridge
    kill -TERM "${pids[@]}" 2>/dev/null
    wait
    exit 130
}
trap stop_all INT TERM

if [[ "$side" == learner ]]; then
    run_dir="${run_dir:-runs/$run}"
    mkdir -p "$run_dir" || exit 1
    "$bin_dir/gateway-proc" --side learner --host "$host" --run "$run" "${config_args[@]}" \
        2> >(tee -a "$run_dir/gateway.log" >&2) &
    pids+=($!)
    "$bin_dir/learner-proc" train --run "$run" --run-dir "$run_dir" "${config_args[@]}" &
    learner=$!
    pids+=($learner)
    wait "$learner"
    status=$?
elif [[ "$side" == robot ]]; then
    logs="runs/$run-$host"
    mkdir -p "$logs" || exit 1
    read -r -a actor_args <<< "$("$bin_dir/learner-proc" train "${config_args[@]}" --print-actor-args)" \
        || usage_error "the config is refused (see above)"
    # The bridge is one robot: one env, whatever the sims step.
    for ((i = 0; i < ${#actor_args[@]}; i++)); do
        [[ "${actor_args[$i]}" == --num-envs ]] && actor_args[$((i + 1))]=1
    done
    "$bin_dir/gateway-proc" --side sims --host "$host" --run "$run" "${config_args[@]}" \
        2> >(tee -a "$logs/gateway.log" >&2) &
    gateway=$!
    pids+=($gateway)
    "$bin_dir/actor-proc" serve --run "$run" --deterministic "${actor_args[@]}" 2>> "$logs/actor.log" &
    pids+=($!)
    bridge_args=(--run "$run")
    [[ -n "$bridge_config" ]] && bridge_args+=(--config "$bridge_config")
    [[ -n "$goal" ]] && bridge_args+=(--goal "$goal")
    "$bin_dir/bridge-proc" "${bridge_args[@]}" 2> >(tee -a "$logs/bridge.log" >&2) &
    bridge=$!
    # The run ends with the gateway (the learner's Stop); a bridge that gives up (no ROS master, say) ends it too.
    wait -n "$gateway" "$bridge"
    status=$?
    if ! kill -0 "$bridge" 2>/dev/null; then
        echo "host.sh: bridge-proc ended (status $status; $logs/bridge.log); stopping this host" >&2
        bridge=""
        (( status == 0 )) && status=1
    fi
    stop_bridge
else
    logs="runs/$run-$host"
    mkdir -p "$logs" || exit 1
    read -r -a actor_args <<< "$("$bin_dir/learner-proc" train "${config_args[@]}" --print-actor-args)" \
        || usage_error "the config is refused (see above)"
    "$bin_dir/gateway-proc" --side sims --host "$host" --run "$run" "${config_args[@]}" \
        2> >(tee -a "$logs/gateway.log" >&2) &
    gateway=$!
    pids+=($gateway)
    "$bin_dir/actor-proc" serve --run "$run" "${actor_args[@]}" 2>> "$logs/actor.log" &
    pids+=($!)
    IFS=, read -r -a ids <<< "$sim_ids"
    for id in "${ids[@]}"; do
        "$bin_dir/sim-proc" train --run "$run" --sim-id "$id" "${config_args[@]}" 2>> "$logs/sim-$id.log" &
        pids+=($!)
    done
    wait "$gateway"
    status=$?
fi
trap '' INT TERM
kill -TERM "${pids[@]}" 2>/dev/null
wait
exit "$status"
