#!/usr/bin/env bash
# Start the whole dualjoint_ros system, each node its own process, in the background.
#
#   scripts/start_system.sh [--params-file FILE]... [--namespace NS] [--log-dir DIR]
#                           [--nodes "hydraulic_plant sensor_fusion ..."] [--managed]
#
# With --managed every node starts with autostart:=false and waits unconfigured for a
# lifecycle manager (scripts/bring_up.sh); without it each node walks itself to active.
# One log per node in the log directory (default run_output/logs) and their PIDs in
# <log dir>/pids.  Ctrl-C or SIGTERM stops every node (SIGINT, then SIGKILL after 5 s) and
# leaves no process behind.  Uses `ros2 run` where the ros2 command exists, the installed
# executables (found through the ament index, as ros2 run finds them) otherwise.
# Discovery: the nodes load config/fastdds_fast_discovery.xml (a restarted node rejoins without
# waiting for Fast DDS's 3 s announcements; docs/performance.md) unless the caller set its own.
set -u

nodes='hydraulic_plant sensor_fusion joint_controller force_allocator reference_generator'
log_dir=run_output/logs
ros_args=()
while [ $# -gt 0 ]; do
  case "$1" in
    --params-file) ros_args+=(--params-file "$2"); shift 2 ;;
    --namespace) ros_args+=(-r "__ns:=$2"); shift 2 ;;
    --log-dir) log_dir=$2; shift 2 ;;
    --nodes) nodes=$2; shift 2 ;;
    --managed) ros_args+=(-p autostart:=false); shift ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) echo "start_system.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
done

# shellcheck disable=SC1091
source "$(dirname "$0")/dualjoint_run.sh"
FASTRTPS_DEFAULT_PROFILES_FILE=${FASTRTPS_DEFAULT_PROFILES_FILE:-$(cd "$(dirname "$0")/.." \
  && pwd)/config/fastdds_fast_discovery.xml}
export FASTRTPS_DEFAULT_PROFILES_FILE

mkdir -p "$log_dir"
: > "$log_dir/pids"
pids=()
for node in $nodes; do
  # Its own process group (set -m), so stopping it stops whatever it spawned
  # (ros2 run starts the node as a child).
  set -m
  dualjoint_run "$node" --ros-args "${ros_args[@]}" > "$log_dir/$node.log" 2>&1 &
  set +m
  pids+=($!)
  echo "$node $!" >> "$log_dir/pids"
done
echo "started: $nodes (logs and pids in $log_dir)"

stop() {
  trap '' INT TERM
  for pid in "${pids[@]}"; do kill -INT -- "-$pid" 2>/dev/null; done
  for _ in $(seq 50); do
    alive=0
    for pid in "${pids[@]}"; do kill -0 "$pid" 2>/dev/null && alive=1; done
    [ $alive -eq 0 ] && break
    sleep 0.1
  done
  for pid in "${pids[@]}"; do kill -KILL -- "-$pid" 2>/dev/null; done
  wait 2>/dev/null
  echo 'stopped all nodes'
  exit 0
}
trap stop INT TERM

while :; do
  wait -n -p ended "${pids[@]}" 2>/dev/null
  status=$?
  [ -z "${ended:-}" ] && break
  name=$(awk -v pid="$ended" '$2 == pid {print $1}' "$log_dir/pids")
  echo "node $name (pid $ended) exited with code $status; see $log_dir/$name.log" >&2
  remaining=()
  for pid in "${pids[@]}"; do [ "$pid" != "$ended" ] && remaining+=("$pid"); done
  pids=("${remaining[@]}")
  [ ${#pids[@]} -eq 0 ] && break
  ended=
done
