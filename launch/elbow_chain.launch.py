"""The whole chain on a real ROS 2 Jazzy installation: planner, plant and recorder, all reading
config/elbow.yaml (the shared model parameters under /**).

    ros2 launch elbow_motor_program elbow_chain.launch.py [namespace:=/left_arm] [record:=false]

Without `launch` (the PyPI wheels have none): `make nodes` or tools/run_nodes.sh starts the same.
"""

import os

from ament_index_python.packages import get_package_share_directory
from launch.actions import DeclareLaunchArgument
from launch.conditions import IfCondition
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node

from launch import LaunchDescription

PACKAGE = "elbow_motor_program"
PARAMETER_FILE = "elbow.yaml"


def generate_launch_description():
    parameters = os.path.join(get_package_share_directory(PACKAGE), "config", PARAMETER_FILE)
    namespace = LaunchConfiguration("namespace")
    return LaunchDescription([
        DeclareLaunchArgument("namespace", default_value="", description="namespace of the chain"),
        DeclareLaunchArgument("record", default_value="true", description="start the recorder"),
        Node(package=PACKAGE, executable="motor_program_server", namespace=namespace,
             parameters=[parameters], output="screen"),
        Node(package=PACKAGE, executable="spinal_plant", namespace=namespace,
             parameters=[parameters], output="screen"),
        Node(package=PACKAGE, executable="motor_program_recorder", namespace=namespace,
             parameters=[parameters], output="screen",
             condition=IfCondition(LaunchConfiguration("record"))),
    ])
