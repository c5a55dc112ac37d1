#!/usr/bin/env bash
# Start the chain by hand (what `ros2 launch elbow_motor_program elbow_chain.launch.py` starts):
# motor_program_server, spinal_plant and motor_program_recorder, all reading config/elbow.yaml,
# DDS on loopback. Ctrl-C (or SIGTERM) stops all three; the exit status is the first non-zero
# status of the three.
#   tools/run_nodes.sh [--ros-args ...]   # extra ROS arguments for all three, e.g. -r __ns:=/left_arm
# Env: ROS_DOMAIN_ID (default 42).
set -uo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$REPO/tools/ros_env.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
PARAMS="$REPO/install/elbow_motor_program/share/elbow_motor_program/config/elbow.yaml"
extra=("$@")
[ "${#extra[@]}" -gt 0 ] && [ "${extra[0]}" = --ros-args ] && extra=("${extra[@]:1}")
pids=()
for exe in motor_program_server spinal_plant motor_program_recorder; do
    "$exe" --ros-args --params-file "$PARAMS" "${extra[@]}" &
    pids+=("$!")
done
echo "run_nodes.sh: started (domain $ROS_DOMAIN_ID): ${pids[*]}; Ctrl-C stops them" >&2
stop() { kill -INT "${pids[@]}" 2>/dev/null; }
trap stop INT TERM
status=0
for pid in "${pids[@]}"; do
    # A trapped signal interrupts `wait`: wait again until the child is gone, then collect it.
    while kill -0 "$pid" 2>/dev/null; do wait "$pid"; done
    wait "$pid"; rc=$?
    [ "$status" = 0 ] && status=$rc
done
exit "$status"
