#!/usr/bin/env bash
# Start the chain by hand (what `ros2 launch elbow_motor_program elbow_chain.launch.py` starts):
# motor_program_server, spinal_plant and motor_program_recorder, all reading config/elbow.yaml,
# DDS on loopback. Ctrl-C (or SIGTERM) stops them all; the exit status is the first non-zero
# status among them.
#   tools/run_nodes.sh [--stimulation [--armed] [--device [--port DEV]]] [--ros-args ...]
#     --ros-args ...: extra ROS arguments for every node, e.g. -r __ns:=/left_arm
#     --stimulation:  the stimulation chain (the launch file's stimulation:=true): spinal_plant
#                     with muscles:=stimulated, driven by fes_stimulation (publish_lead 0.02 s);
#                     --armed starts it armed (otherwise: its ~/arm service)
#     --device:       and fes_device (ScienceMode 4) on --port, or without one on the P24
#                     emulator (fes_device_emulator --link $EMULATOR_LINK, default /tmp/p24)
# Env: ROS_DOMAIN_ID (default 42), CALIBRATION_FILE (default: the installed example).
set -uo pipefail
REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
# shellcheck disable=SC1091
source "$REPO/tools/ros_env.sh"
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
SHARE="$REPO/install/elbow_motor_program/share/elbow_motor_program/config"
PARAMS="$SHARE/elbow.yaml"
CALIBRATION="${CALIBRATION_FILE:-$SHARE/fes_calibration.yaml}"
stimulation=0 armed=false device=0 port=""
while [ "$#" -gt 0 ] && [ "$1" != --ros-args ]; do
    case "$1" in
        --stimulation) stimulation=1 ;;
        --armed) armed=true ;;
        --device) device=1 ;;
        --port) port="${2:?--port needs a device}"; shift ;;
        *) echo "run_nodes.sh: unknown option $1 (see the comment at the top)" >&2; exit 2 ;;
    esac
    shift
done
extra=("$@")
[ "${#extra[@]}" -gt 0 ] && extra=("${extra[@]:1}")
pids=()
start() { "$@" & pids+=("$!"); }
plant=()
if [ "$stimulation" = 1 ]; then
    plant=(-p muscles:=stimulated -p "calibration_file:=$CALIBRATION")
fi
start motor_program_server --ros-args --params-file "$PARAMS" "${extra[@]}"
start spinal_plant --ros-args --params-file "$PARAMS" "${plant[@]}" "${extra[@]}"
start motor_program_recorder --ros-args --params-file "$PARAMS" "${extra[@]}"
if [ "$stimulation" = 1 ]; then
    start fes_stimulation --ros-args --params-file "$PARAMS" -p "calibration_file:=$CALIBRATION" \
        -p publish_lead:=0.02 -p "armed:=$armed" "${extra[@]}"
    if [ "$device" = 1 ]; then
        if [ -z "$port" ]; then
            port="${EMULATOR_LINK:-/tmp/p24}"
            start fes_device_emulator --link "$port"
        fi
        start fes_device --ros-args -p "port:=$port" -p "calibration_file:=$CALIBRATION" \
            "${extra[@]}"
    fi
fi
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
