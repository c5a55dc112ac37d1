"""ROS 2 node ``spinal_plant``: the spinal circuit, muscles and forearm simulated in real time.

Subscriptions:

* ``/motor_program/program`` (std_msgs/Float64MultiArray, 3 x K, rows t [s], beta [rad], N [-];
  reliable, transient local, depth 1, as the planner publishes it): executed from its arrival,
  its times counted from the arrival (a program whose first time is 0.5 s starts 0.5 s after it
  arrives); afterwards the final posture holds (beta = Pf, N = c_rest). Refused (counted and
  logged, the current command holds) when its start posture beta[0] is more than
  ``program_start_tolerance`` (5 deg) from the joint angle at its arrival: the topic is transient
  local, so a restarted plant receives the last program again, planned from wherever the joint
  was then. Refused too with more than ``plant.MAX_PROGRAM_SAMPLES`` (100000) samples, lasting
  more than ``plant.MAX_PROGRAM_DURATION`` (60 s, t[-1] - t[0]) or starting later than that.
* ``/spinal_plant/descending_command`` (std_msgs/Float64MultiArray, data [beta, N]): streamed
  commands for external controllers; if none arrives for ``command_timeout`` seconds the plant
  holds (beta = last beta, N = c_rest). The latest command source (program or stream) wins.
* ``/spinal_plant/external_torque`` (std_msgs/Float64, N*m, flexion positive).

Publications, every tick (``publish_rate``) that integrated at least one step (so the stamps
increase strictly; a tick right after a late one may find nothing to integrate):

* ``/joint_states`` (sensor_msgs/JointState): joint ``elbow``, position [rad], velocity [rad/s],
  effort = net muscle torque T [N*m]; stamped with the simulated instant of the sample.
* ``/spinal_plant/state`` (std_msgs/Float64MultiArray, 1-D, :data:`STATE_LAYOUT`):
  beta, N, c, u_f, u_e, K_f, K_e, sigma, torque (applied commands after the safety clamps).

Once a second: ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, status ``spinal_plant``) with
the counters (late cycles, rejected messages, skipped time, watchdog timeouts), the command mode,
the simulated time, the lag behind the clock and ``program_start_stamp`` (the joint-state stamp
of the last program's t = 0, to align executed and planned trajectories); level WARN while late
cycles or rejections keep occurring.

Timing: each tick integrates whole fixed steps up to the node clock (a late tick catches up with
extra steps; the step never stretches; :attr:`SpinalPlantNode.clock_lag` is how far the
simulation is behind the clock afterwards, less than one step). A tick that comes more than 1.5
periods after the previous one is counted as late. If the simulation is more than
:data:`MAX_CATCH_UP` (0.5 s) behind, it skips ahead instead: the gap is added to
``skipped_time`` and not integrated (the simulation pauses, a running program resumes where it
was). With ``simulated_time_per_tick`` > 0 every tick advances the simulation by exactly that
time instead (deterministic, faster or slower than real time).

Malformed messages are rejected, counted (:attr:`SpinalPlantNode.rejected_messages`) and
logged with a throttled warning; the node keeps running.

Rest-posture stability (:mod:`elbow_motor_program.core.stability`): the margin of the holding
posture is computed at start and on every model-parameter change, logged, and reported in
``/diagnostics`` (``rest_growth_rate``, ``rest_damping_ratio``, ``rest_r_limit``, ...). Parameters
whose rest posture is unstable (e.g. r_f = r_e = 3, c_rest = 0.2) are refused with a reason naming
r, c_rest and the limit (at start: the node does not start), unless ``allow_unstable_rest`` is
true: then they run, with an error in the log and diagnostics at level ERROR.
"""

import math
import threading

from rclpy.node import Node
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension

from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.parameters import PARAMETER_SPECS
from elbow_motor_program.core.plant import (COMMAND_TIMEOUT, OPTION_PARAMETERS, OPTION_RANGES, PlantOptions,
                    PlantSimulator)
from elbow_motor_program.core.arrays import multiarray_to_matrix
from elbow_motor_program.core.stability import rest_stability
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.qos import PROGRAM_QOS
from elbow_motor_program.ros.parameters import (check_model_parameter_change, declare_model_parameters,
                             float_descriptor, model_parameters_of)
from elbow_motor_program.core.names import (COMMAND_TOPIC, DIAGNOSTICS_TOPIC, JOINT_NAME, JOINT_STATES_TOPIC,
                     PROGRAM_TOPIC, STATE_LAYOUT, STATE_TOPIC, TORQUE_TOPIC)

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
}


class SpinalPlantNode(Node):
    """The plant simulator as a node (see the module docstring for topics and timing)."""

    def __init__(self, **node_options):
        super().__init__("spinal_plant", **node_options)
        declare_model_parameters(self)
        for name, (default, unit, low, high, description, read_only) in NODE_PARAMETERS.items():
            descriptor = float_descriptor(description, unit, low, high)
            descriptor.read_only = read_only
            self.declare_parameter(name, float(default), descriptor)
        self._declare_rest_stability_parameter()
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        self._lock = threading.Lock()
        params = model_parameters_of(self)
        initial_position = check_range("initial_position", self._value("initial_position"),
                                       params.theta_min, params.theta_max, unit="rad")
        self.plant = PlantSimulator(params, self._plant_options(), initial_position)
        self.rejected_messages = 0
        self.late_cycles = 0
        self.skipped_time = 0.0
        self.clock_lag = 0.0  # s the simulation is behind the clock after the last catch-up
        self._period = 1.0 / self._value("publish_rate")
        self._time_per_tick = self._value("simulated_time_per_tick")
        self._ticks = 0
        self._origin_ns = None  # node-clock time of simulated t = 0: the first tick or input
        self.program_start_stamp = math.nan  # joint-state stamp [s] of the last program's t = 0
        self._last_tick_ns = None
        self._reported_timeouts = 0
        self._published_t = None  # simulated time of the last published sample
        self._check_rest_stability_at_start()

        self._joint_state = JointState(name=[JOINT_NAME], position=[0.0], velocity=[0.0],
                                       effort=[0.0])
        self._state = Float64MultiArray()
        self._state.layout.dim = [MultiArrayDimension(
            label=",".join(STATE_LAYOUT), size=len(STATE_LAYOUT), stride=len(STATE_LAYOUT))]
        self._joint_publisher = self.create_publisher(JointState, JOINT_STATES_TOPIC, 10)
        self._state_publisher = self.create_publisher(Float64MultiArray, STATE_TOPIC, 10)
        self.create_subscription(Float64MultiArray, PROGRAM_TOPIC, self._on_program, PROGRAM_QOS)
        self.create_subscription(Float64MultiArray, COMMAND_TOPIC, self._on_command, 10)
        self.create_subscription(Float64, TORQUE_TOPIC, self._on_torque, 10)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, 10)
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
        changes = {p.name: p.value for p in parameters}
        try:
            for name, value in changes.items():
                if name in NODE_PARAMETERS:
                    _, unit, low, high, _, _ = NODE_PARAMETERS[name]
                    check_range(name, value, low, high, unit=unit)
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

    # -- rest-posture stability (core.stability; see docs/plant.md) ----------------------------
    def _declare_rest_stability_parameter(self):
        self.declare_parameter(ALLOW_UNSTABLE_REST, False, ParameterDescriptor(description=(
            "accept model parameters whose rest posture is unstable (the plant then cannot hold "
            "still: it oscillates); logged as an error and reported in /diagnostics")))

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

    # -- inputs --------------------------------------------------------------------------------
    def _reject(self, what, error):
        self.rejected_messages += 1
        self.get_logger().warning(
            f"rejected {what} ({self.rejected_messages} rejected so far): {error}",
            throttle_duration_sec=WARNING_THROTTLE)

    def follow_clock(self, now_ns=None):
        """In real time, integrate whole steps up to the node clock (``now_ns``, default: now) so
        that an input takes effect at its arrival; if the simulation is more than MAX_CATCH_UP
        behind, skip ahead instead: the gap is added to ``skipped_time`` and not integrated.
        Call with the lock held. Does nothing with ``simulated_time_per_tick`` > 0."""
        if self._time_per_tick > 0.0:
            return
        if now_ns is None:
            now_ns = self.get_clock().now().nanoseconds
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
        try:
            commands = multiarray_to_matrix(message, rows=3)
            with self._lock:
                self.follow_clock()
                self.plant.load_program(commands)
                self.program_start_stamp = self._stamp_ns(self.plant.t) * 1e-9
        except InvalidInputError as error:
            self._reject("program", error)
            return
        self.get_logger().info(
            f"executing a program of {commands.shape[1]} samples over "
            f"{commands[0, -1] - commands[0, 0]:.3f} s to {math.degrees(commands[1, -1]):.1f} deg, "
            f"starting at stamp {self.program_start_stamp:.6f} s")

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
            self._origin_ns = now_ns
        interval_ns = now_ns - (self._last_tick_ns or now_ns)
        self._last_tick_ns = now_ns
        if interval_ns > LATE_FACTOR * self._period * 1e9:
            self.late_cycles += 1
            self.get_logger().warning(
                f"late tick: {interval_ns * 1e-6:.1f} ms after the previous one "
                f"({self.late_cycles} late so far); catching up",
                throttle_duration_sec=WARNING_THROTTLE)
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
            name="spinal_plant", hardware_id="simulated elbow",
            message="late cycles or rejected inputs since the last report" if worsening else "ok",
            values=[KeyValue(key=key, value=f"{value:g}") for key, value in counters.items()]
            + [KeyValue(key="mode", value=self.plant.mode),
               KeyValue(key="simulated_time", value=f"{self.plant.t:.6f}"),
               KeyValue(key="clock_lag", value=f"{self.clock_lag:.6f}"),
               KeyValue(key="program_start_stamp", value=f"{self.program_start_stamp:.9f}")])
        self._report_rest_stability(status)
        self._diagnostics_publisher.publish(
            DiagnosticArray(header=self._joint_state.header, status=[status]))

    @property
    def counters(self):
        """Diagnostics: rejected messages, late ticks, skipped time [s], watchdog timeouts."""
        return {"rejected_messages": self.rejected_messages, "late_cycles": self.late_cycles,
                "skipped_time": self.skipped_time,
                "watchdog_timeouts": self.plant.watchdog_timeouts}

    def destroy_node(self):
        """Destroy the node, then log the counters (to the console: rosout is gone by then)."""
        result = super().destroy_node()
        self.get_logger().info(f"stopped at t = {self.plant.t:.3f} s: {self.counters}")
        return result


def main(args=None):
    """Run the node until Ctrl-C, SIGTERM or an external shutdown; 1 on an invalid configuration."""
    return run_node(SpinalPlantNode, "spinal_plant", args)


if __name__ == "__main__":
    raise SystemExit(main())
