#!/usr/bin/env bash
# Take the running system down safely through the lifecycle: deactivate the controller first
# (zero torque, its integral held), then the reference, the allocator (valves centred: zero
# forces), the fusion and the plant; then shut every node down (finalized).  The processes stay
# until stopped (Ctrl-C on start_system.sh / bring_up.sh).  A node that is missing or already
# down is reported and skipped, so a half-started system is still taken down.
#
#   scripts/take_down.sh [--namespace NS] [--keep]      # --keep: deactivate only
#
# With ros2cli: ros2 lifecycle set /N deactivate, then ros2 lifecycle set /N shutdown.
set -u
here=$(dirname "$0")
ns=
keep=()
while [ $# -gt 0 ]; do
  case "$1" in
    --namespace) ns=${2%/}; shift 2 ;;
    --keep) keep=(--keep); shift ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    *) echo "take_down.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done
[ -n "$ns" ] && [ "${ns#/}" = "$ns" ] && ns=/$ns
order='joint_controller reference_generator force_allocator sensor_fusion hydraulic_plant'
nodes=()
for node in $order; do nodes+=("$ns/$node"); done
exec "$here/lifecycle" down "${nodes[@]}" "${keep[@]}"
