#!/usr/bin/env bash
# Defines dualjoint_run EXE [ARGS...]: run a dualjoint_ros executable the way `ros2 run` does.
# With the ros2 command available it is exactly `ros2 run dualjoint_ros EXE ARGS`; without it
# (the virtual-environment set-up) the executable is taken from <package prefix>/lib/dualjoint_ros
# found through the ament index, as ros2 run finds it.  Sourced by the other scripts.

dualjoint_run() {
  if command -v ros2 >/dev/null 2>&1; then
    ros2 run dualjoint_ros "$@"
    return
  fi
  if [ -z "${DUALJOINT_PREFIX:-}" ]; then
    DUALJOINT_PREFIX=$(python3 -c 'from ament_index_python.packages import get_package_prefix
print(get_package_prefix("dualjoint_ros"))') \
      || { echo 'dualjoint_ros is not built or its install/setup.bash not sourced' >&2; return 1; }
  fi
  local executable=$1
  shift
  "$DUALJOINT_PREFIX/lib/dualjoint_ros/$executable" "$@"
}
