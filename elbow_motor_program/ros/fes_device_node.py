"""ROS 2 node ``fes_device``: the stimulation commands to a HASOMED P24/I24 (ScienceMode 4).

    fes_device --ros-args -p port:=/dev/ttyACM0 [-p layer:=low_level] \\
        [-p "channel_map:=[biceps=1, triceps=2]"] [-p calibration_file:=FILE]

The protocol and the safety are ROS-free (:mod:`elbow_motor_program.devices.science_mode`); this
node converts messages:

* subscribes ``fes_stimulation/command`` (StimulationCommand): each command is checked whole
  (stamp fresh, channels in ``channel_map``, the calibration's and the device's limits, the step
  per pulse, the frequency) and its pulses written at its stamp (``low_level``) or as a pattern
  update (``mid_level``); a command outside them is refused with a sentence (log and ``~/status``),
  nothing of it is sent and stimulation stops;
* publishes ``~/sent`` (StimulationCommand): what was written to the device, stamped when it was
  written, quantised as encoded (``message``: the layer);
* publishes ``~/status`` (StimulationStatus): REFUSED, STOPPED (the device's stop acknowledged),
  OFF, DEVICE (connected, lost, device error);
* publishes ``/diagnostics`` once a second: device id and firmware, link state, pulses sent,
  refused and late commands, device errors, stops, reconnects, keep-alives;
* service ``~/stop`` (std_srvs/Trigger): stop stimulation now (device stop acknowledged).

On SIGINT, SIGTERM or an exception the device's stop is sent and awaited before the node ends.
It is not a medical device (see the README).
"""

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from elbow_motor_program_interfaces.msg import StimulationCommand, StimulationStatus
from rclpy.node import Node
from std_srvs.srv import Trigger

from elbow_motor_program.core import names
from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.outputs.stimulation import load_calibration
from elbow_motor_program.devices.science_mode import (
    LAYERS,
    OPTION_RANGES,
    BridgeOptions,
    Command,
    ScienceModeBridge,
    parse_channel_map,
)
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.parameter_schema import Entry, Schema
from elbow_motor_program.ros.qos import STATUS_QOS
from elbow_motor_program.ros.stimulation_common import (
    STATUS_EVENTS,
    example_calibration,
    status_message,
)

_DESCRIPTIONS = {
    "watchdog_timeout": "stop stimulating after this silence of fes_stimulation/command",
    "max_lateness": "a command arriving this long after its stamp is late: refused, stop",
    "max_lead": "a command stamped further ahead is refused",
    "keep_alive_period": "a keep-alive packet after this silence towards the device (its "
                         "timeout is about 2 s)",
    "ack_timeout": "the device has stopped answering when an acknowledgement is this late",
    "reconnect_period": "try to reopen the port this often after the link is lost",
}
#: The node's parameters, one table.
SCHEMA = Schema("fes_device", [
    Entry("port", "", "serial device of the P24/I24 (/dev/ttyACM0, or the emulator's link)",
          read_only=True),
    Entry("layer", LAYERS[0],
          "ScienceMode layer: low_level (a pulse per command at its stamp) or mid_level "
          "(pattern updates; the device keeps the period)", read_only=True, choices=LAYERS),
    Entry("channel_map", ["biceps=1", "triceps=2"],
          "command channel name = device channel 1-8", read_only=True),
    Entry("calibration_file", "",
          "the calibration fes_stimulation uses (limits per channel; empty: the installed "
          "example)", read_only=True),
    *(Entry(name, float(getattr(BridgeOptions, name)), _DESCRIPTIONS[name], unit, low, high,
            read_only=True) for name, (unit, low, high) in OPTION_RANGES.items()),
])
EVENT_POLL = 0.02  # s: events and sent pulses published this often


class FesDeviceNode(Node):
    """Stimulation commands in, a ScienceMode 4 device driven (see the module docstring)."""

    def __init__(self, **node_options):
        super().__init__("fes_device", **node_options)
        values = SCHEMA.declare(self)
        if not values["port"]:
            raise InvalidInputError("port is empty: the serial device of the stimulator is "
                                    "required (-p port:=/dev/ttyACM0)")
        path = values["calibration_file"] or example_calibration()
        self.calibration = load_calibration(path)
        channel_map = parse_channel_map(values["channel_map"], self.calibration)
        options = BridgeOptions(layer=values["layer"],
                                **{name: values[name] for name in OPTION_RANGES})
        self.bridge = ScienceModeBridge(values["port"], self.calibration, channel_map, options)
        self.refusals = []
        self.statuses = []
        self._sent = self.create_publisher(StimulationCommand, names.declared("device_sent"), 100)
        self._status = self.create_publisher(StimulationStatus, names.declared("device_status"),
                                             STATUS_QOS)
        self._diagnostics = self.create_publisher(DiagnosticArray, names.resolved("diagnostics"),
                                                  10)
        self.create_subscription(StimulationCommand, names.relative("stimulation_command"),
                                 self._on_command, 100)
        self.create_service(Trigger, names.declared("device_stop"), self._on_stop)
        self.create_timer(EVENT_POLL, self._publish_events)
        self.create_timer(1.0, self._publish_diagnostics)
        self.bridge.start()
        where = (f"{self.bridge.device_id} (firmware {self.bridge.firmware})"
                 if self.bridge.connected else f"no device yet ({self.bridge.last_error})")
        self.get_logger().info(f"ready: {values['layer']} on {values['port']}: {where}; channels "
                               f"{', '.join(f'{k}->{v}' for k, v in channel_map.items())}")

    def _on_command(self, message):
        stamp = message.header.stamp.sec + 1e-9 * message.header.stamp.nanosec
        command = Command(stamp, list(message.channels), list(message.pulse_width),
                          list(message.current), message.frequency, message.program_id,
                          off=message.state == StimulationCommand.OFF)
        try:
            self.bridge.submit(command)
        except InvalidInputError as error:
            self.refusals.append(str(error))  # logged and reported by _publish_events

    def _on_stop(self, _request, response):
        self.bridge.stop("stop requested (~/stop)")
        response.success, response.message = True, "stopping: device stop sent"
        return response

    def _publish_events(self):
        for event, program_id, text in self.bridge.take_events():
            status = status_message(self, event, program_id,
                                    "running" if self.bridge._stimulating else "idle", True, text)
            self.statuses.append(status)
            self._status.publish(status)
            if event in ("refused", "stopped") or (event == "device" and "lost" in text):
                self.get_logger().warning(f"{event}: {text}")
            else:
                self.get_logger().info(f"{event}: {text}")
        for sent, program_id, values, layer in self.bridge.take_sent():
            message = StimulationCommand(channels=list(values), program_id=program_id,
                                         pulse_width=[v[0] for v in values.values()],
                                         current=[v[1] for v in values.values()], message=layer)
            message.header.stamp.sec, message.header.stamp.nanosec = divmod(
                int(round(sent * 1e9)), 1_000_000_000)
            self._sent.publish(message)

    def _publish_diagnostics(self):
        values = self.bridge.diagnostics()
        level = DiagnosticStatus.OK if self.bridge.connected else DiagnosticStatus.ERROR
        status = DiagnosticStatus(level=level, name=self.get_fully_qualified_name(),
                                  hardware_id=values["device_id"] or values["port"],
                                  message=f"link {values['link']}"
                                          + (f": {values['last_error']}" if values["last_error"]
                                             else ""),
                                  values=[KeyValue(key=k, value=v) for k, v in values.items()])
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics.publish(array)

    def before_shutdown(self):
        """Every stop path: the device's stop sent and acknowledged, the port closed."""
        acknowledged = self.bridge.shutdown("node shutting down")
        self._publish_events()
        self.get_logger().info("device stop acknowledged, port closed" if acknowledged else
                               "device stop NOT acknowledged (link lost); port closed")

    def destroy_node(self):
        if self.bridge._running:
            self.bridge.shutdown("node destroyed")
        super().destroy_node()


assert set(STATUS_EVENTS) >= {"refused", "stopped", "off", "device"}


def main(args=None):
    """Run until Ctrl-C or SIGTERM."""
    return run_node(FesDeviceNode, "fes_device", args, description=__doc__,
                    exit_process=args is None)


if __name__ == "__main__":
    raise SystemExit(main())
