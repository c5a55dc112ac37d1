"""elbow_motor_program: minimal-effort motor programs for the elbow, as a ROS 2 package.

The subpackages are the table of contents (docs/architecture.md has the rules, and
tests/test_architecture.py enforces them):

* ``core``: model, parameters, planner, verification, velocity scaling, plant (no ROS);
* ``recording``: bags, recovery, decoding, export, offline replay (no ROS);
* ``reproduction``: the paper's features, sweeps, figures, claims and report (no ROS);
* ``ros``: the nodes and their glue;
* ``apps``: the CLI and the demo;
* ``plotting``: figure helpers shared by recording, reproduction and apps (no ROS).

The planner's public API is re-exported here for notebooks.
"""

from elbow_motor_program.core.errors import ElbowMotorProgramError, InvalidInputError
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.ocp import MotorProgramPlanner
from elbow_motor_program.core.planning.options import SolverOptions
from elbow_motor_program.core.planning.program import MotorProgram
from elbow_motor_program.core.planning.request import MovementRequest

__all__ = [
    "ElbowMotorProgramError",
    "InvalidInputError",
    "ModelParameters",
    "MotorProgram",
    "MotorProgramPlanner",
    "MovementRequest",
    "SolverOptions",
]
