"""QoS profiles shared by the nodes, the demo and the tests."""

from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

#: Programs: a controller or plant that joins late still receives the last program.
PROGRAM_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Parameter snapshots of the recorder: late subscribers get the last ones.
PARAMETERS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL)

#: Plant status reports: a monitor that joins late gets the last ones.
STATUS_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
