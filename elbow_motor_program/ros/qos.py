"""QoS profiles shared by the nodes, the demo and the tests."""

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

#: Programs and plans: a monitor or recorder that joins late still receives the last one; the
#: executors refuse a program whose start lies in the past (stamps on the plant clock).
PROGRAM_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Controller outputs (joint trajectories, impedance schedules): reliable but volatile, so a
#: controller that joins late never receives an old trajectory (a joint_trajectory_controller
#: samples one whose start lies in the past at the present instant: it would jump to its end).
EXECUTION_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                           durability=DurabilityPolicy.VOLATILE)

#: Parameter snapshots of the recorder: late subscribers get the last ones.
PARAMETERS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Plant status reports: a monitor that joins late gets the last ones.
STATUS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
