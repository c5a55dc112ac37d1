"""What the two FES nodes (fes_stimulation, fes_device) share in the ROS layer: the installed
example calibration, their parameter tables (one table per node: name, type, default, unit,
range, description, read-only) and the StimulationStatus reports."""

from dataclasses import dataclass
from pathlib import Path

from elbow_motor_program_interfaces.msg import StimulationStatus
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, ParameterType

from elbow_motor_program.core.errors import InvalidInputError

#: StimulationStatus.event of each core event name (core.outputs.stimulation.stimulator.EVENTS,
#: core.devices' bridge events).
STATUS_EVENTS = {"armed": StimulationStatus.ARMED, "disarmed": StimulationStatus.DISARMED,
                 "started": StimulationStatus.STARTED, "ended": StimulationStatus.ENDED,
                 "stopped": StimulationStatus.STOPPED, "refused": StimulationStatus.REFUSED,
                 "off": StimulationStatus.OFF, "device": StimulationStatus.DEVICE}
#: StimulationStatus.state of each stimulator state.
STATUS_STATES = {"idle": StimulationStatus.IDLE, "running": StimulationStatus.RUNNING,
                 "holding": StimulationStatus.HOLDING, "ramping": StimulationStatus.RAMPING_DOWN}


def example_calibration():
    """Path of the installed example calibration (config/fes_calibration.yaml)."""
    from ament_index_python.packages import get_package_share_directory
    return Path(get_package_share_directory("elbow_motor_program")) / "config" / "fes_calibration.yaml"


@dataclass(frozen=True)
class ParameterSpec:
    """One row of a node's parameter table: ``kind`` is bool, int, float, str or list (of
    strings); ``low``/``high`` bound numbers (None: unbounded); the unit goes into the
    description."""

    name: str
    kind: type
    default: object
    unit: str
    low: float
    high: float
    description: str
    read_only: bool = True

    def descriptor(self):
        text = self.description + (f" [{self.unit}]" if self.unit else "")
        descriptor = ParameterDescriptor(description=text, read_only=self.read_only)
        if self.kind is float and self.low is not None:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=float(self.low), to_value=float(self.high), step=0.0)]
        elif self.kind is int and self.low is not None:
            descriptor.integer_range = [IntegerRange(from_value=int(self.low),
                                                     to_value=int(self.high), step=1)]
        if self.kind is list:
            descriptor.type = ParameterType.PARAMETER_STRING_ARRAY
        return descriptor


def declare_parameter_table(node, table):
    """Declare every row of ``table`` on ``node``; returns {name: value}. A value outside its
    range or of the wrong type is one sentence (InvalidInputError)."""
    values = {}
    for spec in table:
        default = list(spec.default) if spec.kind is list else spec.kind(spec.default)
        try:
            value = node.declare_parameter(spec.name, default, spec.descriptor()).value
        except Exception as error:  # rclpy's InvalidParameterValueException, type mismatches
            raise InvalidInputError(f"parameter {spec.name}: {error}") from None
        if spec.kind is list:
            value = [str(v) for v in value]
        values[spec.name] = value
    return values


def status_message(node, event, program_id, state, armed, message):
    """A StimulationStatus stamped now."""
    return StimulationStatus(header=_header(node), event=STATUS_EVENTS[event],
                             program_id=program_id or "", state=STATUS_STATES.get(state, 0),
                             armed=bool(armed), message=message)


def _header(node):
    from std_msgs.msg import Header
    return Header(stamp=node.get_clock().now().to_msg())
