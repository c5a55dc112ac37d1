"""Core results -> ROS messages: row-major Float64MultiArray, MotorProgram, Time (reading the
messages back is ROS-free: :mod:`elbow_motor_program.core.arrays`)."""

import array
import math
import uuid

from builtin_interfaces.msg import Duration, Time
import numpy as np
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from elbow_motor_program_interfaces.msg import ImpedanceTrajectory
from elbow_motor_program_interfaces.msg import MotorProgram as MotorProgramMessage

from elbow_motor_program.core.model.dynamics import STATE_NAMES
from elbow_motor_program.core.planning.program import MotorProgram


def matrix_to_multiarray(matrix, labels=("signal", "sample")):
    """A row-major Float64MultiArray of a 2-D array, dims and strides as std_msgs defines them."""
    matrix = np.ascontiguousarray(matrix, dtype=float)
    rows, columns = matrix.shape
    message = Float64MultiArray()
    message.layout.dim = [
        MultiArrayDimension(label=labels[0], size=rows, stride=rows * columns),
        MultiArrayDimension(label=labels[1], size=columns, stride=columns),
    ]
    message.layout.data_offset = 0
    # array('d') is taken as is; a list is checked item by item (measured: 0.13 -> 0.03 ms)
    message.data = array.array("d", matrix.tobytes())
    return message


def new_program_id():
    """A unique program id (32 hex digits)."""
    return uuid.uuid4().hex


def program_message(program, joint_name, stamp_ns=0, program_id=None,
                    purpose=MotorProgramMessage.MOVEMENT):
    """A MotorProgram message of a core MotorProgram (its full planned state), t = 0 to be
    executed at ``stamp_ns`` (plant clock, ns)."""
    message = commands_message(program.commands(), joint_name, stamp_ns,
                               np.vstack([getattr(program, name) for name in STATE_NAMES]),
                               program_id, purpose)
    message.cost = float(program.cost)
    message.model_hash = program.parameters.digest()
    return message


def commands_message(commands, joint_name, stamp_ns=0, states=None, program_id=None,
                     purpose=MotorProgramMessage.MOVEMENT):
    """A MotorProgram message of a 3 x K command array (rows t [s], beta [rad], N [-]) and the
    6 x K states planned or predicted for it (None: none), t = 0 at ``stamp_ns`` (plant clock,
    ns): for controllers that make their own."""
    t, beta, n = np.asarray(commands, dtype=float)
    message = MotorProgramMessage(joint_name=joint_name, t=t, beta=beta, n=n, purpose=purpose,
                                  program_id=program_id or new_program_id())
    if states is not None:
        for name, row in zip(STATE_NAMES, np.asarray(states, dtype=float)):
            setattr(message, name, row)
    message.header.stamp = time_message(stamp_ns)
    return message


def time_message(nanoseconds):
    """A builtin_interfaces/Time of a node-clock time in ns."""
    seconds, nanoseconds = divmod(int(nanoseconds), 1_000_000_000)
    return Time(sec=seconds, nanosec=nanoseconds)


def duration_message(seconds):
    """A builtin_interfaces/Duration of ``seconds`` >= 0 (rounded to the ns)."""
    sec, nanosec = divmod(int(round(float(seconds) * 1e9)), 1_000_000_000)
    return Duration(sec=sec, nanosec=nanosec)


def joint_trajectory_message(points, joint_name, stamp):
    """A trajectory_msgs/JointTrajectory of core.trajectory.TrajectoryPoints, header.stamp =
    ``stamp`` (a builtin_interfaces/Time: the program's start)."""
    message = JointTrajectory(joint_names=[joint_name])
    message.header.stamp = stamp
    message.points = [
        JointTrajectoryPoint(positions=[float(theta)], velocities=[float(theta_dot)],
                             accelerations=[float(theta_ddot)], effort=[float(effort)],
                             time_from_start=duration_message(time))
        for time, theta, theta_dot, theta_ddot, effort in zip(
            points.time, points.theta, points.theta_dot, points.theta_ddot, points.effort)]
    return message


def impedance_message(schedule, joint_name, stamp, model_hash=""):
    """An ImpedanceTrajectory of a core.impedance.ImpedanceSchedule."""
    message = ImpedanceTrajectory(
        joint_name=joint_name, equilibrium=np.asarray(schedule.equilibrium, dtype=float),
        stiffness=np.asarray(schedule.stiffness, dtype=float),
        damping=np.asarray(schedule.damping, dtype=float),
        feedforward_torque=np.asarray(schedule.feedforward_torque, dtype=float),
        inertia=float(schedule.inertia), model_hash=model_hash)
    message.header.stamp = stamp
    message.time_from_start = [duration_message(t) for t in schedule.time]
    return message


def fill_response(response, program):
    """Copy a core MotorProgram into a PlanMovement response."""
    response.success = program.success
    response.message = program.message
    response.duration = program.request.duration
    response.cost = float(program.cost)
    response.commands = matrix_to_multiarray(program.commands())
    response.prediction = matrix_to_multiarray(program.prediction())
    response.prediction_names = list(MotorProgram.PREDICTION_NAMES)
    response.solver_status = program.solver.status
    response.iterations = program.solver.iterations
    response.solve_time = program.solver.wall_s
    response.final_error = math.radians(program.verification.final_error_deg)
    response.max_deviation = math.radians(program.verification.max_deviation_deg)
    response.active_bounds = list(program.solver.active_bounds)
    return response
