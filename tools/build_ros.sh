#!/usr/bin/env bash
# Build the ROS 2 packages of this repository with colcon, using the ROS 2 Jazzy
# wheels in the venv at $REPO/.venv (see requirements/venv.txt).
#
#   tools/build_ros.sh [extra colcon build args...]
#
# Env: VENV (default $REPO/.venv).  Builds into $REPO/build, $REPO/install, $REPO/log.
# Re-running is incremental (CMake/colcon caches are kept).
set -euo pipefail

REPO="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${VENV:-$REPO/.venv}"
PY="$VENV/bin/python"

if [[ ! -x "$PY" ]]; then
    echo "build_ros.sh: no venv python at $PY (create it: python3 -m venv .venv &&" \
         ".venv/bin/pip install -r requirements/venv.txt -c requirements/constraints.txt)" >&2
    exit 2
fi
if [[ ! -x "$VENV/bin/colcon" ]]; then
    echo "build_ros.sh: colcon missing in $VENV (pip install colcon-common-extensions)" >&2
    exit 2
fi
if [[ ! -d "$VENV/share/rosidl_default_generators" ]]; then
    echo "build_ros.sh: build-time ROS wheels missing in $VENV" \
         "(pip install -r requirements/venv.txt -c requirements/constraints.txt)" >&2
    exit 2
fi

for tool in cmake make c++; do
    if ! command -v "$tool" >/dev/null; then
        echo "build_ros.sh: '$tool' not found (Debian: apt-get install cmake g++ make)" >&2
        exit 2
    fi
done

# The venv is laid out like a ROS install prefix: it is the underlay.
# The own install/ prefixes are deliberately NOT put on the paths: colcon
# finds the workspace packages itself, and stale entries would only confuse CMake.
export VIRTUAL_ENV="$VENV"
export PATH="$VENV/bin:$PATH"
export AMENT_PREFIX_PATH="$VENV"
export CMAKE_PREFIX_PATH="$VENV"
unset COLCON_PREFIX_PATH PYTHONHOME || true
# DDS never leaves loopback, even if something in the build happens to start a node.
export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-42}"
# Keep colcon from reading a user's ~/.colcon/defaults.yaml or mixins.
export COLCON_HOME="$REPO/build/.colcon_home"
mkdir -p "$COLCON_HOME"

cd "$REPO"
exec "$VENV/bin/colcon" \
    --log-base "$REPO/log" \
    build \
    "$@" \
    --paths . msg_defs \
    --build-base "$REPO/build" \
    --install-base "$REPO/install" \
    --event-handlers console_direct- console_cohesion+ summary+ \
    --cmake-args \
        "-DPython3_EXECUTABLE=$PY" \
        "-DPYTHON_EXECUTABLE=$PY" \
        -DBUILD_TESTING=OFF \
        -DCMAKE_BUILD_TYPE=Release
