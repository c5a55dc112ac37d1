"""ROS 2 node ``motor_program``: the motor-program planning service.

Service ``/motor_program/plan`` (elbow_motor_program_interfaces/srv/PlanMovement) returns the
optimal beta(t), N(t) and the predicted movement. Programs are published, with a reliable,
transient-local QoS (a late subscriber still gets the last one), on ``/motor_program/program``
when the request asks to ``execute`` them, and every successful plan on
``/motor_program/planned``. Every request is published on ``/motor_program/plan/request`` when
it arrives and its response on ``/motor_program/plan/response`` before it is returned
(PlanMovement_Request / _Response messages, reliable, volatile), so recorders and monitors see
the calls; these are DDS payloads a recorder stores as they are (Jazzy's service introspection
would need them re-serialised with ``serialize_message``, which pads with uninitialised
bytes). Solves run in a callback group of their own on a
MultiThreadedExecutor, so parameter services stay responsive during a solve; solves are
serialised (one IPOPT instance per grid), concurrent callers are answered in turn.

A request with ``duration = 0`` has its duration chosen by velocity scaling (Sect. 4.4 of the
paper, :func:`elbow_motor_program.core.scaling.scaled_duration`): the t_f whose velocity profile,
normalised by eqs. (16)-(17), best superimposes on the reference movement (Fig. 2: 36 deg in
0.22 s at P_h = 1); the response's ``duration`` is the one chosen. The reference is planned and
the warm-start solver built at start-up, so such a request takes 0.3-0.6 s
(``benchmarks/bench_scaling.py``).
"""

import math
import threading
import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from std_msgs.msg import Float64MultiArray

from elbow_motor_program_interfaces.srv import PlanMovement

from elbow_motor_program.core.scaling import scaled_duration, warm_up
from elbow_motor_program.core.errors import ElbowMotorProgramError, InvalidInputError, check_range
from elbow_motor_program.core.parameters import PARAMETER_SPECS
from elbow_motor_program.core.planner import (MAX_INTERVALS, MIN_INTERVALS, MotorProgram,
                      MotorProgramPlanner, MovementRequest, SOLVERS, SolverOptions)
from elbow_motor_program.ros.conversions import matrix_to_multiarray
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.qos import PROGRAM_QOS
from elbow_motor_program.ros.parameters import (check_model_parameter_change, declare_model_parameters,
                             float_descriptor, integer_descriptor, model_parameters_of)
from elbow_motor_program.core.names import (PLAN_REQUEST_TOPIC, PLAN_RESPONSE_TOPIC, PLAN_SERVICE, PLANNED_TOPIC,
                     PROGRAM_TOPIC)

class MotorProgramNode(Node):
    """Answers PlanMovement requests with the core planner; thin: convert, validate, call."""

    def __init__(self, **node_options):
        super().__init__("motor_program", **node_options)
        declare_model_parameters(self)
        self.declare_parameter("intervals", 100, integer_descriptor(
            "default number of transcription intervals (uniform grid)", MIN_INTERVALS, MAX_INTERVALS))
        self.declare_parameter("tolerance", SolverOptions.tolerance, float_descriptor(
            "IPOPT convergence tolerance (tol)", "-", 1e-12, 1e-2))
        self.declare_parameter("max_iterations", SolverOptions.max_iterations, integer_descriptor(
            "IPOPT iteration limit (max_iter)", 10, 100000))
        self.declare_parameter("max_wall_time", SolverOptions.max_wall_time, float_descriptor(
            "IPOPT wall-time limit per solve (max_wall_time)", "s", 0.1, 600.0))
        self.declare_parameter("solver", SolverOptions.solver, ParameterDescriptor(
            description="NLP solver: 'ipopt' or 'fatrop'", additional_constraints="ipopt|fatrop"))
        self.declare_parameter("warm_start", False, ParameterDescriptor(
            description="warm-start each solve from the last successful program on the same grid "
                        "(faster for neighbouring requests; off: every answer is reproducible)"))
        self.add_on_set_parameters_callback(self._validate_parameters)

        self._planners = {}
        self._last_program = {}
        self._solve_lock = threading.Lock()
        self._program_publisher = self.create_publisher(Float64MultiArray, PROGRAM_TOPIC, PROGRAM_QOS)
        self._planned_publisher = self.create_publisher(Float64MultiArray, PLANNED_TOPIC, PROGRAM_QOS)
        self._request_publisher = self.create_publisher(PlanMovement.Request, PLAN_REQUEST_TOPIC, 10)
        self._response_publisher = self.create_publisher(PlanMovement.Response, PLAN_RESPONSE_TOPIC, 10)
        self._service = self.create_service(
            PlanMovement, PLAN_SERVICE, self._serve,
            callback_group=MutuallyExclusiveCallbackGroup())
        # Build the default grid, its reference movement and warm-start solver up front.
        try:
            warm_up(self._planner(self.get_parameter("intervals").value), model_parameters_of(self))
        except ElbowMotorProgramError as error:
            self.get_logger().warning(
                f"velocity scaling unavailable with these parameters, requests with duration = 0 "
                f"will be refused until they change: {error}")
        self.get_logger().info(f"ready: {PLAN_SERVICE}, programs on {PROGRAM_TOPIC}")

    def _validate_parameters(self, parameters):
        """On-set callback: refuse model parameters that do not make a valid ModelParameters
        (the descriptors' ranges are checked by rclpy before)."""
        changes = {p.name: p.value for p in parameters if p.name in PARAMETER_SPECS}
        reason = check_model_parameter_change(self, changes) if changes else None
        solver = next((p.value for p in parameters if p.name == "solver"), SOLVERS[0])
        reason = reason or (None if solver in SOLVERS else f"solver = {solver!r} is not one of {SOLVERS}")
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _planner(self, intervals):
        """The planner of this grid for the solver options in force (IPOPT options are fixed
        per solver instance, so a change of them rebuilds it, and only then). Call with the
        solve lock held or before serving."""
        options = SolverOptions(
            tolerance=self.get_parameter("tolerance").value,
            max_iterations=self.get_parameter("max_iterations").value,
            max_wall_time=self.get_parameter("max_wall_time").value,
            solver=self.get_parameter("solver").value)
        planner = self._planners.get(intervals)
        if planner is None or planner.options != options:
            planner = self._planners[intervals] = MotorProgramPlanner(intervals, options)
        return planner

    def _serve(self, request, response):
        """Publish the request, answer it, publish the response."""
        self._request_publisher.publish(request)
        response = self._handle_plan(request, response)
        self._response_publisher.publish(response)
        return response

    def _handle_plan(self, request, response):
        start = time.perf_counter()
        inputs = (f"p0={request.p0:.4g} rad, pf={request.pf:.4g} rad, p_h={request.p_h:.3g}, "
                  f"duration={request.duration:.3g} s")
        try:
            program = self._plan(request)
        except InvalidInputError as error:
            response.success, response.message = False, f"Bad request: {error}."
            self.get_logger().warning(f"plan {inputs}: refused: {error}")
            return response
        except Exception as error:  # the node keeps serving whatever the planner raised
            response.success = False
            response.message = f"Internal error while planning: {type(error).__name__}: {error}"
            self.get_logger().error(f"plan {inputs}: {response.message}")
            return response
        fill_response(response, program)
        if program.success:
            commands = matrix_to_multiarray(program.commands())
            self._planned_publisher.publish(commands)
            if request.execute:
                self._program_publisher.publish(commands)
        self.get_logger().info(
            f"plan {inputs}: {'ok' if program.success else 'FAILED'} "
            f"({program.solver.status}, {program.solver.iterations} it), "
            f"t_f={program.request.duration:.3g} s, J={program.cost:.4g}, "
            f"solve {1000 * program.solver.wall_s:.0f} ms, total "
            f"{1000 * (time.perf_counter() - start):.0f} ms"
            f"{', published' if program.success and request.execute else ''}")
        return response

    def _plan(self, request):
        intervals = request.intervals or self.get_parameter("intervals").value
        intervals = int(check_range("intervals", intervals, MIN_INTERVALS, MAX_INTERVALS))
        changes = {}
        if request.ri_gain != 0.0:
            spec = PARAMETER_SPECS["r_f"]
            gain = check_range("ri_gain", request.ri_gain, spec.low, spec.high, unit=spec.unit)
            changes = {"r_f": gain, "r_e": gain}
        params = model_parameters_of(self, changes)
        with self._solve_lock:
            planner = self._planner(intervals)
            warm = self._last_program.get(intervals) if self.get_parameter("warm_start").value else None
            if request.duration == 0.0:
                scaled = scaled_duration(planner, request.p0, request.pf, request.p_h, params,
                                         warm_start=warm)
                program = scaled.program
                program.message += (f" Duration {program.request.duration:.3f} s chosen by velocity"
                                    f" scaling (scaling error {scaled.fit.error:.4f},"
                                    f" {scaled.solves} solves).")
            else:
                movement = MovementRequest(request.p0, request.pf, request.p_h, request.duration)
                program = planner.plan(movement, params, warm_start=warm)
            if program.success:
                self._last_program[intervals] = program
        return program


def fill_response(response, program: MotorProgram):
    """Copy a MotorProgram into a PlanMovement response."""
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


def main(args=None):
    """Serve until Ctrl-C, SIGTERM or an external shutdown (solves on a second thread)."""
    return run_node(MotorProgramNode, "motor_program", args, threads=2)


if __name__ == "__main__":
    raise SystemExit(main())
