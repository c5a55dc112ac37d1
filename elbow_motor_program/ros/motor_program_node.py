"""ROS 2 node ``motor_program``: the motor-program planning service and the ``~/execute`` action.

Names are node-relative (a namespace moves them; defaults in the root namespace):

* service ``~/plan`` (elbow_motor_program_interfaces/srv/PlanMovement): the optimal beta(t), N(t)
  and the predicted movement; ``commands``/``prediction`` stay Float64MultiArray;
* ``~/program`` (elbow_motor_program_interfaces/msg/MotorProgram, reliable, transient local):
  programs for execution (``execute`` requests and every program of an ``~/execute`` goal),
  each with its id, its full planned state and its start stamp on the plant clock (the
  joint-state stamps): a receiver refuses a stale one, so a late joiner never executes an old
  program;
* ``~/planned`` (MotorProgram, transient local): every successful plan, for monitors (a late
  joiner gets the last one);
* ``~/joint_trajectory`` (trajectory_msgs/JointTrajectory) and ``~/impedance``
  (ImpedanceTrajectory), reliable, volatile: every movement, replan and stop on ``~/program``,
  same stamp, for exoskeleton controllers (volatile: a controller that joins late never gets an
  old trajectory);
* ``~/heartbeat`` (std_msgs/Header): liveliness for downstream watchdogs;
* ``~/plan/request``, ``~/plan/response``: every call, for recorders;
* action ``~/execute`` (:mod:`elbow_motor_program.ros.execute_action`).

Planning goes through the core's one path
(:class:`~elbow_motor_program.core.planning.service.PlanningService`):
library answer, warm start, solve here or in a pool of solver processes, verification. The
parameters are one table (:data:`SCHEMA`), from which the descriptors, the checks at start and
on change, the README's table and ``config/motor_program.yaml`` come.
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
from std_msgs.msg import Header
from trajectory_msgs.msg import JointTrajectory

from elbow_motor_program_interfaces.msg import ImpedanceTrajectory
from elbow_motor_program_interfaces.msg import MotorProgram as MotorProgramMessage, PlantStatus
from elbow_motor_program_interfaces.srv import PlanMovement

from elbow_motor_program.core import names
from elbow_motor_program.core.errors import ElbowMotorProgramError, InvalidInputError, check_range
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS
from elbow_motor_program.core.outputs.impedance import impedance_schedule
from elbow_motor_program.core.outputs.trajectory import states_of, trajectory_points
from elbow_motor_program.core.planning.library import ProgramLibrary
from elbow_motor_program.core.planning.ocp import MAX_INTERVALS, MIN_INTERVALS
from elbow_motor_program.core.planning.options import SOLVERS, SolverOptions
from elbow_motor_program.core.planning.pool import SolverPool
from elbow_motor_program.core.planning.request import MovementRequest
from elbow_motor_program.core.planning.scaling import warm_up
from elbow_motor_program.core.planning.service import PlanningService, planner_entry
from elbow_motor_program.ros.conversions import (fill_response, impedance_message,
                                                 joint_trajectory_message, program_message)
from elbow_motor_program.ros.execute_action import ExecuteMovementServer
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.measurements import NODE_NAME as MEASUREMENTS_NODE
from elbow_motor_program.ros.parameter_schema import Entry, Schema, model_entries
from elbow_motor_program.ros.parameters import model_parameters_of
from elbow_motor_program.ros.qos import EXECUTION_QOS, PROGRAM_QOS, STATUS_QOS

#: Most solver processes a node may start (the machine's cores are what pays off).
MAX_SOLVER_POOL = 16

SCHEMA = Schema("motor_program", [
    *model_entries(),
    Entry("intervals", 100, "default number of transcription intervals (uniform grid)", "",
          MIN_INTERVALS, MAX_INTERVALS),
    Entry("tolerance", SolverOptions.tolerance, "the solver's convergence tolerance (tol)", "-",
          1e-12, 1e-2),
    Entry("max_iterations", SolverOptions.max_iterations, "the solver's iteration limit", "",
          10, 100000),
    Entry("max_wall_time", SolverOptions.max_wall_time, "IPOPT wall-time limit per solve", "s",
          0.1, 600.0),
    Entry("solver", SolverOptions.solver, "NLP solver", choices=SOLVERS),
    Entry("second_start", SolverOptions.second_start, "a cold plan from rest that leaves "
          "[P0, Pf] by more than this is solved again from a windowed start, the lower J kept "
          "(0: off, the first local optimum)", "rad", 0.0, math.pi),
    Entry("warm_start", False, "warm-start each solve from the last successful program on the "
          "same grid (faster for neighbouring requests; off: every answer is reproducible)"),
    Entry("joint_name", names.JOINT_NAME, "joint the programs move (their joint_name; the "
          "plant's joint_states name)", read_only=True),
    Entry("service_introspection", "off", "Jazzy service introspection of ~/plan on "
          "~/plan/_service_event (for `ros2 service echo`); recorders use ~/plan/request and "
          "~/plan/response (docs/logging.md)", choices=("off", "metadata", "contents"),
          read_only=True),
    Entry("trajectory_point_spacing", 0.0, "spacing of the ~/joint_trajectory and ~/impedance "
          "points; 0 = the program's grid", "s", 0.0, 1.0),
    Entry("heartbeat_rate", 10.0, "rate of ~/heartbeat, the liveliness the stimulation node's "
          "watchdog watches", "Hz", 1.0, 100.0, read_only=True),
    Entry("library", "", "program library file (HDF5, `elbow-motor-program library build`); "
          "empty: none", read_only=True),
    Entry("solver_pool", 0, "solver processes for concurrent requests (0: solve in the node, "
          "serialised)", "", 0, MAX_SOLVER_POOL, read_only=True),
    Entry("execute_ack_timeout", 1.0, "how long an execute=true answer waits for the plant's "
          "report on the program (0: do not wait)", "s", 0.0, 10.0),
    Entry("execute_lead", 0.05, "an execute=true program starts this long after its plan is "
          "ready, on the plant clock (its stamp)", "s", 0.005, 1.0),
])


class MotorProgramNode(Node):
    """Answers PlanMovement requests and ExecuteMovement goals; thin: convert, validate, call."""

    def __init__(self, **node_options):
        super().__init__("motor_program", **node_options)
        values = SCHEMA.declare(self)
        self.add_on_set_parameters_callback(self._validate_parameters)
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
        self._trajectory_publisher = self.create_publisher(
            JointTrajectory, declared("joint_trajectory"), EXECUTION_QOS)
        self._impedance_publisher = self.create_publisher(
            ImpedanceTrajectory, declared("impedance"), EXECUTION_QOS)
        self._heartbeat_publisher = self.create_publisher(Header, declared("heartbeat"), 10)
        self._heartbeat = Header(frame_id=self.get_fully_qualified_name())
        self.create_timer(1.0 / values["heartbeat_rate"], self._beat)
        self._init_execution_reports()
        self.planning = PlanningService(self._load_library(values["library"]),
                                        self._start_pool(values["solver_pool"]))
        self._service = self.create_service(
            PlanMovement, declared("plan_service"), self._serve,
            callback_group=(ReentrantCallbackGroup() if self.planning.pool
                            else MutuallyExclusiveCallbackGroup()))
        self._configure_introspection(values["service_introspection"])
        self.execute_server = ExecuteMovementServer(  # ~/execute: ros/execute_action.py
            self, self._publish_for_execution, self._plan_for_loop,
            lambda: model_parameters_of(self), values["joint_name"])
        # Build the default grid, its reference movement and warm-start solver, and the closed
        # loop's grid (replans, planned stops) up front.
        settings = self.execute_server.settings
        for variant in ("rest", "stop"):
            planner, lock = planner_entry(settings.replan_intervals, self._options())
            with lock:
                planner._solver(False, None, variant)
                planner._solver(True, None, variant)
        try:
            planner, lock = planner_entry(values["intervals"], self._options())
            with lock:
                warm_up(planner, model_parameters_of(self))
        except ElbowMotorProgramError as error:
            self.get_logger().warning(
                f"velocity scaling unavailable with these parameters, requests with duration = 0 "
                f"will be refused until they change: {error}")
        self.get_logger().info(
            f"ready: {self._service.srv_name}, programs on {self._program_publisher.topic_name}")

    def _value(self, name):
        return self.get_parameter(name).value

    def _options(self):
        """The solver options in force (a change of them builds another planner)."""
        return SolverOptions(tolerance=self._value("tolerance"),
                             max_iterations=self._value("max_iterations"),
                             max_wall_time=self._value("max_wall_time"),
                             solver=self._value("solver"),
                             second_start=self._value("second_start"))

    def _configure_introspection(self, state):
        states = {"off": ServiceIntrospectionState.OFF,
                  "metadata": ServiceIntrospectionState.METADATA,
                  "contents": ServiceIntrospectionState.CONTENTS}
        if state != "off":
            self._service.configure_introspection(self.get_clock(), qos_profile_system_default,
                                                  states[state])

    def _validate_parameters(self, parameters):
        """On-set callback: the schema's checks, then the model parameters as a whole."""
        result = SCHEMA.validate(parameters)
        if not result.successful:
            return result
        changes = {p.name: p.value for p in parameters if p.name in PARAMETER_SPECS}
        if changes:
            try:
                model_parameters_of(self, changes)
            except InvalidInputError as error:
                result.successful, result.reason = False, str(error)
        return result

    def _beat(self):
        self._heartbeat.stamp = self.get_clock().now().to_msg()
        self._heartbeat_publisher.publish(self._heartbeat)

    # -- execution outputs ---------------------------------------------------------------------
    def _publish_for_execution(self, message, program=None, purpose="movement"):
        """A program for the plant on ~/program, then (for a planned movement, replan or stop,
        not a hold) its JointTrajectory and ImpedanceTrajectory, same stamp."""
        self._program_publisher.publish(message)
        if program is None or purpose == "hold":
            return
        spacing = self._value("trajectory_point_spacing")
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

    def plant_start_ns(self):
        """The start stamp of a program planned now: the plant clock (the latest joint-state
        stamp; without a plant, the node clock) plus ``execute_lead``."""
        now = self.execute_server.plant_clock_ns()
        if now is None:
            now = self.get_clock().now().nanoseconds
        return now + int(round(self._value("execute_lead") * 1e9))

    # -- the service ---------------------------------------------------------------------------
    def _serve(self, request, response):
        """Publish the request, answer it, publish the response (each publication only while
        a subscriber listens: a recorder or monitor)."""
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
            answer = self._plan(request)
        except InvalidInputError as error:
            response.success, response.message = False, f"Bad request: {error}."
            self.get_logger().warning(f"plan {inputs}: refused: {error}")
            return response
        except Exception as error:  # noqa: BLE001 - the node keeps serving whatever happened
            response.success = False
            response.message = f"Internal error while planning: {type(error).__name__}: {error}"
            self.get_logger().error(f"plan {inputs}: {response.message}")
            return response
        program = answer.program
        fill_response(response, program)
        response.source = answer.source
        if program.success:
            joint = self._value("joint_name")
            self._planned_publisher.publish(program_message(program, joint))
            if request.execute:
                self._execute(program_message(program, joint, self.plant_start_ns()), program,
                              response)
        self.get_logger().info(
            f"plan {inputs}: {'ok' if program.success else 'FAILED'} "
            f"({answer.source}, {program.solver.status}, {program.solver.iterations} it), "
            f"t_f={program.request.duration:.3g} s, J={program.cost:.4g}, "
            f"solve {1000 * program.solver.wall_s:.0f} ms, total "
            f"{1000 * (time.perf_counter() - start):.0f} ms"
            f"{', published' if program.success and request.execute else ''}")
        return response

    def _plan(self, request):
        """The service request as a core request, through the planning service."""
        intervals = request.intervals or self._value("intervals")
        intervals = int(check_range("intervals", intervals, MIN_INTERVALS, MAX_INTERVALS))
        changes = {}
        if request.ri_gain != 0.0:
            spec = PARAMETER_SPECS["r_f"]
            gain = check_range("ri_gain", request.ri_gain, spec.low, spec.high, unit=spec.unit)
            changes = {"r_f": gain, "r_e": gain}
        params = model_parameters_of(self, changes)
        movement = MovementRequest(request.p0, request.pf, request.p_h,
                                   None if request.duration == 0.0 else request.duration,
                                   request.coactivation_ends or "rest",
                                   initial_state=tuple(request.initial_state) or None)
        self.planning.warm_start_last = self._value("warm_start")
        with self._solve_lock if self.planning.pool is None else _NO_LOCK:
            return self.planning.plan(movement, params, intervals, self._options())

    def _plan_for_loop(self, request, params, intervals):
        """The action's plans (first plans, replans, stops): the same planning service, no
        library (they start from measured states)."""
        with self._solve_lock if self.planning.pool is None else _NO_LOCK:
            return self.planning.plan(request, params, intervals, self._options(),
                                      use_library=False).program

    # -- what the plant did with an executed program ------------------------------------------
    def _init_execution_reports(self):
        """The plant's reports on ~/status, in a callback group of their own, so they arrive
        while a request waits for them in the solve group; matched by program id."""
        self._plant_reports = threading.Condition()
        self._reports = collections.deque(maxlen=200)
        self._status_subscription = self.create_subscription(
            PlantStatus, names.relative("plant_status"), self._on_plant_status, STATUS_QOS,
            callback_group=MutuallyExclusiveCallbackGroup())

    def _on_plant_status(self, status):
        if status.event not in (PlantStatus.ACCEPTED, PlantStatus.REFUSED, PlantStatus.NOT_EXECUTED):
            return
        with self._plant_reports:
            self._reports.append(status)
            self._plant_reports.notify_all()

    def _program_executors(self):
        """The subscriptions to the program topic other than the action's own listener
        (:data:`.measurements.NODE_NAME`, in this node's namespace): who may execute it."""
        own = (MEASUREMENTS_NODE, self.get_namespace())
        return [info for info in self.get_subscriptions_info_by_topic(
            self._program_publisher.topic_name) if (info.node_name, info.node_namespace) != own]

    def _execute(self, message, program, response):
        """Publish ``message`` for the plant (with its joint trajectory and impedance schedule)
        and put in ``response`` what the plant did with it: its report naming the program."""
        topic = self._program_publisher.topic_name
        status_topic = self._status_subscription.topic_name
        self._publish_for_execution(message, program)
        timeout = self._value("execute_ack_timeout")
        if not self._program_executors():
            note = f"published on {topic}, which nobody subscribes to: no plant executes it"
        elif self._status_subscription.get_publisher_count() == 0:
            note = f"published on {topic}; no plant reports on {status_topic}: execution unknown"
        elif timeout == 0.0:
            note = f"published on {topic} (not waiting for the plant: execute_ack_timeout = 0)"
        else:
            with self._plant_reports:
                report = self._plant_reports.wait_for(lambda: next(
                    (r for r in self._reports if r.program_id == message.program_id), None),
                    timeout)
            if report is None:
                note = (f"published on {topic}; the plant did not report on it within "
                        f"{timeout:g} s ({status_topic})")
            elif report.event == PlantStatus.REFUSED:
                response.success = False
                response.message = f"The plant refused the program: {report.message}"
                self.get_logger().warning(response.message)
                return
            else:
                note = f"the plant: {report.message}"
        response.message = f"{response.message.rstrip('.')}; {note}"

    # -- program library and solver pool ---------------------------------------------------
    def _load_library(self, path):
        """The ProgramLibrary at ``path`` checked against the parameters in force, or None (no
        path, or refused: the sentence is logged and the node serves cold solves)."""
        if not path:
            return None
        try:
            library = ProgramLibrary(path, model_parameters_of(self), self._value("intervals"))
        except ElbowMotorProgramError as error:
            self.get_logger().error(f"{error}; serving without a library (cold solves)")
            return None
        self.get_logger().info(f"program library {library.describe()}")
        return library

    def _start_pool(self, size):
        if not size:
            return None
        pool = SolverPool(size, self._value("intervals"), self._options(), model_parameters_of(self))
        self.get_logger().info(f"{size} solver processes")
        return pool

    def before_shutdown(self):
        """A running goal ends with a planned stop (or the damped hold) before the node goes."""
        self.execute_server.before_shutdown()

    def destroy_node(self):
        if getattr(self, "execute_server", None) is not None:
            self.execute_server.close()
        if getattr(self, "planning", None) is not None:
            self.planning.close()
        return super().destroy_node()


class _NoLock:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


_NO_LOCK = _NoLock()


def main(args=None):
    """Serve until Ctrl-C, SIGTERM or an external shutdown (solves, goals and a solver pool's
    requests on their own threads)."""
    return run_node(MotorProgramNode, "motor_program", args, threads=4 + (os.cpu_count() or 2),
                    description=__doc__, exit_process=True)


if __name__ == "__main__":
    raise SystemExit(main())

