"""ROS 2 node ``fes_stimulation``: the program's muscle drives as stimulation pulses (FES).

Names are node-relative (a namespace moves them; defaults in the root namespace):

* subscribes ``motor_program/program`` (MotorProgram, reliable, transient local): each program
  is converted whole (:mod:`elbow_motor_program.core.outputs.stimulation`: drives u_f, u_e of the
  planned movement, from the full planned state the message carries, through the inverse
  recruitment curves) and run from its
  ``header.stamp`` (zero: on arrival; a program converted after its t = 0 starts late, never in
  its middle; one stamped after the next pulse of a running program, such as a closed-loop
  replan, is spliced in: the running one goes on until that instant); refused whole, with the reason
  in the log and on ``~/command``'s ``message``, if a pulse would exceed a limit or a step bound,
  if it is stale or for another joint;
* subscribes ``motor_program/heartbeat`` (std_msgs/Header): feeds the watchdog;
* publishes ``~/command`` (elbow_motor_program_interfaces/msg/StimulationCommand) at
  ``frequency`` while a program runs, holds or ramps down, each stamped with its pulse instant
  (program start + k / frequency: a one-shot timer per pulse, set from its due instant) and sent
  ``publish_lead`` before it (default 0: at the instant, for stimulators that fire on arrival;
  a receiver that acts at the stamp, like spinal_plant with stimulated muscles, gets each pulse
  exactly on time with a lead above the transport delay; a stop then takes effect from the
  first pulse not yet sent);
* ``drive_design`` chooses how a program's drives become pulses
  (:data:`~elbow_motor_program.core.outputs.stimulation.DRIVE_DESIGNS`, default ``matched``);
* service ``~/stop`` (std_srvs/Trigger): stop or cancel, ramps every channel to zero within
  ``ramp_down_time``.

The calibration comes from ``calibration_file`` (YAML, see config/fes_calibration.yaml; empty:
the installed example) and the read-only parameters ``calibration.<channel>.<field>`` declared
from it, which override it (``--ros-args -p calibration.biceps.max_pulse_width:=3e-4``). Invalid
calibrations stop the node at start with a sentence naming the field. Runs on a
SingleThreadedExecutor (a MultiThreadedExecutor delivered a fraction of a 200 Hz topic here,
see the README's FES section for the measured period jitter).
"""

from pathlib import Path

from elbow_motor_program_interfaces.msg import MotorProgram, StimulationCommand
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node
from std_msgs.msg import Header
from std_srvs.srv import Trigger

from elbow_motor_program.core import names
from elbow_motor_program.core.arrays import program_commands, program_states
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.outputs.stimulation import (
    CHANNEL_UNITS,
    DRIVE_DESIGNS,
    OPTION_RANGES,
    StimulationOptions,
    Stimulator,
    calibration_to_dict,
    load_calibration,
    stimulation_schedule,
    with_overrides,
)
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.parameters import declare_model_parameters, float_descriptor, model_parameters_of
from elbow_motor_program.ros.qos import PROGRAM_QOS

#: Descriptions of the timing parameters (units and ranges from core.stimulation.OPTION_RANGES).
OPTION_DESCRIPTIONS = {
    "frequency": "stimulation pulse rate",
    "ramp_down_time": "every channel reaches zero within this time of a stop, a refusal, a stale "
                      "program or a watchdog timeout",
    "hold_after_end": "the final posture's pulses continue this long after a program, then ramp",
    "watchdog_timeout": "ramp down after this silence of motor_program/heartbeat and programs",
    "max_start_delay": "a program whose t = 0 lies further in the past at arrival is stale",
    "max_lateness": "ramp down when a pulse is this late",
}
STATES = {"running": StimulationCommand.RUNNING, "holding": StimulationCommand.HOLDING,
          "ramping": StimulationCommand.RAMPING_DOWN}
LATENESS_HISTORY = 100_000  # pulses kept for timing statistics
MAX_PUBLISH_LEAD = 0.1  # s; further bounded by one pulse period


def example_calibration():
    """Path of the installed example calibration (config/fes_calibration.yaml)."""
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory("elbow_motor_program")) / "config" / "fes_calibration.yaml"


class FesStimulationNode(Node):
    """Programs in, stimulation pulses out; thin: convert, declare, call core.stimulation."""

    def __init__(self, **node_options):
        super().__init__("fes_stimulation", **node_options)
        declare_model_parameters(self)
        self.joint_name = self.declare_parameter("joint_name", names.JOINT_NAME, ParameterDescriptor(
            description="the joint stimulated; programs for other joints are refused",
            read_only=True)).value
        values = {}
        for name, (unit, low, high) in OPTION_RANGES.items():
            descriptor = float_descriptor(OPTION_DESCRIPTIONS[name], unit, low, high)
            descriptor.read_only = True
            values[name] = self.declare_parameter(
                name, float(getattr(StimulationOptions, name)), descriptor).value
        self.options = StimulationOptions(**values)
        self.drive_design = self.declare_parameter("drive_design", DRIVE_DESIGNS[0], ParameterDescriptor(
            description="how pulse drives are chosen: 'matched' (period means corrected so that "
                        "the model's stimulated muscles follow the planned movement) or "
                        "'period_mean'", read_only=True)).value
        if self.drive_design not in DRIVE_DESIGNS:
            raise InvalidInputError(f"drive_design = {self.drive_design!r} is not one of "
                                    f"{', '.join(map(repr, DRIVE_DESIGNS))}")
        lead = float_descriptor("send each pulse this long before its instant (its stamp): for "
                                "receivers that act at the stamp, such as spinal_plant with "
                                "stimulated muscles; 0: at the instant, for stimulators that fire "
                                "on arrival", "s", 0.0, MAX_PUBLISH_LEAD)
        lead.read_only = True
        self.publish_lead = self.declare_parameter("publish_lead", 0.0, lead).value
        if not 0.0 <= self.publish_lead < self.options.period:
            raise InvalidInputError(
                f"publish_lead = {self.publish_lead:g} s must lie in [0, {self.options.period:g}) s "
                f"(one pulse period at {self.options.frequency:g} Hz: one pulse in flight at most)")
        self.calibration = self._declare_calibration()
        self.stimulator = Stimulator(self.calibration, self.options)  # checks the ramp
        self.lateness = []  # s, actual - due, per pulse sent
        self.refusals = []  # sentences
        self._origin_ns = self.get_clock().now().nanoseconds  # t = 0 of the stimulator's clock
        self._pulse_timer = None

        declared = names.declared
        self._publisher = self.create_publisher(StimulationCommand, declared("stimulation_command"),
                                                10)
        self._command = StimulationCommand(channels=self.calibration.names,
                                           muscles=[c.muscle for c in self.calibration.channels],
                                           frequency=self.options.frequency)
        self.create_subscription(MotorProgram, names.relative("program"), self._on_program,
                                 PROGRAM_QOS)
        self.create_subscription(Header, names.relative("heartbeat"), self._on_heartbeat, 10)
        self.create_service(Trigger, declared("stimulation_stop"), self._on_stop)
        self.get_logger().info(
            f"ready: {len(self.calibration.channels)} channels "
            f"({', '.join(f'{c.name}: {c.muscle}' for c in self.calibration.channels)}), "
            f"{self.options.frequency:g} Hz, ramp to zero within {self.options.ramp_down_time:g} s, "
            f"commands on {self._publisher.topic_name}")

    # -- calibration ----------------------------------------------------------------------------
    def _declare_calibration(self):
        """The file's calibration with the calibration.<channel>.<field> parameters applied."""
        path = self.declare_parameter("calibration_file", "", ParameterDescriptor(
            description="YAML calibration of the channels (empty: the installed example)",
            read_only=True)).value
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
        self.stimulator.feed(self._now())

    def _on_program(self, message):
        """Convert the program whole and load it (refused with a sentence if it cannot be
        stimulated). The conversion runs on this node's executor: a long program arriving
        while another is stimulated delays the next pulses by its conversion time (measured:
        65-87 ms for a 1.5 s replan; a worker thread did worse for the GIL, a conversion
        process cost a second of CPU at every start)."""
        now = self._now()
        stamp = message.header.stamp
        stamp_ns = stamp.sec * 1_000_000_000 + stamp.nanosec
        start = now if stamp_ns == 0 else (stamp_ns - self._origin_ns) * 1e-9
        try:
            if message.joint_name and message.joint_name != self.joint_name:
                raise InvalidInputError(f"program is for joint {message.joint_name!r}; this node "
                                        f"stimulates {self.joint_name!r}")
            params = model_parameters_of(self)
            commands = program_commands(message)
            schedule = stimulation_schedule(commands, program_states(message), params,
                                            self.calibration, self.options.frequency,
                                            self.stimulator.values_before(start),
                                            design=self.drive_design)
            # staleness is judged at arrival; a program that is late (or converted after its
            # t = 0) starts late, never in its middle, as the plant does
            self.stimulator.load(schedule, start, now, earliest=self._now() + self.publish_lead)
        except InvalidInputError as error:
            self._refuse(now, error)
            return
        if message.model_hash and message.model_hash != params.digest():
            self.get_logger().warning(
                f"program planned with other model parameters (model_hash {message.model_hash} vs "
                f"{params.digest()}): its drives are derived with this node's parameters")
        self.get_logger().info(
            f"stimulating a program of {commands[0, -1]:.3f} s: {schedule.values.shape[1]} pulses "
            f"from t = {max(start, now):.4f} s (requested start)")
        self._align(self.stimulator.next_time())

    def _refuse(self, now, error):
        self.refusals.append(str(error))
        self.stimulator.stop(now, f"program refused: {error}")
        self.get_logger().warning(f"program refused: {error}")
        self._align(self.stimulator.next_time())

    def _on_stop(self, _request, response):
        self.stimulator.stop(self._now(), "stop requested")
        self._align(self.stimulator.next_time())
        response.success = True
        response.message = ("ramping every channel to zero within "
                            f"{self.options.ramp_down_time:g} s" if self.stimulator.state != "idle"
                            else "not stimulating")
        return response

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
        now = self._now()
        if self._pulse_timer is not None:
            self.destroy_timer(self._pulse_timer)
            self._pulse_timer = None
        pulse = self.stimulator.pulse(now)
        if pulse is None:
            return
        if len(self.lateness) < LATENESS_HISTORY:
            self.lateness.append(now + self.publish_lead - pulse.time)
        command = self._command
        command.header.stamp.sec, command.header.stamp.nanosec = divmod(
            self._stamp_ns(pulse.time), 1_000_000_000)
        command.pulse_width = list(pulse.pulse_width)
        command.current = list(pulse.current)
        command.drive = list(pulse.drives)
        command.state = STATES[pulse.state]
        command.message = pulse.message
        self._publisher.publish(command)
        if self.stimulator.state == "idle":
            self.get_logger().info(f"every channel at zero ({pulse.message})")
        self._align(self.stimulator.next_time())


def main(args=None):
    """Run until Ctrl-C or SIGTERM (single-threaded: the pulse timer keeps its period)."""
    return run_node(FesStimulationNode, "fes_stimulation", args)


if __name__ == "__main__":
    raise SystemExit(main())

