"""ROS 2 node ``spinal_plant``: the spinal circuit, muscles and forearm simulated in real time.

Names are node-relative (a namespace moves them with the planner; defaults in the root namespace).

Subscriptions:

* ``motor_program/program`` (elbow_motor_program_interfaces/msg/MotorProgram, reliable,
  transient local, as the planner publishes it): executed from ``header.stamp`` (t = 0 on the
  plant clock, the clock of the joint-state stamps), or from its arrival if the stamp is zero or
  already past (a late program starts late, never in its middle: no jump); afterwards the final
  posture holds (beta = Pf, N = c_rest). Refused whole, with the reason in the log and on
  ``~/status`` (the current command holds): a program for another joint, a malformed one, one
  outside the safety envelope (:func:`elbow_motor_program.core.execution.plant.check_envelope`: beta beyond
  the joint range widened by (10), N outside [0, 1], a beta rate beyond ``max_beta_rate``), one
  whose start posture beta[0] is more than ``program_start_tolerance`` (5 deg) from the joint
  angle (the topic is transient local: a restarted plant receives the last program again,
  planned from wherever the joint was then), more than ``plant.MAX_PROGRAM_SAMPLES`` samples or
  longer than ``plant.MAX_PROGRAM_DURATION``. A program planned with other model parameters
  than the plant's (its ``model_hash``) is executed with a warning (log, status, diagnostics).
* ``~/descending_command`` (std_msgs/Float64MultiArray, data [beta, N]): streamed commands, in
  the same envelope; if none arrives for ``command_timeout`` seconds the plant holds (beta =
  last beta, N = c_rest). The latest command source (program or stream) wins.
* ``~/external_torque`` (std_msgs/Float64, N*m, flexion positive).
* With ``muscles = stimulated`` (the FES round trip): ``fes_stimulation/command``
  (StimulationCommand) instead of programs: each pulse, through the recruitment curves of
  ``calibration_file``, sets u_f, u_e of eq. (5) (the spinal circuit is bypassed) for 1.5 pulse
  periods from its ``header.stamp`` (on the plant clock; a pulse stamped ahead, as
  fes_stimulation sends them with ``publish_lead`` > 0, waits for its instant; the simulation
  runs ``stimulation_lag`` behind the clock, so a pulse this node takes late because its own
  executor or DDS delayed it still acts at its stamp; one the stimulator sent after its stamp
  acts from when it was sent; one taken after its instant acts at once and counts in
  ``late_pulses``); then the muscles relax (u = 0). Until
  the first pulse they keep the rest posture's activation (c_rest / 2 each).

A push (parameters ``push_torque``, ``push_delay``, ``push_duration``): setting
``push_duration`` > 0 arms it; it acts once, ``push_delay`` after the t = 0 of the next program
accepted, for ``push_duration`` on top of the external torque (re-armed by setting a push
parameter again). Model parameters that differ from the planner's make a mismatched plant.

Publications, every tick (``publish_rate``) that integrated at least one step (so the stamps
increase strictly):

* ``joint_states`` (sensor_msgs/JointState): joint ``joint_name`` (``elbow``), position [rad],
  velocity [rad/s], effort = net muscle torque T [N*m]; stamped with the simulated instant.
* ``~/state`` (std_msgs/Float64MultiArray, 1-D, :data:`STATE_LAYOUT`): beta, N, c, u_f, u_e,
  K_f, K_e, sigma, torque (beta after the saturation of (10)).
* ``~/status`` (elbow_motor_program_interfaces/msg/PlantStatus, reliable, transient local): when
  a program is accepted, starts, ends or is refused and when a stream takes over: which program
  (its stamp), its t = 0 as a joint-state stamp and as simulated time, and a sentence.

Once a second: ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, absolute by ROS convention; the
status is named after the node's full name) with the counters (late cycles, rejected messages,
skipped time, watchdog timeouts, parameter mismatches), the mode, the simulated time and the lag
behind the clock; level WARN while late cycles or rejections keep occurring.

Timing: each tick integrates whole fixed steps up to the node clock (a late tick catches up with
extra steps; the step never stretches; :attr:`SpinalPlantNode.clock_lag` is how far the
simulation is behind the clock afterwards, less than one step). A tick that comes more than 1.5
periods after the previous one is counted as late. If the simulation is more than
:data:`MAX_CATCH_UP` (0.5 s) behind, it skips ahead instead: the gap is added to
``skipped_time`` and not integrated. With ``simulated_time_per_tick`` > 0 every tick advances
the simulation by exactly that time instead (deterministic, faster or slower than real time).

Malformed messages are rejected, counted (:attr:`SpinalPlantNode.rejected_messages`) and
logged with a throttled warning; the node keeps running.

Rest-posture stability (:mod:`elbow_motor_program.core.model.stability`): the margin of the holding
posture is computed at start and on every model-parameter change, logged, and reported in
``/diagnostics`` (``rest_growth_rate``, ``rest_damping_ratio``, ``rest_r_limit``, ...). Parameters
whose rest posture is unstable (e.g. r_f = r_e = 3, c_rest = 0.2) are refused with a reason naming
r, c_rest and the limit (at start: the node does not start), unless ``allow_unstable_rest`` is
true: then they run, with an error in the log and diagnostics at level ERROR.
"""

import collections
import math
import threading

from rclpy.node import Node
from rclpy.time import Time
from rcl_interfaces.msg import SetParametersResult
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from elbow_motor_program_interfaces.msg import MotorProgram, PlantStatus, StimulationCommand

from elbow_motor_program.core import names
from elbow_motor_program.core.arrays import program_commands
from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.names import STATE_LAYOUT
from elbow_motor_program.core.model.parameters import PARAMETER_SPECS
from elbow_motor_program.core.execution.plant import (COMMAND_TIMEOUT, OPTION_PARAMETERS, OPTION_RANGES,
                                            PlantOptions, PlantSimulator)
from elbow_motor_program.ros.conversions import time_message
from elbow_motor_program.core.model.stability import rest_stability
from elbow_motor_program.core.outputs.stimulation import load_calibration
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.stimulation_common import example_calibration
from elbow_motor_program.ros.parameter_schema import Entry, Schema, model_entries
from elbow_motor_program.ros.parameters import (check_model_parameter_change, model_parameters_of)
from elbow_motor_program.ros.qos import PROGRAM_INPUT_QOS, STATUS_QOS

DIAGNOSTICS_PERIOD = 1.0  # s

#: Beyond this lag behind the clock the simulation skips ahead instead of catching up [s].
MAX_CATCH_UP = 0.5
#: Boolean parameter: accept model parameters whose rest posture is unstable (else refused).
ALLOW_UNSTABLE_REST = "allow_unstable_rest"
LATE_FACTOR = 1.5  # a tick later than this many periods after the previous one is late
WARNING_THROTTLE = 1.0  # s

#: Parameters besides the model's: (default, unit, low, high, description, read_only).
#: Plant options take their ranges from plant.OPTION_RANGES.
NODE_PARAMETERS = {
    "initial_position": (math.radians(80.0), "rad", 0.0, math.pi,
                         "joint angle of the rest posture at start-up", True),
    "publish_rate": (200.0, "Hz", 1.0, 1000.0, "rate of the ticks: integrate, then publish", True),
    "simulated_time_per_tick": (0.0, "s", 0.0, 1.0,
                                "simulated time per tick; 0 follows the node clock (real time)",
                                True),
    "command_timeout": (COMMAND_TIMEOUT, "s", 0.001, 10.0,
                        "watchdog on the streamed commands: hold after this silence", False),
    "integration_step": (PlantOptions.step, *OPTION_RANGES["step"],
                         "fixed RK4 step of the plant", False),
    "end_stop_stiffness": (PlantOptions.stop_stiffness, *OPTION_RANGES["stop_stiffness"],
                           "stiffness of the end stops at theta_min and theta_max", False),
    "end_stop_damping": (PlantOptions.stop_damping, *OPTION_RANGES["stop_damping"],
                         "damping of the end stops", False),
    "program_start_tolerance": (PlantOptions.program_start_tolerance,
                                *OPTION_RANGES["program_start_tolerance"],
                                "largest |beta[0] - theta| of a program at its arrival; "
                                "farther programs (planned from another posture) are refused",
                                False),
    "push_torque": (0.0, "N*m", -100.0, 100.0,
                    "external push (flexion positive), armed by setting push_duration > 0", False),
    "push_delay": (0.0, "s", 0.0, 60.0,
                   "the armed push starts this long after the next accepted program's t = 0",
                   False),
    "push_duration": (0.0, "s", 0.0, 60.0,
                      "duration of the push; > 0 arms it (once: set it again to re-arm)", False),
    "max_beta_rate": (PlantOptions.max_beta_rate, *OPTION_RANGES["max_beta_rate"],
                      "largest |d beta/dt| of a program or between streamed commands; "
                      "faster ones are refused whole", False),
    "max_start_delay": (0.05, "s", 0.0, 1.0,
                        "a program whose t = 0 lies further in the past at its arrival is stale "
                        "and refused (a late joiner never executes an old program); a later one "
                        "starts late, at its arrival", False),
    "max_start_lead": (2.0, "s", 0.0, 60.0,
                       "a program whose t = 0 lies further ahead at its arrival is refused", False),
    "stimulation_lag": (0.05, "s", 0.0, 0.5,
                        "stimulated muscles: the simulation runs this far behind the clock, so "
                        "that a pulse this node takes up to this long after its stamp (its own "
                        "executor or DDS delayed it) still acts at its stamp; joint states carry "
                        "their simulated instants, this much in the past (a sensor latency). A "
                        "pulse the stimulator sent after its stamp acts from when it was sent (its "
                        "DDS source timestamp)", True),
}
SCHEMA = Schema("spinal_plant", [
    *model_entries(),
    *(Entry(name, float(default), description, unit, low, high, read_only)
      for name, (default, unit, low, high, description, read_only) in NODE_PARAMETERS.items()),
    Entry("joint_name", names.JOINT_NAME, "the joint simulated: its joint_states name; programs "
          "for other joints are refused", read_only=True),
    Entry(ALLOW_UNSTABLE_REST, False, "accept model parameters whose rest posture is unstable "
          "(the plant then cannot hold still: it oscillates); logged as an error and reported "
          "in /diagnostics"),
    Entry("muscles", "spinal", "where the muscle inputs u_f, u_e come from: 'spinal' (the spinal "
          "circuit of eq. (6), from programs and descending commands) or 'stimulated' "
          "(fes_stimulation/command through the recruitment curves of calibration_file; "
          "programs are then not executed)", choices=("spinal", "stimulated"), read_only=True),
    Entry("calibration_file", "", "stimulated muscles: the stimulator's calibration (YAML; "
          "empty: the installed example), whose recruitment curves turn pulses into u_i",
          read_only=True),
])
#: PlantStatus.mode of each simulator mode.
STATUS_MODES = {"hold": PlantStatus.HOLDING, "waiting": PlantStatus.WAITING,
                "program": PlantStatus.EXECUTING, "stream": PlantStatus.STREAMING,
                "stimulated": PlantStatus.STREAMING}
#: Stimulated muscles: a pause longer than this many pulse periods relaxes them (u = 0).
STIMULATION_HOLD_PERIODS = 1.5


class SpinalPlantNode(Node):
    """The plant simulator as a node (see the module docstring for topics and timing)."""

    def __init__(self, **node_options):
        super().__init__("spinal_plant", **node_options)
        values = SCHEMA.declare(self)
        self.joint_name = values["joint_name"]
        muscles = values["muscles"]
        if muscles == "stimulated":
            path = values["calibration_file"] or str(example_calibration())
            self.calibration = load_calibration(path)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._lock = threading.Lock()
        params = model_parameters_of(self)
        initial_position = check_range("initial_position", self._value("initial_position"),
                                       params.theta_min, params.theta_max, unit="rad")
        self.plant = PlantSimulator(params, self._plant_options(), initial_position, muscles)
        self.rejected_messages = 0
        self.late_cycles = 0
        self.skipped_time = 0.0
        self.clock_lag = 0.0  # s the simulation is behind the clock after the last catch-up
        self._period = 1.0 / self._value("publish_rate")
        self._time_per_tick = self._value("simulated_time_per_tick")
        self._simulation_lag_ns = (int(round(self._value("stimulation_lag") * 1e9))
                                   if muscles == "stimulated" else 0)
        self._ticks = 0
        self._origin_ns = None  # node-clock time of simulated t = 0: the first tick or input
        self.programs_executed = 0
        self.programs_refused = 0
        self.parameter_mismatches = 0  # programs planned with other model parameters
        self.late_pulses = 0  # stimulation pulses that arrived after their stamp
        self._program_stamp = time_message(0)  # header.stamp of the last program accepted
        self._program_id = ""  # and its id
        self._running = None  # the CommandProgram running (for STARTED / ENDED / STOPPED)
        self.late_programs = 0  # programs that arrived after their stamp (within the delay)
        self._quiet = collections.deque(maxlen=1000)  # ids of hold updates: no events
        self._program_span = (math.nan, math.nan)  # its t = 0 and end, simulated [s]
        self._status_mode = None  # the mode at the last tick
        self._last_tick_ns = None
        self._reported_timeouts = 0
        self._published_t = None  # simulated time of the last published sample
        self._push_armed = self._value("push_duration") > 0.0
        self._check_rest_stability_at_start()

        self._joint_state = JointState(name=[self.joint_name], position=[0.0], velocity=[0.0],
                                       effort=[0.0])
        self._state = Float64MultiArray()
        self._state.layout.dim = [MultiArrayDimension(
            label=",".join(STATE_LAYOUT), size=len(STATE_LAYOUT), stride=len(STATE_LAYOUT))]
        declared = names.declared
        self._joint_publisher = self.create_publisher(JointState, declared("joint_states"), 10)
        self._state_publisher = self.create_publisher(Float64MultiArray, declared("plant_state"), 10)
        self._status_publisher = self.create_publisher(PlantStatus, declared("plant_status"),
                                                       STATUS_QOS)
        self.create_subscription(MotorProgram, names.relative("program"), self._on_program,
                                 PROGRAM_INPUT_QOS)
        if muscles == "stimulated":
            self._subscribe_stimulation()
        self.create_subscription(Float64MultiArray, declared("descending_command"),
                                 self._on_command, 10)
        self.create_subscription(Float64, declared("external_torque"), self._on_torque, 10)
        self._diagnostics_publisher = self.create_publisher(
            DiagnosticArray, declared("diagnostics"), 10)
        self._reported_counters = self.counters
        self.create_timer(self._period, self._tick)
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        mode = ("real time" if self._time_per_tick == 0.0
                else f"{self._time_per_tick * 1000:g} ms of simulated time per tick")
        self.get_logger().info(
            f"started at {math.degrees(self.plant.state.theta):.1f} deg, "
            f"{1000 * self.plant.options.step:g} ms RK4 step, publishing at "
            f"{1 / self._period:g} Hz, {mode}")

    # -- parameters ----------------------------------------------------------------------------
    def _value(self, name):
        return self.get_parameter(name).value

    def _plant_options(self, changes=None):
        values = {option: self._value(name) for name, option in OPTION_PARAMETERS.items()}
        values.update({OPTION_PARAMETERS[name]: value for name, value in (changes or {}).items()
                       if name in OPTION_PARAMETERS})
        return PlantOptions(**values)

    def _validate_parameters(self, parameters):
        """On-set callback: refuse a change that makes invalid model parameters or options."""
        result = SCHEMA.validate(parameters)
        if not result.successful:
            return result
        changes = {p.name: p.value for p in parameters}
        try:
            self._plant_options(changes)
        except InvalidInputError as error:
            return SetParametersResult(successful=False, reason=str(error))
        model_changes = {name: value for name, value in changes.items() if name in PARAMETER_SPECS}
        reason = check_model_parameter_change(self, model_changes) if model_changes else None
        reason = reason or self._rest_stability_refusal(changes)
        if reason:
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, parameters):
        """Post-set callback: the plant uses the new values from its next step."""
        names = {p.name for p in parameters}
        with self._lock:
            if names & PARAMETER_SPECS.keys():
                self.plant.params = model_parameters_of(self)
            if names & OPTION_PARAMETERS.keys():
                self.plant.options = self._plant_options()
        self._update_rest_stability(names)
        if names & {"push_torque", "push_delay", "push_duration"}:
            self._push_armed = self._value("push_duration") > 0.0

    # -- rest-posture stability (core.stability; see docs/plant.md) ----------------------------
    @staticmethod
    def _assess_rest(params):
        """(margin or None, None or why ``params`` cannot hold still)."""
        try:
            margin = rest_stability(params)
        except InvalidInputError as error:
            return None, str(error)
        return margin, None if margin.stable else margin.summary()

    def _check_rest_stability_at_start(self):
        """Log the margin; refuse to start (InvalidInputError) on an unstable rest posture
        unless allow_unstable_rest is set, then log an error."""
        self.rest_stability, problem = self._assess_rest(self.plant.params)
        if problem is None:
            self.get_logger().info(self.rest_stability.summary())
        elif self._value(ALLOW_UNSTABLE_REST):
            self.get_logger().error(f"{problem}; running anyway ({ALLOW_UNSTABLE_REST} is true)")
        else:
            Node.destroy_node(self)
            raise InvalidInputError(
                f"refusing to start: {problem}; set {ALLOW_UNSTABLE_REST} to true to run it anyway")

    def _rest_stability_refusal(self, changes):
        """On-set check: why ``changes`` are refused (an unstable rest posture without
        allow_unstable_rest), or None."""
        if not changes.keys() & (PARAMETER_SPECS.keys() | {ALLOW_UNSTABLE_REST}):
            return None
        if changes.get(ALLOW_UNSTABLE_REST, self._value(ALLOW_UNSTABLE_REST)):
            return None
        model_changes = {name: value for name, value in changes.items() if name in PARAMETER_SPECS}
        _, problem = self._assess_rest(model_parameters_of(self, model_changes))
        if problem is None:
            return None
        return f"refused: {problem}; set {ALLOW_UNSTABLE_REST} to true to accept it anyway"

    def _update_rest_stability(self, names):
        """Post-set: recompute the margin of the parameters now in force and log it."""
        if not names & (PARAMETER_SPECS.keys() | {ALLOW_UNSTABLE_REST}):
            return
        self.rest_stability, problem = self._assess_rest(self.plant.params)
        if problem is None:
            self.get_logger().info(self.rest_stability.summary())
        else:
            self.get_logger().error(f"{problem}; accepted because {ALLOW_UNSTABLE_REST} is true: "
                                    f"the plant cannot hold still")

    def _report_rest_stability(self, status):
        """Add the margin to a diagnostic status; ERROR while the rest posture is unstable."""
        margin = self.rest_stability
        values = margin.key_values() if margin is not None else {"rest_stable": "false"}
        status.values += [KeyValue(key=key, value=value) for key, value in values.items()]
        if margin is None or not margin.stable:
            status.level = DiagnosticStatus.ERROR
            status.message = (f"rest posture unstable, the plant cannot hold still "
                              f"({ALLOW_UNSTABLE_REST} is true); {status.message}")

    # -- stimulated muscles (FES round trip) ----------------------------------------------------
    def _subscribe_stimulation(self):
        self._stimulation = self.create_subscription(
            StimulationCommand, names.relative("stimulation_command"), self._on_stimulation, 10)

    def _take_pending_pulses(self):
        """Apply the pulses already received before integrating past their instants: after a
        stall the executor runs the tick's timer before the subscription (rclpy's order), and
        the pulses waiting would all act late."""
        while True:
            with self._stimulation.handle:
                taken = self._stimulation.handle.take_message(StimulationCommand, False)
            if taken is None:
                return
            self._on_stimulation(*taken)

    def _on_stimulation(self, message, info):
        """Pulses -> recruitment curves -> u_f, u_e, held for 1.5 periods from the pulse's
        stamp, or from when it was sent if that was later (a pulse stamped ahead waits for its
        instant, and the simulation runs ``stimulation_lag`` behind the clock; one taken after
        its instant acts on arrival and counts as late; a zero stamp: on arrival)."""
        try:
            drives = self.calibration.drives(list(message.channels), list(message.pulse_width),
                                             list(message.current))
            if not message.frequency > 0.0:
                raise InvalidInputError(f"stimulation frequency = {message.frequency:g} Hz must "
                                        f"be positive")
            with self._lock:
                self.follow_clock()
                stamp_ns = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
                # stamps are node-clock times: on simulated time (ticks) they mean nothing here
                at = None
                if stamp_ns and self._origin_ns is not None and self._time_per_tick <= 0.0:
                    # DDS source timestamps are system time: not comparable on /clock
                    sent_ns = (0 if self.get_clock().ros_time_is_active
                               else info.get("source_timestamp") or 0)
                    at = (max(stamp_ns, sent_ns) - self._origin_ns) * 1e-9
                if self.plant.set_drives(*drives, at=at,
                                         timeout=STIMULATION_HOLD_PERIODS / message.frequency):
                    self.late_pulses += 1
        except InvalidInputError as error:
            self._reject("stimulation command", error)

    # -- inputs --------------------------------------------------------------------------------
    def _reject(self, what, error):
        self.rejected_messages += 1
        self.get_logger().warning(
            f"rejected {what} ({self.rejected_messages} rejected so far): {error}",
            throttle_duration_sec=WARNING_THROTTLE)

    def follow_clock(self, now_ns=None):
        """In real time, integrate whole steps up to the node clock (``now_ns``, default: now;
        with stimulated muscles ``stimulation_lag`` behind it) so that an input takes effect at
        its arrival; if the simulation is more than MAX_CATCH_UP
        behind, skip ahead instead: the gap is added to ``skipped_time`` and not integrated.
        Call with the lock held. Does nothing with ``simulated_time_per_tick`` > 0."""
        if self._time_per_tick > 0.0:
            return
        if now_ns is None:
            now_ns = self.get_clock().now().nanoseconds
        now_ns -= self._simulation_lag_ns
        if self._origin_ns is None:
            self._origin_ns = now_ns
        lag_ns = now_ns - self._origin_ns - int(round(self.plant.t * 1e9))
        if lag_ns > MAX_CATCH_UP * 1e9:
            self.skipped_time += lag_ns * 1e-9
            self._origin_ns += lag_ns
            self.clock_lag = 0.0
            self.get_logger().warning(
                f"simulation {lag_ns * 1e-9:.3f} s behind the clock: skipped ahead without "
                f"integrating ({self.skipped_time:.3f} s skipped so far)",
                throttle_duration_sec=WARNING_THROTTLE)
            return
        self.plant.advance_to((now_ns - self._origin_ns) * 1e-9)
        self.clock_lag = (now_ns - self._origin_ns) * 1e-9 - self.plant.t

    def _on_program(self, message):
        """Execute a program from its stamp (t = 0 on the plant clock), or refuse it whole with
        a sentence on ~/status: another joint, malformed, outside the envelope, from another
        posture, without a stamp, stale (its t = 0 more than max_start_delay past) or too far
        ahead (max_start_lead). A hold update of the closed loop (purpose HOLD) is reported
        only if refused or started late, from its arrival (there are a hundred a second; the
        loop's mirror of the plant's commands must know when one started late)."""
        stamp = message.header.stamp
        hold = message.purpose == MotorProgram.HOLD
        if self.plant.muscles == "stimulated":
            if not hold:  # say so at once: a planner waiting for the plant's report need not
                self._publish_status(
                    "program not executed here: the muscles are stimulated (muscles = "
                    "stimulated), fes_stimulation turns programs into pulses", stamp,
                    PlantStatus.NOT_EXECUTED, message.program_id)
            return
        try:
            if message.joint_name and message.joint_name != self.joint_name:
                raise InvalidInputError(
                    f"program is for joint {message.joint_name!r}; this plant simulates "
                    f"{self.joint_name!r}")
            commands = program_commands(message)
            stamp_ns = Time.from_msg(stamp).nanoseconds
            if stamp_ns == 0:
                raise InvalidInputError(
                    "program has no start stamp (header.stamp zero): a program for execution "
                    "carries the plant-clock instant of its t = 0 (the joint_states stamps)")
            with self._lock:
                self.follow_clock()
                now = self.plant.t
                start = (stamp_ns - self._stamp_ns(0.0)) * 1e-9
                delay, limit = now - start, self._value("max_start_delay")
                if delay > limit:
                    raise InvalidInputError(
                        f"program is stale: its t = 0 was {delay:.3f} s ago at its arrival, beyond "
                        f"max_start_delay = {limit:g} s (an old program, e.g. one a late joiner "
                        "received); not executed")
                if -delay > self._value("max_start_lead"):
                    raise InvalidInputError(
                        f"program starts {-delay:.3f} s ahead, beyond max_start_lead = "
                        f"{self._value('max_start_lead'):g} s; not executed")
                start = max(start, now)  # a little late: from its arrival, never its middle
                self.plant.load_program(commands, start_time=start, program_id=message.program_id,
                                        supersedes=message.supersedes or None)
                if hold:
                    self._quiet.append(message.program_id)
                self._program_span = span = (start, start + commands[0, -1])
                self._program_stamp = stamp
                self._program_id = message.program_id
                self.programs_executed += 1
                if delay > 0.0:
                    self.late_programs += 1
                push = self._arm_push(start)
                mismatch = message.model_hash and message.model_hash != self.plant.params.digest()
        except InvalidInputError as error:
            self.programs_refused += 1
            self._reject("program", error)
            self._publish_status(f"program refused: {error}", stamp, PlantStatus.REFUSED,
                                 message.program_id)
            return
        note = ""
        if mismatch and not hold:
            self.parameter_mismatches += 1
            note = (" It was planned with other model parameters than this plant's (model_hash "
                    f"{message.model_hash} vs {self.plant.params.digest()}): the movement will "
                    "differ from its prediction.")
            self.get_logger().warning(note.strip())
        if hold and delay <= 0.0:
            return
        text = (f"executing a program of {commands.shape[1]} samples over "
                f"{commands[0, -1] - commands[0, 0]:.3f} s to {math.degrees(commands[1, -1]):.1f} "
                f"deg from simulated t = {start:.4f} s ({'late' if delay > 0 else 'ahead'} by "
                f"{abs(delay) * 1000:.1f} ms at its arrival).{note}{push}")
        if not hold:
            self.get_logger().info(text)
        # this program's id, stamp and span (another program may have arrived meanwhile)
        self._publish_status(text, stamp, PlantStatus.ACCEPTED, message.program_id, span)

    def _arm_push(self, start):
        """With a push armed: schedule it relative to the program starting at ``start``."""
        if not self._push_armed:
            return ""
        self._push_armed = False
        torque, delay = self._value("push_torque"), self._value("push_delay")
        duration = self._value("push_duration")
        self.plant.add_push(torque, start + delay, duration)
        return (f" A push of {torque:g} N*m for {duration:g} s starts {delay:g} s after its "
                f"t = 0.")

    def _publish_status(self, text, program_stamp=None, event=PlantStatus.MODE, program_id=None,
                        span=None):
        """Report an event, the mode and the program concerned (default: the last accepted) on
        ~/status."""
        start, end = self._program_span if span is None else span
        start_ns = self._stamp_ns(start) if math.isfinite(start) and self._origin_ns else 0
        mode = self.plant.mode
        self._status_publisher.publish(PlantStatus(
            header=self._joint_state.header, event=event, mode=STATUS_MODES[mode],
            program_id=self._program_id if program_id is None else program_id,
            program_stamp=self._program_stamp if program_stamp is None else program_stamp,
            start_stamp=time_message(start_ns), start_time=start, end_time=end,
            programs_executed=self.programs_executed, programs_refused=self.programs_refused,
            message=text))

    def _on_command(self, message):
        try:
            if len(message.data) != 2:
                raise InvalidInputError(
                    f"descending command has {len(message.data)} values; [beta, N] is required")
            with self._lock:
                self.follow_clock()
                self.plant.set_command(message.data[0], message.data[1],
                                       timeout=self._value("command_timeout"))
        except InvalidInputError as error:
            self._reject("descending command", error)

    def _on_torque(self, message):
        try:
            with self._lock:
                self.follow_clock()
                self.plant.set_external_torque(message.data)
        except InvalidInputError as error:
            self._reject("external torque", error)

    # -- ticks ---------------------------------------------------------------------------------
    def _tick(self):
        now_ns = self.get_clock().now().nanoseconds
        if self._origin_ns is None:
            self._origin_ns = now_ns - self._simulation_lag_ns
        interval_ns = now_ns - (self._last_tick_ns or now_ns)
        self._last_tick_ns = now_ns
        if interval_ns > LATE_FACTOR * self._period * 1e9:
            self.late_cycles += 1
            self.get_logger().warning(
                f"late tick: {interval_ns * 1e-6:.1f} ms after the previous one "
                f"({self.late_cycles} late so far); catching up",
                throttle_duration_sec=WARNING_THROTTLE)
        if self.plant.muscles == "stimulated" and self._time_per_tick <= 0.0:
            self._take_pending_pulses()
        with self._lock:
            self._ticks += 1
            if self._time_per_tick > 0.0:
                self.plant.advance_to(self._ticks * self._time_per_tick)
            else:
                self.follow_clock(now_ns)
            state = self.plant.state
            timeouts = self.plant.watchdog_timeouts
        if timeouts != self._reported_timeouts:
            self._reported_timeouts = timeouts
            self.get_logger().warning(
                f"no descending command for {self._value('command_timeout'):g} s: holding posture",
                throttle_duration_sec=WARNING_THROTTLE)
        if state.t != self._published_t:  # a tick right after a late one may integrate no step:
            self._published_t = state.t    # no duplicate sample (stamps strictly increase)
            self._publish(state)
            self._report_programs(state.t)
            previous, self._status_mode = self._status_mode, state.mode
            # program starts and ends are events of their own (_report_programs)
            if state.mode != previous and (state.mode in ("stream", "waiting", "stimulated")
                                           or previous == "stream"):
                self._publish_status({"hold": "holding the posture",
                                      "stream": "following streamed commands",
                                      "waiting": "program loaded, waiting for its start",
                                      "stimulated": "muscles driven by stimulation"}
                                     [state.mode])

    def _report_programs(self, t):
        """STARTED, ENDED and STOPPED events of the programs, by id (not for hold updates,
        whose ids the closed loop keeps)."""
        program = self.plant.schedule.program_at(t)
        running = program if program is not None and program.mode == "program" and \
            t < program.end else None
        previous = self._running
        if running is previous:
            return
        self._running = running
        if previous is not None and previous.program_id not in self._quiet:
            ended = t >= previous.end - 1e-9
            self._publish_status(f"program {'ended' if ended else 'stopped: another took over'}",
                                 event=PlantStatus.ENDED if ended else PlantStatus.STOPPED,
                                 program_id=previous.program_id)
        if running is not None and running.program_id not in self._quiet:
            self._publish_status("program started", event=PlantStatus.STARTED,
                                 program_id=running.program_id)

    def _publish(self, state):
        seconds, nanoseconds = divmod(self._stamp_ns(state.t), 1_000_000_000)
        self._joint_state.header.stamp.sec = seconds
        self._joint_state.header.stamp.nanosec = nanoseconds
        self._joint_state.position[0] = state.theta
        self._joint_state.velocity[0] = state.theta_dot
        self._joint_state.effort[0] = state.torque
        self._joint_publisher.publish(self._joint_state)
        self._state.data = [getattr(state, name) for name in STATE_LAYOUT]
        self._state_publisher.publish(self._state)

    def _stamp_ns(self, t):
        """Node-clock time [ns] of simulated time t [s]: what the joint states are stamped with."""
        return self._origin_ns + int(round(t * 1e9))

    def _publish_diagnostics(self):
        counters = self.counters
        worsening = any(counters[key] > self._reported_counters[key]
                        for key in ("late_cycles", "rejected_messages", "skipped_time"))
        self._reported_counters = counters
        status = DiagnosticStatus(
            level=DiagnosticStatus.WARN if worsening else DiagnosticStatus.OK,
            name=self.get_fully_qualified_name(), hardware_id=f"simulated {self.joint_name}",
            message="late cycles or rejected inputs since the last report" if worsening else "ok",
            values=[KeyValue(key=key, value=f"{value:g}") for key, value in counters.items()]
            + [KeyValue(key="mode", value=self.plant.mode),
               KeyValue(key="simulated_time", value=f"{self.plant.t:.6f}"),
               KeyValue(key="clock_lag", value=f"{self.clock_lag:.6f}")])
        self._report_rest_stability(status)
        self._diagnostics_publisher.publish(
            DiagnosticArray(header=self._joint_state.header, status=[status]))

    @property
    def counters(self):
        """Diagnostics: rejected messages, late ticks, skipped time [s], watchdog timeouts,
        programs, parameter mismatches, stimulation pulses that acted after their instant."""
        return {"rejected_messages": self.rejected_messages, "late_cycles": self.late_cycles,
                "skipped_time": self.skipped_time,
                "watchdog_timeouts": self.plant.watchdog_timeouts,
                "programs_executed": self.programs_executed,
                "programs_refused": self.programs_refused,
                "parameter_mismatches": self.parameter_mismatches,
                "late_pulses": self.late_pulses, "late_programs": self.late_programs}

    def destroy_node(self):
        """Destroy the node, then log the counters (to the console: rosout is gone by then)."""
        result = super().destroy_node()
        self.get_logger().info(f"stopped at t = {self.plant.t:.3f} s: {self.counters}")
        return result


def main(args=None):
    """Run the node until Ctrl-C, SIGTERM or an external shutdown; 1 on an invalid configuration."""
    return run_node(SpinalPlantNode, "spinal_plant", args, description=__doc__, exit_process=True)


if __name__ == "__main__":
    raise SystemExit(main())
