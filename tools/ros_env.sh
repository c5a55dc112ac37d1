# shellcheck shell=bash
# Source me (bash):  source tools/ros_env.sh
# Sets up a shell to use the colcon-built packages (install/) with the ROS 2 Jazzy
# wheels of the venv.  Safe under `set -euo pipefail`; idempotent.
#
#  - sources colcon's install/setup.bash (AMENT_PREFIX_PATH, CMAKE_PREFIX_PATH, PYTHONPATH,
#    LD_LIBRARY_PATH for install/elbow_motor_program_interfaces/lib, COLCON_PREFIX_PATH),
#  - appends the venv prefix to AMENT_PREFIX_PATH (colcon does not chain the venv, so
#    without it ament_index cannot find rclpy, std_msgs, ... ),
#  - puts the venv's bin/ and the package's executables (install/elbow_motor_program/lib/
#    elbow_motor_program: elbow-motor-program, motor_program_server, spinal_plant,
#    motor_program_recorder) first on PATH,
#  - keeps DDS on loopback: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, ROS_DOMAIN_ID default 42
#    (the Makefile's and the README's).
#
# LD_LIBRARY_PATH must be right BEFORE a Python process starts: the dynamic loader reads it
# once, so changing os.environ inside a running interpreter (e.g. in conftest.py) is too late.
# The venv's ros-wheels-bootstrapper re-execs Python with <venv>/lib added and KEEPS the
# entries set here, so the interface libraries are found.
# Env in: VENV (default <repo>/.venv), ROS_DOMAIN_ID (default 42).

_ros_env_repo="$(cd "$(dirname "${BASH_SOURCE[0]:-$0}")/.." && pwd)"
_ros_env_venv="${VENV:-$_ros_env_repo/.venv}"

if [ -f "$_ros_env_repo/install/setup.bash" ]; then
    # colcon's scripts are not written for `set -u`: relax it while sourcing.
    case $- in *u*) _ros_env_had_u=1; set +u ;; *) _ros_env_had_u=0 ;; esac
    # shellcheck disable=SC1091
    . "$_ros_env_repo/install/setup.bash"
    [ "$_ros_env_had_u" = 1 ] && set -u
    unset _ros_env_had_u
else
    echo "ros_env.sh: $_ros_env_repo/install/setup.bash missing; run tools/build_ros.sh first" >&2
fi

# _ros_env_add VAR DIR [front|back]: add DIR to a colon list once, drop empty entries.
_ros_env_add() {
    local var="$1" dir="$2" where="${3:-front}" old out="" p
    local -a _parts
    old="${!var:-}"
    IFS=: read -r -a _parts <<< "$old"
    for p in "${_parts[@]}"; do
        [ -n "$p" ] && [ "$p" != "$dir" ] && out="${out:+$out:}$p"
    done
    if [ "$where" = front ]; then out="$dir${out:+:$out}"; else out="${out:+$out:}$dir"; fi
    export "$var=$out"
}

_ros_env_add AMENT_PREFIX_PATH "$_ros_env_venv" back
_ros_env_add PATH "$_ros_env_venv/bin" front
# What `ros2 run elbow_motor_program <exe>` would start, by name (no ros2 CLI from PyPI).
if [ -d "$_ros_env_repo/install/elbow_motor_program/lib/elbow_motor_program" ]; then
    _ros_env_add PATH "$_ros_env_repo/install/elbow_motor_program/lib/elbow_motor_program" front
fi
# colcon leaves a trailing ':' (= current directory) on LD_LIBRARY_PATH: clean it.
if [ -d "$_ros_env_repo/install/elbow_motor_program_interfaces/lib" ]; then
    _ros_env_add LD_LIBRARY_PATH "$_ros_env_repo/install/elbow_motor_program_interfaces/lib" front
fi
export VIRTUAL_ENV="$_ros_env_venv"
# Let the next venv Python recompute its library path even if this shell was started
# by a (bootstrapped) Python process.
unset _ROS_WHEELS_BOOTSTRAP_COMPLETE

export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"

unset -f _ros_env_add
unset _ros_env_repo _ros_env_venv
