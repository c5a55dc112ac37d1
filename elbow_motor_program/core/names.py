"""Names of the chain's nodes, topics and service, in one place (ROS-free: the recording tools use
them as well as the nodes).

Every name is declared node-relative, as ROS conventions ask, so that a namespace moves the whole
chain (``--ros-args -r __ns:=/left_arm``): the planner's private names are ``~/...``, the plant
subscribes to the planner's program as ``motor_program/program`` (relative to its namespace) and
publishes ``joint_states``. Two names stay absolute by ROS convention: ``/diagnostics`` (what a
diagnostic aggregator reads; the status name carries the node's full name) and
``/parameter_events`` (rclpy's own).

:data:`NAMES` maps a key to (owning node, name as declared); :func:`relative` gives the name any
node of the same namespace uses, :func:`resolved` the absolute name in a namespace. The
``*_TOPIC`` constants are the defaults in the root namespace (``/motor_program/plan`` etc.).
"""

PLANNER_NODE = "motor_program"
PLANT_NODE = "spinal_plant"
RECORDER_NODE = "motor_program_recorder"
STIMULATION_NODE = "fes_stimulation"
DEVICE_NODE = "fes_device"
JOINT_NAME = "elbow"  # the joint in joint_states

#: key -> (owning node, name as that node declares it)
NAMES = {
    "plan_service": (PLANNER_NODE, "~/plan"),
    "plan_request": (PLANNER_NODE, "~/plan/request"),
    "plan_response": (PLANNER_NODE, "~/plan/response"),
    "program": (PLANNER_NODE, "~/program"),
    "planned": (PLANNER_NODE, "~/planned"),
    "joint_trajectory": (PLANNER_NODE, "~/joint_trajectory"),
    "impedance": (PLANNER_NODE, "~/impedance"),
    "heartbeat": (PLANNER_NODE, "~/heartbeat"),
    "execute": (PLANNER_NODE, "~/execute"),
    "execute_rejected": (PLANNER_NODE, "~/execute/rejected"),
    "stimulation_command": (STIMULATION_NODE, "~/command"),
    "stimulation_stop": (STIMULATION_NODE, "~/stop"),
    "stimulation_status": (STIMULATION_NODE, "~/status"),
    "stimulation_arm": (STIMULATION_NODE, "~/arm"),
    "device_sent": (DEVICE_NODE, "~/sent"),
    "device_status": (DEVICE_NODE, "~/status"),
    "device_stop": (DEVICE_NODE, "~/stop"),
    "joint_states": (PLANT_NODE, "joint_states"),
    "plant_state": (PLANT_NODE, "~/state"),
    "plant_status": (PLANT_NODE, "~/status"),
    "descending_command": (PLANT_NODE, "~/descending_command"),
    "external_torque": (PLANT_NODE, "~/external_torque"),
    "recorder_parameters": (RECORDER_NODE, "~/parameters"),
    "diagnostics": (PLANT_NODE, "/diagnostics"),
    "parameter_events": (RECORDER_NODE, "/parameter_events"),
}


def declared(key):
    """The name as its owning node declares it (``~/program``, ``joint_states``, ...)."""
    return NAMES[key][1]


def relative(key):
    """The name relative to the namespace, for any node of the chain (``motor_program/program``);
    absolute names stay absolute."""
    node, name = NAMES[key]
    if name.startswith("~"):
        return node + name[1:]
    return name


def resolved(key, namespace="/"):
    """The absolute name in ``namespace`` (``/left_arm/motor_program/program``)."""
    return resolve(relative(key), namespace)


def resolve(name, namespace="/"):
    """An absolute name of a namespace-relative or absolute ``name`` (no ``~``, no remapping)."""
    if name.startswith("/"):
        return name
    return namespace.rstrip("/") + "/" + name


def node_name(node, namespace="/"):
    """The fully qualified name of a node of the chain in ``namespace``."""
    return resolve(node, namespace)


PLAN_SERVICE = resolved("plan_service")
PLAN_REQUEST_TOPIC = resolved("plan_request")
PLAN_RESPONSE_TOPIC = resolved("plan_response")
PROGRAM_TOPIC = resolved("program")
PLANNED_TOPIC = resolved("planned")
JOINT_TRAJECTORY_TOPIC = resolved("joint_trajectory")
IMPEDANCE_TOPIC = resolved("impedance")
HEARTBEAT_TOPIC = resolved("heartbeat")
EXECUTE_ACTION = resolved("execute")
EXECUTE_REJECTED_TOPIC = resolved("execute_rejected")
STIMULATION_TOPIC = resolved("stimulation_command")
STIMULATION_STOP_SERVICE = resolved("stimulation_stop")
STIMULATION_STATUS_TOPIC = resolved("stimulation_status")
STIMULATION_ARM_SERVICE = resolved("stimulation_arm")
DEVICE_SENT_TOPIC = resolved("device_sent")
DEVICE_STATUS_TOPIC = resolved("device_status")
DEVICE_STOP_SERVICE = resolved("device_stop")
JOINT_STATES_TOPIC = resolved("joint_states")
STATE_TOPIC = resolved("plant_state")
STATUS_TOPIC = resolved("plant_status")
COMMAND_TOPIC = resolved("descending_command")
TORQUE_TOPIC = resolved("external_torque")
DIAGNOSTICS_TOPIC = resolved("diagnostics")
PARAMETERS_TOPIC = resolved("recorder_parameters")
PARAMETER_EVENTS_TOPIC = resolved("parameter_events")

#: Row order of the plant's ``~/state`` (std_msgs/Float64MultiArray, 1-D).
STATE_LAYOUT = ("beta", "N", "c", "u_f", "u_e", "K_f", "K_e", "sigma", "torque")

#: SI units of the plant's signals and of the values on its topics.
UNITS = {"t": "s", "theta": "rad", "theta_dot": "rad/s", "beta": "rad", "N": "-", "c": "-",
         "a_f": "-", "a_e": "-", "u_f": "-", "u_e": "-", "K_f": "N*m/rad", "K_e": "N*m/rad",
         "sigma": "N*m/rad", "torque": "N*m", "position": "rad", "velocity": "rad/s",
         "effort": "N*m", "positions": "rad", "velocities": "rad/s", "accelerations": "rad/s^2",
         "equilibrium": "rad", "stiffness": "N*m/rad", "damping": "N*m*s/rad",
         "feedforward_torque": "N*m", "pulse_width": "s", "current": "A", "frequency": "Hz",
         "drive": "-", "time_from_start": "s"}
