# Source this file in bash (". scripts/env.sh") after scripts/setup.sh has run once.
# It activates the project's virtual environment (ROS 2 Jazzy from PyPI) and the colcon overlay
# so that `python -c "from cdpr_msgs.msg import PlatformState"` and the node entry points work.
# With a system ROS 2 Jazzy sourced instead of the venv, do not use this file: build with colcon
# and `source ros2_ws/install/setup.bash` as usual (see README).
_cdpr_root="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
_cdpr_venv="${CDPR_VENV:-$_cdpr_root/.venv}"
if [ ! -x "$_cdpr_venv/bin/python" ]; then
  echo "cdpr env: no virtual environment at $_cdpr_venv; run scripts/setup.sh first" >&2
  return 1 2>/dev/null || exit 1
fi
export VIRTUAL_ENV="$_cdpr_venv"
case ":$PATH:" in *":$_cdpr_venv/bin:"*) ;; *) export PATH="$_cdpr_venv/bin:$PATH" ;; esac
_cdpr_site="$("$_cdpr_venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
# Shared libraries of the ROS wheels live in site-packages/ros_*.libs and <venv>/lib; exporting
# them once avoids ros_wheels_bootstrapper's re-exec of the interpreter.
_cdpr_libs="$_cdpr_venv/lib"
for _d in "$_cdpr_site"/*.libs; do [ -d "$_d" ] && _cdpr_libs="$_cdpr_libs:$_d"; done
export LD_LIBRARY_PATH="$_cdpr_libs${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export AMENT_PREFIX_PATH="$_cdpr_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_cdpr_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
if [ -f "$_cdpr_root/ros2_ws/install/setup.bash" ]; then
  # colcon's setup scripts read unset variables: relax `set -u` while sourcing them.
  case $- in *u*) _cdpr_u=1; set +u ;; *) _cdpr_u= ;; esac
  # shellcheck disable=SC1091
  COLCON_CURRENT_PREFIX="$_cdpr_root/ros2_ws/install" . "$_cdpr_root/ros2_ws/install/setup.bash"
  [ -n "$_cdpr_u" ] && set -u
fi
export CDPR_ROOT="$_cdpr_root"
unset _cdpr_root _cdpr_venv _cdpr_site _cdpr_libs _d _cdpr_u
