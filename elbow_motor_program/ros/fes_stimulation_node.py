"""ROS 2 node ``fes_stimulation``: the program's muscle drives as stimulation pulses (FES).

    fes_stimulation [--ros-args --params-file config/fes_stimulation.yaml -p calibration_file:=FILE]

Names are node-relative (a namespace moves them; defaults in the root namespace):

* subscribes ``motor_program/program`` (MotorProgram, reliable, transient local): each program
  is converted whole (:mod:`elbow_motor_program.core.outputs.stimulation`: drives u_f, u_e of the
  planned movement, from the full planned state the message carries, through the inverse
  recruitment curves) and run from its ``header.stamp`` on the node clock (required: a zero
  stamp, one more than ``max_start_delay`` in the past and one more than ``max_start_ahead``
  ahead are refused, so a late joiner never stimulates an old program; a program converted
  after its t = 0 starts late, never in its middle; one stamped after the next pulse of a running
  program, such as a closed-loop replan, is spliced in); refused whole, with the reason in the
  log and on ``~/status``, if a pulse would exceed a limit or a step bound, if it is stale, for
  another joint, or while not armed. The conversion runs off the pulse executor (``conversion``:
  a worker process by default, :mod:`~elbow_motor_program.core.outputs.stimulation.conversion`),
  so the running program's pulses keep their time; a program that a stop overtakes during its
  conversion is dropped. Hold updates of the closed loop (``purpose`` HOLD) are not stimulated
  (the final posture's pulses hold the limb); they feed the watchdog;
* subscribes ``motor_program/heartbeat`` (std_msgs/Header): feeds the watchdog;
* subscribes ``joint_states`` (sensor_msgs/JointState) with ``hold_feedback``: the measured
  angle the hold is balanced on (:mod:`~elbow_motor_program.core.outputs.stimulation.hold`);
* service ``~/arm`` (std_srvs/SetBool): nothing is stimulated before ``data: true`` (or the
  parameter ``armed``); ``data: false`` ramps every channel to zero and refuses programs;
* service ``~/stop`` (std_srvs/Trigger): stop or cancel, ramps every channel to zero within
  ``ramp_down_time``;
* publishes ``~/command`` (StimulationCommand) at ``frequency`` while a program runs, holds or
  ramps down, each stamped with its pulse instant (program start + k / frequency) and sent
  ``publish_lead`` before it; after a movement the final posture's pulses (the model's hold,
  co-contraction c_rest, balanced on the measured angle with ``hold_feedback``) go on until
  told otherwise (``hold_after_end`` = 0) or for
  ``hold_after_end``; every stop path (``~/stop``, the watchdog, a stale, late or refused
  program, disarming, SIGINT, SIGTERM, an exception) ends with an explicit zero command on every
  channel, sent and logged (on a signal or an exception: the ramp as far as the stop's grace
  allows, then the zero at once);
* publishes ``~/status`` (StimulationStatus, reliable, transient local): ARMED, DISARMED,
  STARTED, ENDED, STOPPED, REFUSED, OFF with the program's id and a sentence.

Parameters: :data:`SCHEMA` (one table; the model parameters as every node has them) and the
calibration from ``calibration_file`` (YAML, see config/fes_calibration.yaml; empty: the
installed example) with read-only parameters ``calibration.<channel>.<field>`` that override it.
Invalid calibrations stop the node at start with a sentence naming the field and its unit. Runs
on a SingleThreadedExecutor (see the README's FES section for the measured pulse timing).
"""

import threading
import time
from collections import deque
from dataclasses import dataclass

from elbow_motor_program_interfaces.msg import MotorProgram, StimulationCommand, StimulationStatus
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from std_srvs.srv import SetBool, Trigger

from elbow_motor_program.core import names
from elbow_motor_program.core.arrays import program_commands, program_states
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.outputs.stimulation import (
    CHANNEL_UNITS,
    DRIVE_DESIGNS,
    OPTION_RANGES,
    StimulatedHold,
    StimulatedHoldGains,
    StimulationOptions,
    Stimulator,
    calibration_to_dict,
    load_calibration,
    with_overrides,
)
from elbow_motor_program.core.outputs.stimulation.conversion import CONVERSIONS, Converter
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.parameter_schema import Entry, Schema, model_entries
from elbow_motor_program.ros.parameters import model_parameters_of
from elbow_motor_program.ros.qos import PROGRAM_INPUT_QOS, STATUS_QOS
from elbow_motor_program.ros.stimulation_common import (
    example_calibration,
    status_message,
)

STATES = {"running": StimulationCommand.RUNNING, "holding": StimulationCommand.HOLDING,
          "ramping": StimulationCommand.RAMPING_DOWN, "off": StimulationCommand.OFF}
LATENESS_HISTORY = 100_000  # pulses kept for timing statistics
MAX_PUBLISH_LEAD = 0.1  # s; further bounded by one pulse period
#: How long the shutdown's ramp may take before the zero is sent at once [s] (run_node's stop
#: grace is 1 s).
SHUTDOWN_RAMP_LIMIT = 0.6

_OPTION_DESCRIPTIONS = {
    "frequency": "stimulation pulse rate",
    "ramp_down_time": "every channel reaches zero within this time of a stop, a refusal, a stale "
                      "program or a watchdog timeout",
    "hold_after_end": "the final posture's pulses continue this long after a program, then ramp; "
                      "0: until told otherwise (stop, next program, watchdog, disarm)",
    "watchdog_timeout": "ramp down after this silence of motor_program/heartbeat and programs",
    "max_start_delay": "a program whose t = 0 lies further in the past at arrival is stale",
    "max_start_ahead": "a program whose t = 0 lies further ahead at arrival is refused",
    "max_lateness": "ramp down when a pulse is this late",
}
#: The node's parameters, one table (the model's entries come from core.model.parameters).
SCHEMA = Schema("fes_stimulation", [
    *model_entries(),
    Entry("joint_name", names.JOINT_NAME,
          "the joint stimulated; programs for other joints are refused", read_only=True),
    *(Entry(name, float(getattr(StimulationOptions, name)), _OPTION_DESCRIPTIONS[name], unit,
            low, high, read_only=True) for name, (unit, low, high) in OPTION_RANGES.items()),
    Entry("drive_design", DRIVE_DESIGNS[0],
          "how pulse drives are chosen: matched (period means corrected so that the model's "
          "stimulated muscles follow the planned movement) or period_mean", read_only=True,
          choices=DRIVE_DESIGNS),
    Entry("publish_lead", 0.0,
          "send each pulse this long before its instant (its stamp): for receivers that act at "
          "the stamp, such as spinal_plant with stimulated muscles or fes_device; 0: at the "
          "instant, for stimulators that fire on arrival", "s", 0.0, MAX_PUBLISH_LEAD,
          read_only=True),
    Entry("armed", False,
          "start armed (otherwise nothing is stimulated before ~/arm with data: true)",
          read_only=True),
    Entry("calibration_file", "",
          "YAML calibration of the channels (empty: the installed example); each field of a "
          "channel is also a read-only parameter calibration.<channel>.<field> that overrides "
          "the file", read_only=True),
    Entry("hold_feedback", True,
          "after a movement, balance the hold's co-contraction on the measured joint angle "
          "(joint_states, joint joint_name): with the muscles stimulated, co-contraction alone "
          "has no positional stiffness (core.outputs.stimulation.hold); false, or no joint state "
          "fresher than hold_max_age: the final posture's constant pulses", read_only=True),
    Entry("hold_gain", StimulatedHoldGains.gain,
          "stimulated hold: beta - theta per rad of posture error (the fraction of eq. (6)'s "
          "reflex)", "-", 0.0, 1.0, read_only=True),
    Entry("hold_integral_gain", StimulatedHoldGains.integral_gain,
          "stimulated hold: integral action on the posture error", "1/s", 0.0, 10.0,
          read_only=True),
    Entry("hold_max_age", StimulatedHoldGains.max_age,
          "stimulated hold: an older joint angle is not used (then the constant pulses)", "s",
          0.01, 5.0, read_only=True),
    Entry("conversion", CONVERSIONS[0],
          "where programs are converted to pulses while others are stimulated: process (a "
          "worker process, warmed up at start), thread (a worker thread) or executor (on the "
          "pulse executor: a conversion delays the pulses due meanwhile)", read_only=True,
          choices=CONVERSIONS),
], open_prefixes=("calibration.",))


@dataclass(frozen=True)
class _Job:
    """A program handed to the converter: its id, t = 0 and arrival (stimulator time), length,
    model hashes (the program's and this node's) and the stop generation it arrived in."""

    program_id: str
    start: float
    arrival: float
    duration: float
    model_hash: str
    digest: str
    generation: int


class FesStimulationNode(Node):
    """Programs in, stimulation pulses out; thin: convert, declare, call core.stimulation."""

    def __init__(self, **node_options):
        super().__init__("fes_stimulation", **node_options)
        values = SCHEMA.declare(self)
        self.joint_name = values["joint_name"]
        self.options = StimulationOptions(**{name: values[name] for name in OPTION_RANGES})
        self.drive_design = values["drive_design"]
        self.publish_lead = values["publish_lead"]
        if not 0.0 <= self.publish_lead < self.options.period:
            raise InvalidInputError(
                f"publish_lead = {self.publish_lead:g} s must lie in [0, {self.options.period:g}) s "
                f"(one pulse period at {self.options.frequency:g} Hz: one pulse in flight at most)")
        self.calibration = self._declare_calibration()
        self.hold = None
        if values["hold_feedback"]:
            self.hold = StimulatedHold(self.calibration, model_parameters_of(self),
                                       self.options.frequency, StimulatedHoldGains(
                                           values["hold_gain"], values["hold_integral_gain"],
                                           values["hold_max_age"]))
        self.stimulator = Stimulator(self.calibration, self.options,  # checks the ramp
                                     hold=self.hold)
        self._hold_mode = None  # whether the hold last used the measured angle (logged on change)
        self._lock = threading.RLock()  # the stimulator: executor callbacks and the shutdown
        self._closing = False
        self.statuses = []  # StimulationStatus sent (for tests)
        self.lateness = []  # s, actual - due, per pulse sent
        self.refusals = []  # sentences
        self._origin_ns = self.get_clock().now().nanoseconds  # t = 0 of the stimulator's clock
        self._pulse_timer = None
        self.conversion_times = []  # s per program converted
        self.holds_ignored = 0  # hold updates of the closed loop (purpose HOLD)
        self._latest_id = ""  # the last program taken (holds too): what a continuation names
        self._ignoring_holds = False
        self._generation = 0  # counts stops: a program converting across one is dropped
        self._done = deque()  # (job, schedule or error, seconds) converted, to be loaded
        self._conversion_done = self.create_guard_condition(self._load_converted)
        self._converter = Converter(values["conversion"], model_parameters_of(self),
                                    self.options.frequency)

        declared = names.declared
        self._publisher = self.create_publisher(StimulationCommand, declared("stimulation_command"),
                                                10)
        self._command = StimulationCommand(channels=self.calibration.names,
                                           muscles=[c.muscle for c in self.calibration.channels],
                                           frequency=self.options.frequency)
        self._status = self.create_publisher(StimulationStatus, declared("stimulation_status"),
                                             STATUS_QOS)
        self.create_service(SetBool, declared("stimulation_arm"), self._on_arm)
        # a group of its own: on a MultiThreadedExecutor (the benchmark's variant) a conversion
        # on the executor ("executor") then runs beside the pulse timer
        self.create_subscription(MotorProgram, names.relative("program"), self._on_program,
                                 PROGRAM_INPUT_QOS, callback_group=MutuallyExclusiveCallbackGroup())
        self.create_subscription(Header, names.relative("heartbeat"), self._on_heartbeat, 10)
        if self.hold is not None:
            self.create_subscription(JointState, names.relative("joint_states"),
                                     self._on_joint_state, 10)
        self.create_service(Trigger, declared("stimulation_stop"), self._on_stop)
        self.get_logger().info(
            f"ready: {len(self.calibration.channels)} channels "
            f"({', '.join(f'{c.name}: {c.muscle}' for c in self.calibration.channels)}), "
            f"{self.options.frequency:g} Hz, ramp to zero within {self.options.ramp_down_time:g} s, "
            f"commands on {self._publisher.topic_name}")
        if values["armed"]:
            with self._lock:
                self.stimulator.arm(self._now())
            self._report()
        else:
            self.get_logger().info("not armed: nothing is stimulated until ~/arm (data: true)")

    # -- calibration ----------------------------------------------------------------------------
    def _declare_calibration(self):
        """The file's calibration with the calibration.<channel>.<field> parameters applied."""
        path = self.get_parameter("calibration_file").value
        if not path:
            path = example_calibration()
            self.get_logger().warning(f"no calibration_file given: using the example {path}; "
                                      "calibrate on the subject before real use")
        calibration = load_calibration(path)
        overrides = {}
        for channel, fields in calibration_to_dict(calibration)["channels"].items():
            for field, value in fields.items():
                unit = CHANNEL_UNITS.get(field)
                descriptor = ParameterDescriptor(
                    description=f"calibration of channel {channel}: {field}"
                                + (f" [{unit}]" if unit else ""), read_only=True)
                given = self.declare_parameter(f"calibration.{channel}.{field}", value,
                                               descriptor).value
                if given != value:
                    overrides[f"{channel}.{field}"] = given
        return with_overrides(calibration, overrides) if overrides else calibration

    # -- clock ------------------------------------------------------------------------------------
    def _now(self):
        """Stimulator time [s]: node clock since the node started."""
        return (self.get_clock().now().nanoseconds - self._origin_ns) * 1e-9

    def _stamp_ns(self, t):
        return self._origin_ns + int(round(t * 1e9))

    # -- inputs ------------------------------------------------------------------------------------
    def _on_heartbeat(self, _message):
        with self._lock:
            self.stimulator.feed(self._now())

    def _on_joint_state(self, message):
        """The measured angle and velocity of this joint, for the stimulated hold (stamped: its
        age counts)."""
        try:
            k = list(message.name).index(self.joint_name)
            theta = float(message.position[k])
            theta_dot = float(message.velocity[k]) if len(message.velocity) > k else 0.0
        except (ValueError, IndexError):
            return
        stamp = message.header.stamp
        t = (stamp.sec * 1_000_000_000 + stamp.nanosec - self._origin_ns) * 1e-9
        with self._lock:
            self.hold.measure(t, theta, theta_dot)

    def _on_program(self, message):
        """Check the program (arm, stamp, joint, freshness) and hand it to the converter
        (``conversion``): the running program's pulses go on meanwhile; :meth:`_load_converted`
        loads the schedule on this executor. A hold update of the closed loop (purpose HOLD) is
        not stimulated: the final posture's pulses hold the limb on their own."""
        # a stop is never refused for what it continues: the stimulation must stop
        if (message.supersedes and message.purpose != MotorProgram.STOP
                and message.supersedes != self._latest_id):
            self._refuse_continuation(message)
            return
        if message.purpose == MotorProgram.HOLD:
            self._on_hold(message)
            return
        self._ignoring_holds = False
        with self._lock:
            if self._closing:
                return
            now = self._now()
            stamp = message.header.stamp
            stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
            start = (stamp_ns - self._origin_ns) * 1e-9
            program_id = message.program_id
            try:
                if stamp_ns == 0:
                    raise InvalidInputError("program has no start stamp (header.stamp = 0): every "
                                            "program for execution must say when its t = 0 is")
                if message.joint_name and message.joint_name != self.joint_name:
                    raise InvalidInputError(f"program is for joint {message.joint_name!r}; this "
                                            f"node stimulates {self.joint_name!r}")
                self.stimulator.check_start(start, now)
                params = model_parameters_of(self)
                commands = program_commands(message)
                states = program_states(message)
            except InvalidInputError as error:
                self.stimulator.refuse(now, str(error), program_id)
                self._refuse(error)
                return
            self._latest_id = program_id
            job = _Job(program_id, start, now, float(commands[0, -1] - commands[0, 0]),
                       message.model_hash, params.digest(), self._generation)
            previous = self.stimulator.values_before(start)
        self._converter.submit(job, self._converted, commands=commands, states=states,
                               params=params, calibration=self.calibration,
                               frequency=self.options.frequency, previous=previous,
                               design=self.drive_design)
        if self._converter.mode == "executor":
            self._load_converted()

    def _refuse_continuation(self, message):
        """A replan that continues a program (``supersedes``) after another source's program
        came in between: not stimulated, and what runs goes on (as the plant does); a hold
        update of that kind is dropped without a word (heartbeats feed the watchdog)."""
        if message.purpose == MotorProgram.HOLD:
            return
        reason = (f"program continues program {message.supersedes!r}, but the last program "
                  f"taken here is {self._latest_id or '(none)'!r} (another source's came in "
                  f"between, or that one was refused): not stimulated")
        with self._lock:
            self.stimulator.refuse(self._now(), reason, message.program_id, stop=False)
            self._refuse(InvalidInputError(reason))

    def _on_hold(self, message):
        """A hold update of the closed loop: upstream is alive (the watchdog is fed), nothing
        else changes (logged once per run of them)."""
        if message.joint_name and message.joint_name != self.joint_name:
            return
        self._latest_id = message.program_id
        with self._lock:
            self.stimulator.feed(self._now())
        self.holds_ignored += 1
        if not self._ignoring_holds:
            self._ignoring_holds = True
            first = message.program_id or "(no id)"
            self.get_logger().info(
                f"hold updates of the closed loop (purpose HOLD, first {first}) are not "
                f"stimulated: the final posture's pulses hold the limb")

    def _converted(self, job, result, seconds):
        """A conversion finished (in the converter's thread): to the executor."""
        self._done.append((job, result, seconds))
        if self._converter.mode != "executor":
            self._conversion_done.trigger()

    def _load_converted(self):
        """Load each converted program (on the executor): refused with a sentence if it cannot be
        stimulated, dropped if a stop, a disarm or the shutdown came during its conversion."""
        while self._done:
            job, result, seconds = self._done.popleft()
            self.conversion_times.append(seconds)
            with self._lock:
                if self._closing:
                    return
                now = self._now()
                refused = self.stimulator.refused
                try:
                    if job.generation != self._generation:
                        self.stimulator.refuse(now, "a stop came during its conversion: not "
                                                    "stimulated", job.program_id, stop=False)
                        raise InvalidInputError("a stop came during its conversion")
                    if isinstance(result, InvalidInputError):
                        raise result
                    # staleness is judged at arrival; a program that is late (or converted after
                    # its t = 0) starts late, never in its middle, as the plant does
                    self.stimulator.load(result, job.start, job.arrival,
                                         earliest=now + self.publish_lead,
                                         program_id=job.program_id)
                except InvalidInputError as error:
                    if self.stimulator.refused == refused:  # not refused by the stimulator itself
                        self.stimulator.refuse(now, str(error), job.program_id)
                    self._refuse(error)
                    continue
                if job.model_hash and job.model_hash != job.digest:
                    self.get_logger().warning(
                        f"program planned with other model parameters (model_hash "
                        f"{job.model_hash} vs {job.digest}): its drives are derived with "
                        f"this node's parameters")
                self.get_logger().info(
                    f"stimulating program {job.program_id or '(no id)'} of {job.duration:.3f} s: "
                    f"{result.values.shape[1]} pulses from t = {max(job.start, now):.4f} s "
                    f"(converted in {1e3 * seconds:.1f} ms, {self._converter.mode})")
                self._align(self.stimulator.next_time())
            self._report()

    def _refuse(self, error):
        self.refusals.append(str(error))
        self._align(self.stimulator.next_time())
        self._report()

    def _on_stop(self, _request, response):
        with self._lock:
            self._generation += 1
            self.stimulator.stop(self._now(), "stop requested")
            self._align(self.stimulator.next_time())
            response.success = True
            response.message = ("ramping every channel to zero within "
                                f"{self.options.ramp_down_time:g} s"
                                if self.stimulator.state != "idle" else "not stimulating")
        self._report()
        return response

    def _on_arm(self, request, response):
        with self._lock:
            if request.data:
                self.stimulator.arm(self._now())
                response.message = "armed: programs are stimulated from now on"
            else:
                self._generation += 1
                self.stimulator.disarm(self._now(), "disarmed (~/arm data: false)")
                self._align(self.stimulator.next_time())
                response.message = "disarmed: every channel ramps to zero; programs are refused"
            response.success = True
        self._report()
        return response

    def _report(self):
        """Publish and log the stimulator's events (StimulationStatus on ~/status)."""
        with self._lock:
            events = self.stimulator.take_events()
            state, armed = self.stimulator.state, self.stimulator.armed
        for event, program_id, text in events:
            message = status_message(self, event, program_id, state, armed, text)
            self.statuses.append(message)
            self._status.publish(message)
            line = f"{event}{' ' + program_id if program_id else ''}: {text}"
            if event in ("refused", "stopped"):  # one severity per call site (rclpy)
                self.get_logger().warning(line)
            else:
                self.get_logger().info(line)

    # -- pulses ------------------------------------------------------------------------------------
    def _align(self, due):
        """Fire the next pulse at ``due`` (stimulator time; None: no more pulses). One one-shot
        timer per pulse, each set from the due instant, so lateness never accumulates."""
        if self._pulse_timer is not None:
            self.destroy_timer(self._pulse_timer)
            self._pulse_timer = None
        if due is None:
            return
        delay = due - self.publish_lead - self._now()
        if delay <= 0.0:
            self._tick()
            return
        self._pulse_timer = self.create_timer(delay, self._tick)

    def _tick(self):
        with self._lock:
            if self._closing:
                return
            now = self._now()
            if self._pulse_timer is not None:
                self.destroy_timer(self._pulse_timer)
                self._pulse_timer = None
            pulse = self.stimulator.pulse(now)
            if pulse is None:
                return
            if pulse.state == "holding" and self.hold is not None:
                self._log_hold_mode(self.hold.feedback)
            if len(self.lateness) < LATENESS_HISTORY:
                self.lateness.append(now + self.publish_lead - pulse.time)
            self._send(pulse)
            self._align(self.stimulator.next_time())
        self._report()

    def _log_hold_mode(self, feedback):
        if feedback == self._hold_mode:
            return
        self._hold_mode = feedback
        if feedback:
            self.get_logger().info(f"holding {self.stimulator.program_id or '(no id)'}'s final "
                                   f"posture balanced on the measured joint angle")
        else:
            self.get_logger().warning(
                f"holding with the final posture's constant pulses: no joint state of "
                f"{self.joint_name!r} fresher than {self.hold.gains.max_age:g} s on "
                f"{names.relative('joint_states')} (co-contraction alone does not hold a "
                f"stimulated posture: it may drift)")

    def _send(self, pulse):
        command = self._command
        command.header.stamp.sec, command.header.stamp.nanosec = divmod(
            self._stamp_ns(pulse.time), 1_000_000_000)
        command.pulse_width = list(pulse.pulse_width)
        command.current = list(pulse.current)
        command.drive = list(pulse.drives)
        command.state = STATES[pulse.state]
        command.message = pulse.message
        command.program_id = self.stimulator.program_id
        self._publisher.publish(command)

    def before_shutdown(self):
        """Every stop path of the process (SIGINT, SIGTERM, an exception in a callback): ramp
        to zero as far as SHUTDOWN_RAMP_LIMIT allows, then the explicit zero on every channel,
        sent and logged (run_node calls this while the publishers still work)."""
        with self._lock:
            self._closing = True
            self._generation += 1
            self._converter.close()
            if self._pulse_timer is not None:
                self.destroy_timer(self._pulse_timer)
                self._pulse_timer = None
            reason = "node shutting down"
            deadline = self._now() + SHUTDOWN_RAMP_LIMIT
            self.stimulator.stop(self._now(), reason)
            while self.stimulator.state != "idle" and self.stimulator.next_time() <= deadline:
                due = self.stimulator.next_time()
                pause = due - self.publish_lead - self._now()
                if pause > 0:
                    time.sleep(pause)
                self.stimulator.feed(self._now())
                self._send(self.stimulator.pulse(self._now()))
            self._send(self.stimulator.zero(self._now(), reason))
            self.get_logger().info(f"every channel at zero: explicit zero command sent ({reason})")
        self._report()


    def destroy_node(self):
        if getattr(self, "_converter", None) is not None:
            self._converter.close()
        return super().destroy_node()


def main(args=None):
    """Run until Ctrl-C or SIGTERM (single-threaded: the pulse timer keeps its period)."""
    return run_node(FesStimulationNode, "fes_stimulation", args, description=__doc__,
                    exit_process=args is None)


if __name__ == "__main__":
    raise SystemExit(main())

