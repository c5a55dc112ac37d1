"""ROS 2 node ``motor_program``: the motor-program planning service.

Names are node-relative (a namespace moves them; defaults in the root namespace):

* service ``~/plan`` (elbow_motor_program_interfaces/srv/PlanMovement): the optimal beta(t), N(t)
  and the predicted movement; ``commands``/``prediction`` stay Float64MultiArray;
* ``~/program`` (elbow_motor_program_interfaces/msg/MotorProgram, reliable, transient local):
  programs requested with ``execute``, stamped (header.stamp zero: execute on arrival), carrying
  the joint name and the hash of the model parameters they were planned with, for the plant;
* ``~/planned`` (MotorProgram): every successful plan, for monitors;
* ``~/joint_trajectory`` (trajectory_msgs/JointTrajectory, reliable, transient local) and
  ``~/impedance`` (elbow_motor_program_interfaces/msg/ImpedanceTrajectory): every program
  published on ``~/program``, for exoskeleton controllers (same stamp; points every
  ``trajectory_point_spacing`` seconds or on the program's grid; see core.trajectory,
  core.impedance);
* ``~/heartbeat`` (std_msgs/Header, ``heartbeat_rate``): liveliness for downstream watchdogs
  (the fes_stimulation node);
* subscription ``spinal_plant/status`` (PlantStatus, the plant of the same namespace): with
  ``execute``, the answer waits (``execute_ack_timeout``, 1 s) for the plant's report on the
  program and says what the plant did: success = false with the plant's reason if it refused the
  program, a note if no plant is there or none answered in time;
* ``~/plan/request``, ``~/plan/response`` (PlanMovement_Request / _Response): every call, for
  recorders; Jazzy's service introspection (``~/plan/_service_event``) is available with the
  parameter ``service_introspection`` but is not what the recorder records (docs/logging.md,
  "Service introspection", has the measured reason).

A request with ``duration = 0`` has its duration chosen by velocity scaling (Sect. 4.4,
:func:`elbow_motor_program.core.planning.service.plan`); the response's ``duration`` is the one chosen.
The reference is planned and the warm-start solver built at start-up. Solves run in a callback
group of their own on a MultiThreadedExecutor, so parameter services stay responsive; solves
are serialised, concurrent callers are answered in turn, unless ``solver_pool`` > 0: then each
solve goes to one of that many solver processes (:mod:`elbow_motor_program.ros.solver_pool`) and
concurrent requests are solved in parallel. Planners are cached per (grid, solver options) in the
core's bounded LRU cache; the warm start is the last successful program.

Program library (parameter ``library``, an HDF5 file of ``elbow-motor-program library build``,
:mod:`elbow_motor_program.core.planning.library`): loaded at start; a file that is missing, truncated, of
another model version, other parameters or another grid is refused with a sentence in the log
and the node serves cold solves. A request matching an entry is answered from it, shifted (and
mirrored), re-verified, without a solve; any other request is solved warm-started from the
nearest entry; duration = 0 picks the duration among the entries. The response's ``source``
says which: "library", "library_warm_start" or "solve".
"""

import collections
import math
import os
import threading
import time

from rclpy.callback_groups import MutuallyExclusiveCallbackGroup, ReentrantCallbackGroup
from rclpy.node import Node
from rclpy.qos import qos_profile_system_default
from rclpy.service_introspection import ServiceIntrospectionState
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult

from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory

from elbow_motor_program_interfaces.msg import ImpedanceTrajectory
from elbow_motor_program_interfaces.msg import MotorProgram as MotorProgramMessage, PlantStatus
from elbow_motor_program_interfaces.srv import PlanMovement

from elbow_motor_program.core import names
from elbow_motor_program.core.errors import ElbowMotorProgramError, InvalidInputError, check_range
from elbow_motor_program.core.planning.library import ProgramLibrary
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS
from elbow_motor_program.core.planning.ocp import MAX_INTERVALS, MIN_INTERVALS
from elbow_motor_program.core.planning.options import SOLVERS, SolverOptions
from elbow_motor_program.core.planning.program import MotorProgram
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.outputs.impedance import impedance_schedule
from elbow_motor_program.core.planning.service import plan, planner_for
from elbow_motor_program.core.planning.scaling import warm_up
from elbow_motor_program.core.outputs.trajectory import states_of, trajectory_points
from elbow_motor_program.ros.conversions import (impedance_message, joint_trajectory_message,
                                                 matrix_to_multiarray, program_message)
from elbow_motor_program.ros.execute_action import ExecuteMovementServer
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.parameters import (check_model_parameter_change, declare_model_parameters,
                                                float_descriptor, integer_descriptor,
                                                model_parameters_of)
from elbow_motor_program.ros.qos import PROGRAM_QOS, STATUS_QOS
from elbow_motor_program.ros.solver_pool import SolverPool

#: Most solver processes a node may start (the machine's cores are what pays off).
MAX_SOLVER_POOL = 16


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
        self.declare_parameter("joint_name", names.JOINT_NAME, ParameterDescriptor(
            description="joint the programs move (their joint_name; the plant's joint_states name)",
            read_only=True))
        introspection = self.declare_parameter("service_introspection", "off", ParameterDescriptor(
            description="Jazzy service introspection of ~/plan on ~/plan/_service_event (for "
                        "`ros2 service echo`): off, metadata or contents. Recorders use "
                        "~/plan/request and ~/plan/response (docs/logging.md)",
            read_only=True)).value
        self._declare_controller_output_parameters()
        library = self.declare_parameter("library", "", ParameterDescriptor(
            description="program library file (HDF5, `elbow-motor-program library build`); "
                        "empty: none", read_only=True)).value
        pool_descriptor = integer_descriptor(
            "solver processes for concurrent requests (0: solve in the node, serialised)", 0,
            MAX_SOLVER_POOL)
        pool_descriptor.read_only = True
        pool_size = self.declare_parameter("solver_pool", 0, pool_descriptor).value
        self.add_on_set_parameters_callback(self._validate_parameters)

        self._last_program = None  # warm start: the last successful program (any grid)
        self._solve_lock = threading.Lock()
        declared = names.declared
        self._program_publisher = self.create_publisher(
            MotorProgramMessage, declared("program"), PROGRAM_QOS)
        self._planned_publisher = self.create_publisher(
            MotorProgramMessage, declared("planned"), PROGRAM_QOS)
        self._request_publisher = self.create_publisher(
            PlanMovement.Request, declared("plan_request"), 10)
        self._response_publisher = self.create_publisher(
            PlanMovement.Response, declared("plan_response"), 10)
        self._create_controller_outputs()
        self._init_execution_reports()
        self._library = self._load_library(library)
        self._pool = self._start_pool(pool_size)
        self._service = self.create_service(
            PlanMovement, declared("plan_service"), self._serve,
            callback_group=ReentrantCallbackGroup() if self._pool else MutuallyExclusiveCallbackGroup())
        self._configure_introspection(introspection)
        self.execute_server = ExecuteMovementServer(  # ~/execute: ros/execute_action.py
            self, self._publish_for_execution, self.plan_movement,
            lambda: model_parameters_of(self), self.get_parameter("joint_name").value)
        # Build the default grid, its reference movement and warm-start solver up front.
        try:
            warm_up(self._planner(self.get_parameter("intervals").value), model_parameters_of(self))
        except ElbowMotorProgramError as error:
            self.get_logger().warning(
                f"velocity scaling unavailable with these parameters, requests with duration = 0 "
                f"will be refused until they change: {error}")
        self.get_logger().info(
            f"ready: {self._service.srv_name}, programs on {self._program_publisher.topic_name}")

    def _configure_introspection(self, state):
        states = {"off": ServiceIntrospectionState.OFF,
                  "metadata": ServiceIntrospectionState.METADATA,
                  "contents": ServiceIntrospectionState.CONTENTS}
        if state not in states:
            raise InvalidInputError(
                f"service_introspection = {state!r} is not one of {', '.join(states)}")
        if state != "off":
            self._service.configure_introspection(self.get_clock(), qos_profile_system_default,
                                                  states[state])

    # -- controller-facing outputs (exoskeletons: JointTrajectory, impedance; FES: heartbeat) ----
    def _declare_controller_output_parameters(self):
        self.declare_parameter("trajectory_point_spacing", 0.0, float_descriptor(
            "spacing of the ~/joint_trajectory and ~/impedance points; 0 = the program's grid",
            "s", 0.0, 1.0))
        descriptor = float_descriptor(
            "rate of ~/heartbeat, the liveliness the stimulation node's watchdog watches", "Hz",
            1.0, 100.0)
        descriptor.read_only = True
        self.declare_parameter("heartbeat_rate", 10.0, descriptor)

    def _create_controller_outputs(self):
        declared = names.declared
        self._trajectory_publisher = self.create_publisher(
            JointTrajectory, declared("joint_trajectory"), PROGRAM_QOS)
        self._impedance_publisher = self.create_publisher(
            ImpedanceTrajectory, declared("impedance"), PROGRAM_QOS)
        self._heartbeat_publisher = self.create_publisher(Header, declared("heartbeat"), 10)
        self._heartbeat = Header(frame_id=self.get_fully_qualified_name())
        self.create_timer(1.0 / self.get_parameter("heartbeat_rate").value, self._beat)

    def _beat(self):
        self._heartbeat.stamp = self.get_clock().now().to_msg()
        self._heartbeat_publisher.publish(self._heartbeat)

    def _publish_for_execution(self, message, program=None):
        """A program for the plant on ~/program, then (when it came from a plan, not a ramp or
        hold of commands) its JointTrajectory and ImpedanceTrajectory, same stamp."""
        self._program_publisher.publish(message)
        if program is not None:
            self._publish_controller_outputs(program, message)

    def _publish_controller_outputs(self, program, message):
        """The executed program as a JointTrajectory and an ImpedanceTrajectory (same stamp)."""
        spacing = self.get_parameter("trajectory_point_spacing").value
        try:
            points = trajectory_points(program.commands(), states_of(program), program.parameters,
                                       spacing or None)
        except InvalidInputError as error:
            self.get_logger().error(f"no joint trajectory for this program: {error}")
            return
        joint = message.joint_name
        self._trajectory_publisher.publish(
            joint_trajectory_message(points, joint, message.header.stamp))
        self._impedance_publisher.publish(impedance_message(
            impedance_schedule(points, program.parameters), joint, message.header.stamp,
            message.model_hash))

    def _validate_parameters(self, parameters):
        """On-set callback: refuse model parameters that do not make a valid ModelParameters
        (the descriptors' ranges are checked by rclpy before)."""
        changes = {p.name: p.value for p in parameters if p.name in PARAMETER_SPECS}
        reason = check_model_parameter_change(self, changes) if changes else None
        solver = next((p.value for p in parameters if p.name == "solver"), SOLVERS[0])
        reason = reason or (None if solver in SOLVERS else f"solver = {solver!r} is not one of {SOLVERS}")
        return SetParametersResult(successful=reason is None, reason=reason or "")

    def _planner(self, intervals):
        """The planner of this grid for the solver options in force, from the core's bounded
        cache (IPOPT options are fixed per solver instance: a change of them builds another)."""
        options = SolverOptions(
            tolerance=self.get_parameter("tolerance").value,
            max_iterations=self.get_parameter("max_iterations").value,
            max_wall_time=self.get_parameter("max_wall_time").value,
            solver=self.get_parameter("solver").value)
        return planner_for(intervals, options)

    def _serve(self, request, response):
        """Publish the request, answer it, publish the response (each publication only while
        a subscriber listens: a recorder or monitor; unheard, they cost a serialisation)."""
        if self._request_publisher.get_subscription_count():
            self._request_publisher.publish(request)
        response = self._handle_plan(request, response)
        if self._response_publisher.get_subscription_count():
            self._response_publisher.publish(response)
        return response

    def _handle_plan(self, request, response):
        start = time.perf_counter()
        inputs = (f"p0={request.p0:.4g} rad, pf={request.pf:.4g} rad, p_h={request.p_h:.3g}, "
                  f"duration={request.duration:.3g} s")
        try:
            program, response.source = self._plan(request)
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
        if program.success and (request.execute or self._planned_publisher.get_subscription_count()):
            message = program_message(program, self.get_parameter("joint_name").value)
            self._planned_publisher.publish(message)
            if request.execute:
                self._execute(program, message, response)
        self.get_logger().info(
            f"plan {inputs}: {'ok' if program.success else 'FAILED'} "
            f"({response.source}, {program.solver.status}, {program.solver.iterations} it), "
            f"t_f={program.request.duration:.3g} s, J={program.cost:.4g}, "
            f"solve {1000 * program.solver.wall_s:.0f} ms, total "
            f"{1000 * (time.perf_counter() - start):.0f} ms"
            f"{', published' if program.success and request.execute else ''}")
        return response

    # -- what the plant did with an executed program ------------------------------------------
    def _init_execution_reports(self):
        """The plant's reports on ~/status, served in a callback group of their own, so they
        arrive while a request waits for them in the solve group."""
        self.declare_parameter("execute_ack_timeout", 1.0, float_descriptor(
            "how long an execute=true answer waits for the plant's report on the program "
            "(0: do not wait)", "s", 0.0, 10.0))
        self._plant_reports = threading.Condition()
        self._plant_status = None  # the plant's report that handled the most programs so far
        self._recent_reports = collections.deque(maxlen=STATUS_QOS.depth)
        self._status_subscription = self.create_subscription(
            PlantStatus, names.relative("plant_status"), self._on_plant_status, STATUS_QOS,
            callback_group=MutuallyExclusiveCallbackGroup())

    def _on_plant_status(self, status):
        with self._plant_reports:
            if self._plant_status is None or _handled(status) > _handled(self._plant_status):
                self._plant_status = status
            self._recent_reports.append(status)
            self._plant_reports.notify_all()

    def _execute(self, program, message, response):
        """Publish ``message`` for the plant, and at once its joint trajectory and impedance
        schedule (so that executors starting on arrival start together), then put in
        ``response`` what the plant did with it: its first report counting one more program
        (executed or refused) than before."""
        topic = self._program_publisher.topic_name
        status_topic = self._status_subscription.topic_name
        with self._plant_reports:
            before = self._plant_status
        self._publish_for_execution(message, program)
        timeout = self.get_parameter("execute_ack_timeout").value
        if self._program_publisher.get_subscription_count() == 0:
            note = f"published on {topic}, which nobody subscribes to: no plant executes it"
        elif self._status_subscription.get_publisher_count() == 0:
            note = f"published on {topic}; no plant reports on {status_topic}: execution unknown"
        elif timeout == 0.0:
            note = f"published on {topic} (not waiting for the plant: execute_ack_timeout = 0)"
        else:
            report = self._plant_report_after(before, timeout)
            if report is None:
                note = (f"published on {topic}; the plant did not report on it within "
                        f"{timeout:g} s ({status_topic})")
            elif report.programs_refused > (before.programs_refused if before else 0):
                response.success = False
                response.message = f"The plant refused the program: {report.message}"
                self.get_logger().warning(response.message)
                return
            else:
                note = f"the plant: {report.message}"
        response.message = f"{response.message.rstrip('.')}; {note}"

    def _plant_report_after(self, before, timeout):
        """The plant's first report handling more programs than ``before`` (the sentence about
        the program, not a later mode change); None on timeout."""
        # No report yet: a plant that has just started, with nothing handled.
        handled = _handled(before) if before is not None else 0

        def newer():
            return next((r for r in self._recent_reports if _handled(r) > handled), None)
        with self._plant_reports:
            return self._plant_reports.wait_for(newer, timeout)

    def _plan(self, request):
        intervals = request.intervals or self.get_parameter("intervals").value
        intervals = int(check_range("intervals", intervals, MIN_INTERVALS, MAX_INTERVALS))
        changes = {}
        if request.ri_gain != 0.0:
            spec = PARAMETER_SPECS["r_f"]
            gain = check_range("ri_gain", request.ri_gain, spec.low, spec.high, unit=spec.unit)
            changes = {"r_f": gain, "r_e": gain}
        params = model_parameters_of(self, changes)
        duration = None if request.duration == 0.0 else request.duration
        initial_state = tuple(request.initial_state) or None
        movement = MovementRequest(request.p0, request.pf, request.p_h, duration,
                                   request.coactivation_ends or "rest",
                                   initial_state=initial_state)
        # Library entries start at rest: a request from a measured state is solved.
        answered = (None if initial_state is not None
                    else self._answer_from_library(movement, params, intervals))
        if answered is not None and answered[2]:
            return answered[:2]
        warm = answered[0] if answered is not None else None
        if warm is None and self.get_parameter("warm_start").value:
            warm = self._last_program
        if warm is not None and warm.intervals != intervals:
            warm = None
        if self._pool is not None:
            program = self._pool.plan(movement, params, intervals, self._planner(intervals).options,
                                      warm)
        else:
            with self._solve_lock:
                program = plan(movement, params, planner=self._planner(intervals), warm_start=warm)
        if program.success:
            self._last_program = program
        return program, "library_warm_start" if answered is not None else "solve"

    # --- program library and solver pool ---------------------------------------------------

    def _load_library(self, path):
        """The ProgramLibrary at ``path`` checked against the parameters in force, or None (no
        path, or refused: the sentence is logged and the node serves cold solves)."""
        if not path:
            return None
        try:
            library = ProgramLibrary(path, model_parameters_of(self),
                                     self.get_parameter("intervals").value)
        except ElbowMotorProgramError as error:
            self.get_logger().error(f"{error}; serving without a library (cold solves)")
            return None
        self.get_logger().info(f"program library {library.describe()}")
        return library

    def _start_pool(self, size):
        if not size:
            return None
        pool = SolverPool(size, self.get_parameter("intervals").value,
                          self._planner(self.get_parameter("intervals").value).options,
                          model_parameters_of(self))
        self.get_logger().info(f"{size} solver processes")
        return pool

    def _answer_from_library(self, movement, params, intervals):
        """(program, source, final): an exact library answer (source "library") or a velocity-
        scaled one (final), or the nearest entry as a warm start (source "library_warm_start",
        not final); None without a library, with other parameters or grid, or nothing near."""
        library = self._library
        if library is None or params != library.params or intervals != library.intervals:
            return None
        request = movement.validated(params, auto_duration=True)
        if request.duration is None:
            if request.pf == request.p0:
                return None
            with self._solve_lock:
                scaled = library.scaled(self._planner(intervals), request)
            if scaled is None:
                nearest = library.nearest(request)
                if nearest is None:
                    return None
                entry = library.entry_program(nearest, MovementRequest(
                    request.p0, request.pf, request.p_h, float(library.durations[nearest[2]])),
                    exact=False, verify=False)
                return entry, "library_warm_start", False
            program, error, solves, compared = scaled
            program.message += (f" Duration {program.request.duration:.3f} s chosen by velocity "
                                f"scaling over {compared} library entries (scaling error "
                                f"{error:.4f}, {solves} solves).")
            return program, "library" if solves == 0 else "library_warm_start", True
        answer = library.answer(request)
        if answer is None:
            return None
        if answer.kind == "library":
            return answer.program, "library", True
        return answer.warm_start, "library_warm_start", False

    def destroy_node(self):
        if getattr(self, "_pool", None) is not None:
            self._pool.close()
        return super().destroy_node()

    def plan_movement(self, movement):
        """Plan a core MovementRequest with the node's parameters and default grid (the action's
        planning; serialised with the service's solves)."""
        with self._solve_lock:
            planner = self._planner(self.get_parameter("intervals").value)
            return plan(movement, model_parameters_of(self), planner=planner)


def _handled(status):
    """How many programs a plant has executed or refused, by its report."""
    return status.programs_executed + status.programs_refused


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
    """Serve until Ctrl-C, SIGTERM or an external shutdown (solves, goals and a solver pool's
    requests on their own threads)."""
    return run_node(MotorProgramNode, "motor_program", args, threads=4 + (os.cpu_count() or 2),
                    description=__doc__, exit_process=True)


if __name__ == "__main__":
    raise SystemExit(main())
