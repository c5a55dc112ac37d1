"""The ``~/execute`` action (elbow_motor_program_interfaces/action/ExecuteMovement) of the
``motor_program`` node: execution from the measured state with feedback, a planned stop on
cancel and optional closed-loop replanning. The decisions are the core's
(:class:`~elbow_motor_program.core.execution.closed_loop.Supervisor`); this module converts
messages and keeps time on the plant's clock (the joint-state stamps).

* Measurements (``joint_states``; the plant's ``~/state`` for the commanded beta and c when a
  goal starts from rest; ``spinal_plant/status`` for refusals and programs of others) come in
  through :class:`~elbow_motor_program.ros.measurements.PlantMeasurements`, a hidden node with
  an executor of its own; one thread, the loop, feeds them to the supervisor in order and runs
  its plans, so the node's executor never sees the 200 Hz topics.
* Goals are validated in the goal callback and rejected with a reason on
  ``~/execute/rejected`` (GoalRejection, the goal's fields echoed). A new goal preempts the
  running one (aborted, "preempted"), its program spliced in without a jump. Cancel: a planned
  stop, the result when the limb is at rest (canceled, with where). Feedback at
  :data:`FEEDBACK_RATE`. After a goal the damped hold goes on until the next goal or until a
  program of another source (a ``~/plan`` call with ``execute``) takes over.
* Stopping the node stops a running goal first (a planned stop is sent, or the damped hold).
"""

import math
import threading
import time

from elbow_motor_program_interfaces.action import ExecuteMovement
from elbow_motor_program_interfaces.msg import (GoalRejection, ParameterEstimate, PlantStatus,
                                               StimulationStatus)
from elbow_motor_program_interfaces.msg import MotorProgram as MotorProgramMessage
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.callback_groups import ReentrantCallbackGroup

from elbow_motor_program.core import names
from elbow_motor_program.core.arrays import program_commands
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.execution.commands import CommandProgram
from elbow_motor_program.core.execution.closed_loop import (PHASES, ClosedLoopSettings, Goal,
                                                            Supervisor)
from elbow_motor_program.core.execution.estimation import ESTIMATED
from elbow_motor_program.ros.conversions import commands_message, new_program_id, time_message
from elbow_motor_program.ros.measurements import PlantMeasurements

#: Feedback this often while a goal runs [Hz of wall time].
FEEDBACK_RATE = 30.0
#: While no goal runs and the hold is dormant the loop looks at the latest measurement this
#: often [s of wall time] (it wakes at once for a goal); while something runs, every
#: LOOP_PERIOD (the plant publishes every 5 ms).
IDLE_PERIOD = 0.02
LOOP_PERIOD = 0.002
#: How often the loop looks whether a running goal's caller is still in the graph [s].
CALLER_CHECK_PERIOD = 0.1
#: A goal is aborted when no joint state arrived for this long [s of wall time].
MEASUREMENT_TIMEOUT = 2.0
PURPOSE = {"movement": MotorProgramMessage.MOVEMENT, "replan": MotorProgramMessage.REPLAN,
           "stop": MotorProgramMessage.STOP, "hold": MotorProgramMessage.HOLD}
STATUS = {"succeeded": "succeed", "aborted": "abort", "canceled": "canceled"}


class _GoalRun:
    """A goal handed to the loop: its handle, validated goal, outcome when it ends."""

    def __init__(self, handle, goal):
        self.handle, self.goal = handle, goal
        self.outcome = None
        self.done = threading.Event()
        self.cancel_sent = False


class ExecuteMovementServer:
    """The action server, composed into a node: ``publish(message, program, purpose)`` hands a
    MotorProgram message to the plant (``program`` the core MotorProgram it came from, None for
    a hold), ``plan(request, params, intervals)`` plans through the node's planning service,
    ``parameters()`` gives the planner's nominal model."""

    def __init__(self, node, publish, plan, parameters, joint_name, settings=None, step=0.001):
        self.node, self._publish, self._plan, self._parameters = node, publish, plan, parameters
        self.joint_name, self.settings = joint_name, settings or ClosedLoopSettings()
        self._step = step
        self._logger = node.get_logger()
        self.measurements = PlantMeasurements(node.context, node.get_namespace(), joint_name)
        self._origin_ns = None  # plant-clock ns of t = 0 of the float times used here
        self._t = None  # plant time of the last measurement fed to the supervisor
        self._last_seen = time.monotonic()
        self._supervisor = None
        self._ids = {}  # program ids the loop sent (kept bounded)
        self._lock = threading.Lock()  # guards _pending and _run
        self._pending = []  # goal runs and stop requests for the loop
        self._run = None  # the goal running
        self._stopping = threading.Event()
        self._wake = threading.Event()
        self._backlog = []  # measurements taken while planning, not yet processed
        self._rejections = node.create_publisher(GoalRejection, names.declared("execute_rejected"),
                                                 10)
        group = ReentrantCallbackGroup()
        self.server = ActionServer(
            node, ExecuteMovement, names.declared("execute"), execute_callback=self._execute,
            goal_callback=self._on_goal, handle_accepted_callback=lambda handle: handle.execute(),
            cancel_callback=lambda _: CancelResponse.ACCEPT, callback_group=group)
        # every action client has a client of this service
        self._result_service = (node.resolve_service_name(names.declared("execute"))
                                + "/_action/get_result")
        self._last_caller_check = 0.0
        self._loop = threading.Thread(target=self._run_loop, daemon=True, name="execute loop")
        self._loop.start()

    # -- the plant clock -----------------------------------------------------------------------
    def _seconds(self, stamp_ns):
        return (stamp_ns - self._origin_ns) * 1e-9

    def _now(self):
        """Plant time now: the latest joint-state stamp (it advances while the loop plans: what
        arrived meanwhile is taken into the backlog the loop processes next)."""
        self._backlog.extend(self.measurements.take())
        stamp = self.measurements.plant_ns
        return self._seconds(stamp) if stamp is not None and self._origin_ns is not None else 0.0

    def plant_clock_ns(self):
        """The plant clock now [ns] (None before any joint state): see
        :meth:`PlantMeasurements.clock_ns`."""
        return self.measurements.clock_ns()

    # -- what the loop sends -------------------------------------------------------------------
    def _send(self, program, states, purpose, motor_program):
        stamp_ns = self._origin_ns + round(program.start * 1e9)
        message = commands_message(
            [program.times, program.beta, [*program.n, program.n[-1]]], self.joint_name, stamp_ns,
            states, program.program_id, PURPOSE[purpose])
        params = self._parameters()
        message.model_hash = params.digest()
        message.supersedes = program.supersedes or ""
        if motor_program is not None:
            message.cost = float(motor_program.cost)
        self._ids[program.program_id] = purpose
        if len(self._ids) > 5000:
            self._ids = dict(list(self._ids.items())[-2500:])
        self._publish(message, motor_program, purpose)

    # -- goals ---------------------------------------------------------------------------------
    def _on_goal(self, request):
        goal = Goal(request.pf, request.p_h, request.duration or None, request.replan,
                    request.tolerance)
        try:
            goal.validated(self._parameters())
            if self.measurements.plant_ns is None:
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

    def _execute(self, handle):
        request = handle.request
        run = _GoalRun(handle, Goal(request.pf, request.p_h, request.duration or None,
                                    request.replan, request.tolerance).validated(self._parameters()))
        with self._lock:
            self._pending.append(("goal", run))
        self._wake.set()
        period = 1.0 / FEEDBACK_RATE
        while not run.done.wait(period):
            if handle.is_cancel_requested and not run.cancel_sent:
                run.cancel_sent = True
                with self._lock:
                    self._pending.append(("cancel", run))
            report = self._report(run)
            if report is not None:
                handle.publish_feedback(report)
            if not self.node.context.ok():
                break
        outcome = run.outcome
        if outcome is None:  # the node stops
            handle.abort()
            return _result(False, math.nan, math.nan, 0, math.nan, "the node stopped", None)
        status = outcome.status
        if status == "canceled" and not handle.is_cancel_requested:
            status = "aborted"
        getattr(handle, STATUS[status])()
        self._logger.info(f"execute goal {status}: {outcome.message}")
        return _result(outcome.success, outcome.final_error, outcome.final_theta, outcome.replans,
                       outcome.cost, outcome.message, outcome.estimate)

    def _report(self, run):
        supervisor = self._supervisor
        if supervisor is None or self._t is None or self._run is not run:
            return None
        report = supervisor.report(self._t)
        if report is None:
            return None
        return ExecuteMovement.Feedback(
            phase=PHASES.index(report.phase), elapsed=report.elapsed, theta=report.theta,
            planned_theta=report.planned_theta, error=report.error, replans=report.replans,
            event=report.event, estimate=_estimate_message(report.estimate))

    # -- the loop ------------------------------------------------------------------------------
    def _idle(self):
        return self._supervisor is not None and self._supervisor.idle and self._run is None

    def _run_loop(self):
        while not self._stopping.is_set():
            # a goal or a stop wakes the loop at once (_wake); measurements are taken, not
            # called back: every LOOP_PERIOD while something runs, IDLE_PERIOD otherwise
            self._wake.wait(IDLE_PERIOD if self._idle() else LOOP_PERIOD)
            self._wake.clear()
            try:
                self._step_loop()
            except Exception as error:  # noqa: BLE001 - the loop must go on; the goal ends
                self._logger.error(f"execute loop: {type(error).__name__}: {error}")
                self._end_run(None, f"internal error: {type(error).__name__}: {error}")

    def _ensure_supervisor(self, stamp_ns):
        if self._origin_ns is None:
            self._origin_ns = stamp_ns
        if self._supervisor is None:
            self._supervisor = Supervisor(self._parameters(), self._plan, self._now, self._send,
                                          self.settings, self._logger.info, new_program_id,
                                          self._step)

    def _step_loop(self):
        items, self._backlog = self._backlog + self.measurements.take(latest_only=self._idle()), []
        measured = False
        for kind, item in items:
            if kind == "skipped":
                self._supervisor.skip()
            elif kind == "joint":
                stamp, theta, theta_dot, effort = item
                self._ensure_supervisor(stamp)
                self._last_seen = time.monotonic()
                self._t = self._seconds(stamp)
                known = self._supervisor.tracker.started
                state = None if known else self.measurements.latest_state()
                self._supervisor.observe(
                    self._t, theta, theta_dot, effort,
                    None if state is None else state["beta"], None if state is None else state["c"])
                measured = True
            elif kind == "status":
                self._on_status(item)
        if measured:
            outcome = self._supervisor.decide()
            if outcome is not None:
                self._end_run(outcome)
        with self._lock:
            pending, self._pending = self._pending, []
        for kind, run in pending:
            if kind == "goal":
                self._begin(run)
            elif kind == "cancel" and run is self._run and self._supervisor is not None:
                self._supervisor.stop(self._t, "cancelled")
            elif kind == "shutdown":
                if self._supervisor is not None and self._supervisor.running:
                    self._supervisor.stop(self._now(), "the planner node stops", "aborted")
                run.set()
        if self._run is not None and time.monotonic() - self._last_seen > MEASUREMENT_TIMEOUT:
            # what arrived while the loop planned counts: only a plant that fell silent ends it
            self._backlog.extend(self.measurements.take())
            if any(kind == "joint" for kind, _ in self._backlog):
                self._last_seen = time.monotonic()
            else:
                self._end_run(None, f"no joint state for {MEASUREMENT_TIMEOUT:g} s")
        self._watch_caller()

    def _watch_caller(self):
        """A goal whose caller is gone (no action client left in the graph: the process that
        sent it ended, e.g. Ctrl-C on `ros2 action send_goal`, which cannot always send its
        cancel) ends with a planned stop: a dead upstream leaves the limb at rest."""
        now = time.monotonic()
        if self._run is None or now - self._last_caller_check < CALLER_CHECK_PERIOD:
            return
        self._last_caller_check = now
        if self.node.count_clients(self._result_service) == 0 and self._supervisor is not None \
                and self._supervisor.running and self._t is not None:
            self._logger.warning("the goal's caller left (no action client in the graph): "
                                 "planned stop")
            self._supervisor.stop(self._t, "the caller left")

    def _begin(self, run):
        if self._supervisor is None or self._t is None:
            self._end_run(None, "no joint state from the plant yet", run)
            return
        previous = self._run
        self._run = run
        preempted, failed = self._supervisor.begin(run.goal, self._t)
        if previous is not None and previous.outcome is None:
            previous.outcome = preempted
            previous.done.set()
        if failed is not None:
            self._end_run(failed)

    def _end_run(self, outcome, reason=None, run=None):
        run = run or self._run
        if run is None:
            return
        if outcome is None:
            x = self._supervisor.tracker.state[1][0] if self._supervisor and \
                self._supervisor.tracker.started else math.nan
            from elbow_motor_program.core.execution.closed_loop import Outcome
            outcome = Outcome(False, abs(x - run.goal.pf), 0, math.nan, reason, "aborted", x)
        run.outcome = outcome
        run.done.set()
        if run is self._run:
            self._run = None

    def _on_status(self, status):
        if self._supervisor is None:
            return
        if isinstance(status, StimulationStatus):
            # the stimulation stopped (a ~/stop, its watchdog, a refusal): the goal ends with
            # a planned stop of the commands too (the plant, an exoskeleton)
            if status.event in (StimulationStatus.STOPPED, StimulationStatus.OFF,
                                StimulationStatus.DISARMED) and self._supervisor.running \
                    and self._t is not None:
                self._supervisor.stop(self._t, f"the stimulation stopped ({status.message})",
                                      "aborted")
            return
        ours = status.program_id in self._ids
        if status.event == PlantStatus.REFUSED and ours:
            outcome = self._supervisor.refused(status.program_id, status.message)
            if outcome is not None:
                self._end_run(outcome)
        elif status.event == PlantStatus.ACCEPTED and ours and self._origin_ns is not None:
            self._supervisor.started(status.program_id, self._seconds(
                status.start_stamp.sec * 1_000_000_000 + status.start_stamp.nanosec))
        elif status.event == PlantStatus.ACCEPTED and not ours and status.program_id:
            message = self.measurements.program(status.program_id)
            program = None
            if message is not None and self._origin_ns is not None:
                start = self._seconds(status.start_stamp.sec * 1_000_000_000
                                      + status.start_stamp.nanosec)
                program = CommandProgram.of(start, program_commands(message), status.program_id)
            outcome = self._supervisor.taken_over(
                f"another program took over the plant ({status.message})", program)
            self._logger.info("a program of another source runs on the plant: the loop's hold "
                              "stands down")
            if outcome is not None:
                self._end_run(outcome)

    # -- stopping --------------------------------------------------------------------------------
    def before_shutdown(self, timeout=0.5):
        """Stop a running goal (a planned stop, or the damped hold) before the node goes: the
        loop plans and sends it; waits at most ``timeout`` [s]."""
        if self._supervisor is None or not self._supervisor.running:
            return
        done = threading.Event()
        with self._lock:
            self._pending.append(("shutdown", done))
        self._wake.set()
        done.wait(timeout)

    def close(self):
        self._stopping.set()
        self._wake.set()
        self._loop.join(timeout=1.0)
        self.measurements.close()


def _estimate_message(estimate):
    if estimate is None:
        return ParameterEstimate()
    return ParameterEstimate(names=list(ESTIMATED), values=[float(v) for v in estimate.values],
                             std=[float(v) for v in estimate.std], samples=int(estimate.samples))


def _result(success, final_error, final_theta, replans, cost, message, estimate):
    return ExecuteMovement.Result(success=bool(success), final_error=float(final_error),
                                  final_theta=float(final_theta), replans=int(replans),
                                  cost=float(cost), message=message,
                                  estimate=_estimate_message(estimate))
