"""The ``~/execute`` action (elbow_motor_program_interfaces/action/ExecuteMovement) of the
``motor_program`` node: execution from the measured state with feedback, cancel and optional
closed-loop replanning. The decisions are the core's (:mod:`elbow_motor_program.core.execution.closed_loop`);
this module only converts messages and keeps time on the plant's clock.

* Measurements: ``joint_states`` (theta, theta_dot, the plant clock from their stamps),
  ``spinal_plant/state`` (beta, N, c, K_f, K_e: the activations a_i = K_i / kappa_i),
  ``spinal_plant/status`` (when each program really started), all relative to the namespace.
* Goals are validated in the goal callback (target in the joint range, 0 < p_h <= 1, duration,
  tolerance, a plant that publishes) and rejected with a reason: the action protocol only tells
  the client "not accepted", so the reason is logged (warning) and published on
  ``~/execute/rejected`` (elbow_motor_program_interfaces/msg/GoalRejection, the goal's fields
  echoed). A client that wants the reason subscribes there (or plans the same movement with
  ``~/plan``, whose answer carries the same sentence).
* A new goal preempts the running one (aborted, "preempted"); its program is spliced into the
  running one without a jump. Cancel: a ramp to a hold at the current posture (no step in beta or
  N), then the goal ends as cancelled once the hold is reached.
* Feedback every measurement, at most every :data:`FEEDBACK_PERIOD` of wall time and at least
  at 20 Hz while measurements arrive.
"""

import math
import threading
import time


from elbow_motor_program_interfaces.action import ExecuteMovement
from elbow_motor_program_interfaces.msg import GoalRejection, PlantStatus
from elbow_motor_program_interfaces.msg import MotorProgram as MotorProgramMessage
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from elbow_motor_program.core import names
from elbow_motor_program.core.execution.closed_loop import (
    PHASES,
    ClosedLoopExecutor,
    ClosedLoopSettings,
    CommandTrack,
    Goal,
    measured_state,
)
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.names import STATE_LAYOUT
from elbow_motor_program.core.outputs.trajectory import program_states
from elbow_motor_program.ros.conversions import commands_message, program_message, time_message
from elbow_motor_program.ros.qos import STATUS_QOS

ACTION_NAME = "~/execute"
REJECTED_TOPIC = "~/execute/rejected"
#: Feedback at least this often while measurements arrive [s of wall time] (25 Hz).
FEEDBACK_PERIOD = 0.04
#: A goal is aborted when no joint state arrived for this long [s of wall time].
MEASUREMENT_TIMEOUT = 5.0
#: Longest wait for the hold after a cancel [s of wall time].
CANCEL_TIMEOUT = 10.0


class ExecuteMovementServer:
    """The action server, composed into a node: ``publish(message, program)`` hands a
    MotorProgram message to the plant (``program``: the core MotorProgram it was made of, None for
    a ramp or hold of commands), ``plan(request)`` plans (serialised with the node's other solves),
    ``parameters()`` gives the planner's model parameters."""

    def __init__(self, node, publish, plan, parameters, joint_name, settings=None):
        self.node, self._publish, self._plan, self._parameters = node, publish, plan, parameters
        self.joint_name, self.settings = joint_name, settings or ClosedLoopSettings()
        self._logger = node.get_logger()
        self._condition = threading.Condition()
        self._joint = None  # (stamp ns, theta, theta_dot)
        self._state = None  # the plant's ~/state row
        self._origin_ns = None  # plant-clock ns of t = 0 of the float times used here
        self._track = None
        self._ours = {}  # program stamp ns -> start [s] of the programs this server sent
        self._foreign = 0  # programs started by someone else
        self._run_lock = threading.Lock()
        self._running = None  # the running goal's stop event
        self._lead = None  # carried over from goal to goal
        group = ReentrantCallbackGroup()
        node.create_subscription(JointState, names.relative("joint_states"), self._on_joint, 10,
                                 callback_group=group)
        node.create_subscription(Float64MultiArray, names.relative("plant_state"), self._on_state,
                                 10, callback_group=group)
        node.create_subscription(PlantStatus, names.relative("plant_status"), self._on_status,
                                 STATUS_QOS, callback_group=group)
        self._rejections = node.create_publisher(GoalRejection, REJECTED_TOPIC, 10)
        self.server = ActionServer(
            node, ExecuteMovement, ACTION_NAME, execute_callback=self._execute,
            goal_callback=self._on_goal, handle_accepted_callback=self._on_accepted,
            cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=group)

    # -- measurements --------------------------------------------------------------------------
    def _on_joint(self, message):
        if self.joint_name not in message.name:
            return
        index = message.name.index(self.joint_name)
        stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
        with self._condition:
            if self._origin_ns is None:
                self._origin_ns = stamp
            self._joint = (stamp, message.position[index], message.velocity[index])
            self._condition.notify_all()

    def _on_state(self, message):
        if len(message.data) == len(STATE_LAYOUT):
            with self._condition:
                self._state = dict(zip(STATE_LAYOUT, message.data))

    def _on_status(self, message):
        if message.mode not in (PlantStatus.EXECUTING, PlantStatus.WAITING) or \
                not message.message.startswith("executing"):
            return
        stamp = message.program_stamp.sec * 1_000_000_000 + message.program_stamp.nanosec
        start = message.start_stamp.sec * 1_000_000_000 + message.start_stamp.nanosec
        with self._condition:
            if stamp not in self._ours:
                self._foreign += 1
                self._track = None  # unknown commands: rebuilt from the next measurement
                return
            if start and start != stamp and self._track is not None:
                self._track.moved(self._ours[stamp], self._seconds(start))
                self._logger.warning(f"a program started {(start - stamp) * 1e-9:.3f} s late "
                                     "(it arrived after its stamp)")

    def _seconds(self, stamp_ns):
        return (stamp_ns - self._origin_ns) * 1e-9

    def _now(self):
        with self._condition:
            return self._seconds(self._joint[0])

    def _measure(self, params):
        """(plant time [s], planner state) of the latest measurement; call with the lock."""
        stamp, theta, theta_dot = self._joint
        t = self._seconds(stamp)
        state = self._state or {"beta": theta, "N": params.c_rest, "c": params.c_rest,
                                "K_f": 0.5 * params.c_rest * params.kappa_f,
                                "K_e": 0.5 * params.c_rest * params.kappa_e}
        if self._track is None:
            self._track = CommandTrack(state["beta"], state["N"], params.c_rest)
        beta = self._track.command_at(t)[0]
        return t, measured_state(theta, theta_dot, beta, state["K_f"], state["K_e"], state["c"],
                                 params)

    def _send(self, start, commands, program, state=None):
        stamp_ns = self._origin_ns + round(start * 1e9)
        if program is not None:
            message = program_message(program, self.joint_name, stamp_ns)
        else:  # a ramp or hold, with the states predicted from its start
            states = (program_states(commands, self._parameters(), initial_state=state)
                      if state is not None else None)
            message = commands_message(commands, self.joint_name, stamp_ns, states,
                                       purpose=MotorProgramMessage.HOLD)
        with self._condition:
            self._ours[stamp_ns] = start
            if len(self._ours) > 1000:
                self._ours = dict(list(self._ours.items())[-500:])
        self._publish(message, program)

    # -- goals ---------------------------------------------------------------------------------
    def _on_goal(self, request):
        goal = Goal(request.pf, request.p_h, request.duration or None, request.replan,
                    request.tolerance)
        try:
            goal.validated(self._parameters())
            with self._condition:
                if self._joint is None:
                    raise InvalidInputError(
                        f"no joint state from the plant on {names.relative('joint_states')} yet: "
                        "nothing to plan from")
        except InvalidInputError as error:
            reason = str(error)
            self._logger.warning(f"execute goal rejected: {reason}")
            self._rejections.publish(GoalRejection(
                stamp=time_message(self.node.get_clock().now().nanoseconds), pf=request.pf,
                p_h=request.p_h, duration=request.duration, replan=request.replan,
                tolerance=request.tolerance, reason=reason))
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    def _on_accepted(self, goal_handle):
        running = self._running
        if running is not None:
            running.set()  # preempt: the running goal ends as aborted
        goal_handle.execute()

    def _execute(self, goal_handle):
        stop = threading.Event()
        previous, self._running = self._running, stop
        if previous is not None:
            previous.set()
        with self._run_lock:
            if stop.is_set():  # preempted before it started
                goal_handle.abort()
                return _result(False, math.nan, 0, math.nan, "preempted by a newer goal")
            try:
                return self._run(goal_handle, stop)
            finally:
                if self._running is stop:
                    self._running = None

    def _run(self, goal_handle, stop):
        request = goal_handle.request
        params = self._parameters()
        goal = Goal(request.pf, request.p_h, request.duration or None, request.replan,
                    request.tolerance).validated(params)
        with self._condition:
            t, x = self._measure(params)
            track, foreign = self._track, self._foreign
        executor = ClosedLoopExecutor(goal, params, track, self._plan, self._now, self._send,
                                      self.settings, log=self._logger.info, lead=self._lead)
        feedback = ExecuteMovement.Feedback(phase=ExecuteMovement.Feedback.PLANNING, theta=x[0])
        goal_handle.publish_feedback(feedback)
        outcome = executor.start(t, x)
        last_feedback, last_seen = 0.0, time.monotonic()
        stamp = None
        while outcome is None:
            with self._condition:
                self._condition.wait_for(lambda seen=stamp: self._joint[0] != seen,
                                         timeout=FEEDBACK_PERIOD)
                fresh = self._joint[0] != stamp
                stamp = self._joint[0]
                t, x = self._measure(params)
                taken_over = self._foreign != foreign
            now = time.monotonic()
            if fresh:
                last_seen = now
            if goal_handle.is_cancel_requested:
                return self._cancel(goal_handle, executor, t, x)
            if stop.is_set():
                goal_handle.abort()
                return self._end(executor, x, "preempted by a newer goal")
            if taken_over:
                goal_handle.abort()
                return self._end(executor, x, "another program took over the plant")
            if now - last_seen > MEASUREMENT_TIMEOUT:
                goal_handle.abort()
                return self._end(executor, x, f"no joint state for {MEASUREMENT_TIMEOUT:g} s")
            if fresh:
                outcome = executor.update(t, x)
            if now - last_feedback >= FEEDBACK_PERIOD or outcome is not None:
                last_feedback = now
                goal_handle.publish_feedback(_feedback(executor.report(t, x[0])))
        self._lead = executor.lead
        (goal_handle.succeed if outcome.success else goal_handle.abort)()
        self._logger.info(f"execute goal {'succeeded' if outcome.success else 'failed'}: "
                          f"{outcome.message}")
        return _result(outcome.success, outcome.final_error, outcome.replans, outcome.cost,
                       outcome.message)

    def _cancel(self, goal_handle, executor, t, x):
        hold = executor.cancel(t, x)
        deadline = time.monotonic() + CANCEL_TIMEOUT
        with self._condition:
            self._condition.wait_for(lambda: self._seconds(self._joint[0]) >= hold,
                                     timeout=max(deadline - time.monotonic(), 0.0))
            t, x = self._measure(executor.params)
        goal_handle.publish_feedback(_feedback(executor.report(t, x[0])))
        goal_handle.canceled()
        return self._end(executor, x, f"cancelled: holding at {math.degrees(x[0]):.1f} deg")

    def _end(self, executor, x, message):
        self._lead = executor.lead
        self._logger.info(f"execute goal ended: {message}")
        return _result(False, abs(float(x[0]) - executor.goal.pf), executor.replans,
                       executor.cost, message)


def _feedback(report):
    return ExecuteMovement.Feedback(
        phase=PHASES.index(report.phase), elapsed=report.elapsed, theta=report.theta,
        planned_theta=report.planned_theta, error=report.error, replans=report.replans,
        event=report.event)


def _result(success, final_error, replans, cost, message):
    return ExecuteMovement.Result(success=bool(success), final_error=float(final_error),
                                  replans=int(replans), cost=float(cost), message=message)
