"""elbow_motor_program: minimal-effort motor programs for the elbow (ROS-free core).

The core (model, planner, plant simulator, analysis, logging) never imports rclpy; the ROS nodes
live in the ``*_node`` modules.
"""

from .errors import ElbowMotorProgramError, InvalidInputError
from .parameters import ModelParameters
from .planner import MotorProgram, MotorProgramPlanner, MovementRequest, SolverOptions

__all__ = [
    "ElbowMotorProgramError",
    "InvalidInputError",
    "ModelParameters",
    "MotorProgram",
    "MotorProgramPlanner",
    "MovementRequest",
    "SolverOptions",
]
