"""Names of the chain's topics, service and nodes, and the row order of the plant state (ROS-free:
the core's bag tools and replay use them as well as the nodes)."""

PLANNER_NODE = "/motor_program"
PLANT_NODE = "/spinal_plant"
JOINT_NAME = "elbow"  # the joint in /joint_states

PLAN_SERVICE = "/motor_program/plan"
PLAN_REQUEST_TOPIC = "/motor_program/plan/request"
PLAN_RESPONSE_TOPIC = "/motor_program/plan/response"
PROGRAM_TOPIC = "/motor_program/program"
PLANNED_TOPIC = "/motor_program/planned"
JOINT_STATES_TOPIC = "/joint_states"
STATE_TOPIC = "/spinal_plant/state"
COMMAND_TOPIC = "/spinal_plant/descending_command"
TORQUE_TOPIC = "/spinal_plant/external_torque"
DIAGNOSTICS_TOPIC = "/diagnostics"
PARAMETERS_TOPIC = "/recorder/parameters"
PARAMETER_EVENTS_TOPIC = "/parameter_events"

#: Row order of ``/spinal_plant/state`` (std_msgs/Float64MultiArray, 1-D).
STATE_LAYOUT = ("beta", "N", "c", "u_f", "u_e", "K_f", "K_e", "sigma", "torque")

#: SI units of the plant's signals and of the values on its topics.
UNITS = {"t": "s", "theta": "rad", "theta_dot": "rad/s", "beta": "rad", "N": "-", "c": "-",
         "a_f": "-", "a_e": "-", "u_f": "-", "u_e": "-", "K_f": "N*m/rad", "K_e": "N*m/rad",
         "sigma": "N*m/rad", "torque": "N*m", "position": "rad", "velocity": "rad/s",
         "effort": "N*m"}

