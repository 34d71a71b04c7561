#!/usr/bin/env bash
# Bring the system up step by step through the lifecycle: start every node unconfigured,
# configure all, check all are inactive, activate all; then keep running like start_system.sh.
#
#   scripts/bring_up.sh [--params-file FILE]... [--namespace NS] [--log-dir DIR]
#
# Ctrl-C or SIGTERM takes the system down safely (scripts/take_down.sh: controller first to
# zero torque, valves centred, then shutdown) and stops the processes.  The same steps with
# ros2cli on a stock Jazzy install, for each node N in the order below:
#   ros2 lifecycle set /N configure; ros2 lifecycle get /N   # -> inactive
#   ros2 lifecycle set /N activate
set -u
here=$(dirname "$0")
ns=
log_dir=run_output/logs
args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --params-file) args+=(--params-file "$2"); shift 2 ;;
    --namespace) args+=(--namespace "$2"); ns=${2%/}; shift 2 ;;
    --log-dir) log_dir=$2; shift 2 ;;
    -h|--help) sed -n '2,13p' "$0"; exit 0 ;;
    *) echo "bring_up.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
[ -n "$ns" ] && [ "${ns#/}" = "$ns" ] && ns=/$ns
# Activation order: the loop's inputs before the controller, which starts bumpless last.
order='hydraulic_plant sensor_fusion force_allocator reference_generator joint_controller'
nodes=()
for node in $order; do nodes+=("$ns/$node"); done

"$here/start_system.sh" --managed --log-dir "$log_dir" "${args[@]}" &
system=$!
# shellcheck disable=SC2317
stop() {
  trap '' INT TERM
  "$here/take_down.sh" --namespace "${ns:-/}" || true
  kill -TERM "$system" 2>/dev/null  # (an async command ignores SIGINT)
  wait "$system" 2>/dev/null
  exit "${1:-0}"
}
trap stop INT TERM

"$here/lifecycle" up "${nodes[@]}" --timeout 30 || { echo 'bring_up: failed' >&2; stop 1; }
echo 'bring_up: every node active'
wait "$system"
