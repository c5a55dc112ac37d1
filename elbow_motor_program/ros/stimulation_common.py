"""What the two FES nodes (fes_stimulation, fes_device) share in the ROS layer: the installed
example calibration and the StimulationStatus reports."""

from pathlib import Path

from elbow_motor_program_interfaces.msg import StimulationStatus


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


def status_message(node, event, program_id, state, armed, message):
    """A StimulationStatus stamped now."""
    return StimulationStatus(header=_header(node), event=STATUS_EVENTS[event],
                             program_id=program_id or "", state=STATUS_STATES.get(state, 0),
                             armed=bool(armed), message=message)


def _header(node):
    from std_msgs.msg import Header
    return Header(stamp=node.get_clock().now().to_msg())
