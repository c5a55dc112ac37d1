"""The whole chain on a real ROS 2 Jazzy installation: planner, plant and recorder, all reading
config/elbow.yaml (the shared model parameters under /**); optionally the stimulation chain.

    ros2 launch elbow_motor_program elbow_chain.launch.py [namespace:=/left_arm] [record:=false]
    ros2 launch elbow_motor_program elbow_chain.launch.py stimulation:=true [armed:=true] \\
        [device:=true [port:=/dev/ttyACM0]] [calibration_file:=my_calibration.yaml]

``stimulation:=true``: the plant's muscles are driven by ``fes_stimulation`` (``spinal_plant``
with ``muscles:=stimulated``: programs reach the limb only as pulses), which stimulates each
program the planner publishes (``publish_lead`` 0.02 s: the plant and ``fes_device`` act at the
stamps); nothing is stimulated before the arm step (``armed:=true``, or
``ros2 service call /fes_stimulation/arm std_srvs/srv/SetBool "{data: true}"``).
``device:=true`` adds ``fes_device`` (ScienceMode 4) on ``port``; without a port, on the P24
emulator (``fes_device_emulator`` on ``emulator_link``): a dry run of the wire. One calibration
for the three (``calibration_file``; empty: the installed example).

Without `launch` (the PyPI wheels have none): `make nodes` or tools/run_nodes.sh starts the same
(``--stimulation``, ``--device``).
"""

import os

from ament_index_python.packages import get_package_prefix, get_package_share_directory
from launch.actions import DeclareLaunchArgument, ExecuteProcess, OpaqueFunction
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "elbow_motor_program"
PARAMETER_FILE = "elbow.yaml"
CALIBRATION_FILE = "fes_calibration.yaml"
#: fes_stimulation sends each pulse this long before its stamp; the stimulated plant and
#: fes_device act at the stamp (README, FES) [s].
PUBLISH_LEAD = 0.02


def _flag(name, context):
    return IfCondition(LaunchConfiguration(name)).evaluate(context)


def _chain(context):
    """The nodes, as the arguments ask."""
    share = get_package_share_directory(PACKAGE)
    parameters = os.path.join(share, "config", PARAMETER_FILE)
    calibration = (LaunchConfiguration("calibration_file").perform(context)
                   or os.path.join(share, "config", CALIBRATION_FILE))
    namespace = LaunchConfiguration("namespace")
    stimulation = _flag("stimulation", context)
    plant = {"muscles": "stimulated", "calibration_file": calibration} if stimulation else {}
    actions = [
        Node(package=PACKAGE, executable="motor_program_server", namespace=namespace,
             parameters=[parameters], output="screen"),
        # named: launch_ros then writes the dict under the node's name, which overrides the
        # node's section of the parameter file (a /** dict would not)
        Node(package=PACKAGE, executable="spinal_plant", name="spinal_plant", namespace=namespace,
             parameters=[parameters, plant], output="screen"),
        Node(package=PACKAGE, executable="motor_program_recorder", namespace=namespace,
             parameters=[parameters], output="screen",
             condition=IfCondition(LaunchConfiguration("record"))),
    ]
    if not stimulation:
        return actions
    actions.append(Node(
        package=PACKAGE, executable="fes_stimulation", name="fes_stimulation", namespace=namespace,
        output="screen",
        parameters=[parameters, {"calibration_file": calibration, "publish_lead": PUBLISH_LEAD,
                                 "armed": _flag("armed", context)}]))
    if not _flag("device", context):
        return actions
    port = LaunchConfiguration("port").perform(context)
    if not port:
        port = LaunchConfiguration("emulator_link").perform(context)
        emulator = os.path.join(get_package_prefix(PACKAGE), "lib", PACKAGE, "fes_device_emulator")
        actions.append(ExecuteProcess(cmd=[emulator, "--link", port], output="screen",
                                      name="fes_device_emulator"))
    actions.append(Node(
        package=PACKAGE, executable="fes_device", name="fes_device", namespace=namespace,
        output="screen",
        parameters=[{"port": port, "calibration_file": calibration}]))
    return actions


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the chain"),
        DeclareLaunchArgument("record", default_value="true", description="start the recorder"),
        DeclareLaunchArgument("stimulation", default_value="false",
                              description="the stimulation chain: fes_stimulation drives the "
                                          "plant's muscles (spinal_plant muscles:=stimulated)"),
        DeclareLaunchArgument("armed", default_value="false",
                              description="start fes_stimulation armed (otherwise its ~/arm)"),
        DeclareLaunchArgument("device", default_value="false",
                              description="with stimulation: fes_device drives a ScienceMode 4 "
                                          "stimulator on port"),
        DeclareLaunchArgument("port", default_value="",
                              description="the stimulator's serial device; empty: the P24 "
                                          "emulator on emulator_link"),
        DeclareLaunchArgument("emulator_link", default_value="/tmp/p24",
                              description="the emulator's port (a symlink to its pseudo-terminal)"),
        DeclareLaunchArgument("calibration_file", default_value="",
                              description="the stimulator's calibration for fes_stimulation, the "
                                          "plant and fes_device (empty: the installed example)"),
        OpaqueFunction(function=_chain),
    ])
