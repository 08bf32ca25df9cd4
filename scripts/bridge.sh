#!/usr/bin/env bash
# Drives a ROS 1 or ROS 2 robot with an exported policy: starts actor-proc on the policy file (deterministic, tanh(mean))
# and bridge-proc on the same run namespace, and stops both (robot commanded to zero speed) on Ctrl-C.
#
#   scripts/bridge.sh --policy FILE [--run NAME] [--config BRIDGE.toml] [--goal X,Y[,HEADING]]
#
# ROS 1 (the default): the master comes from ROS_MASTER_URI (or [ros] master_uri in the config). ROS 2 ([ros]
# version = 2): the DDS domain from ROS_DOMAIN_ID (or [ros] domain_id). Goals come from the goal topics of the
# config (rviz's goal pose and "Publish Point" by default) or from --goal. See docs/bridge.md.
set -euo pipefail
cd "$(dirname "$0")/.."
. scripts/lib.sh

policy="" run="robot-$$" config="" goal=""
while [ $# -gt 0 ]; do
    case "$1" in
        --policy) need_value "a FILE" "$@"; policy="$2"; shift 2 ;;
        --run) need_value "a NAME" "$@"; run="$2"; shift 2 ;;
        --config) need_value "a FILE" "$@"; config="$2"; shift 2 ;;
        --goal) need_value "X,Y or X,Y,HEADING" "$@"; goal="$2"; shift 2 ;;
        -h|--help) sed -n '2,8p' "$0"; exit 0 ;;
        *) usage_error "unknown argument $1 (see --help)" ;;
    esac
done
[ -n "$policy" ] || usage_error "--policy FILE is required (a policy exported by learner-proc)"
[ -f "$policy" ] || usage_error "policy file $policy not found"

build_release
bin=$(release_dir)

bridge_args=(--run "$run")
[ -n "$config" ] && bridge_args+=(--config "$config")
[ -n "$goal" ] && bridge_args+=(--goal "$goal")

"$bin/actor-proc" serve --run "$run" --deterministic --policy "$policy" &
actor_pid=$!
"$bin/bridge-proc" "${bridge_args[@]}" &
bridge_pid=$!

stop() {
    # The bridge first, so its last command to the robot is a stop while the actor still exists.
    kill -INT "$bridge_pid" 2>/dev/null || true
    wait "$bridge_pid" 2>/dev/null || true
    kill -INT "$actor_pid" 2>/dev/null || true
    wait "$actor_pid" 2>/dev/null || true
}
trap stop INT TERM
# Whichever ends first ends the session.
wait -n "$actor_pid" "$bridge_pid" || true
stop
