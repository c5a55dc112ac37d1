"""The plant's measurements for the planner's closed loop, taken when the loop wants them.

Why not callbacks: the ``motor_program`` node's MultiThreadedExecutor rebuilds its wait set
(service, action, parameter services, timers) in Python for every message; with the plant's two
200 Hz topics on it the idle server used a whole core (measured: 90-100 % with `ps`); on a
SingleThreadedExecutor of their own they still cost 13 % at idle. Here the subscriptions sit on a
hidden node (``_measurements`` in the planner's namespace) that no executor spins: DDS keeps
the last messages (:data:`JOINT_DEPTH` joint states, the last plant state) and the loop takes
them when it runs, raw (only what it uses is decoded).
"""

import collections
import threading

from elbow_motor_program_interfaces.msg import MotorProgram, PlantStatus, StimulationStatus
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from elbow_motor_program.core import names
from elbow_motor_program.core.execution.plant_clock import PlantClock
from elbow_motor_program.core.names import STATE_LAYOUT
from elbow_motor_program.ros.qos import STATUS_QOS

#: Joint states DDS keeps between two takes: 1 s at 200 Hz (a plan takes 20-60 ms).
JOINT_DEPTH = 200
#: Offset of header.stamp in a serialised JointState (CDR encapsulation 4 bytes, then
#: int32 sec, uint32 nanosec): the stamp is read without decoding the message.
_STAMP = slice(4, 12)

#: The hidden node's name (its subscriptions are the action's own, not an executor's).
NODE_NAME = "_measurements"


def _ignore(_message):
    """The subscriptions' callback: never called (no executor spins the node)."""


class PlantMeasurements:
    """Joint states, the plant's state and its status reports of the plant in ``namespace``,
    taken on demand (:meth:`take`); :attr:`plant_ns` is the latest joint-state stamp seen (the
    plant clock), :meth:`latest_state` the plant's last ``~/state`` as {name: value}."""

    def __init__(self, context, namespace, joint_name):
        self.node = Node(NODE_NAME, namespace=namespace or None, context=context)
        self.joint_name = joint_name
        self.plant_ns = None
        self._lock = threading.Lock()
        joint_qos = QoSProfile(depth=JOINT_DEPTH, history=HistoryPolicy.KEEP_LAST,
                               reliability=ReliabilityPolicy.RELIABLE)
        self._joints = self.node.create_subscription(
            JointState, names.relative("joint_states"), _ignore, joint_qos, raw=True)
        self._state = self.node.create_subscription(
            Float64MultiArray, names.relative("plant_state"), _ignore, 1, raw=True)
        self._status = self.node.create_subscription(
            PlantStatus, names.relative("plant_status"), _ignore, STATUS_QOS)
        self._stimulation = self.node.create_subscription(
            StimulationStatus, names.relative("stimulation_status"), _ignore, STATUS_QOS)
        # the programs on the plant's topic (ours and others'): a program of another source
        # that the plant accepts is spliced into the loop's mirror of the plant's commands
        self._programs = self.node.create_subscription(
            MotorProgram, names.relative("program"), _ignore,
            QoSProfile(depth=50, reliability=ReliabilityPolicy.RELIABLE))
        self._recent_programs = collections.OrderedDict()  # program id -> MotorProgram
        self._last_state = None
        self.clock = PlantClock()  # from the stamps and the node clock at their take

    @staticmethod
    def _take(subscription):
        with subscription.handle:
            taken = subscription.handle.take_message(subscription.msg_type, subscription.raw)
        return None if taken is None else taken[0]

    def take(self, latest_only=False):
        """What arrived since the last take, statuses first: ("status", PlantStatus or
        StimulationStatus),
        ("joint", (stamp ns, theta, theta_dot, effort)) for this joint; with ``latest_only``
        only the last joint state is decoded, after ("skipped", n) if n others were dropped."""
        with self._lock:
            while (program := self._take(self._programs)) is not None:
                self._recent_programs[program.program_id] = program
                while len(self._recent_programs) > 200:
                    self._recent_programs.popitem(last=False)
            statuses, joints = [], []
            while (status := self._take(self._status)) is not None:
                statuses.append(status)
            while (status := self._take(self._stimulation)) is not None:
                statuses.append(status)
            while (raw := self._take(self._joints)) is not None:
                joints.append(raw)
            if joints:
                stamp = joints[-1][_STAMP]
                self.plant_ns = (int.from_bytes(stamp[:4], "little", signed=True) * 1_000_000_000
                                 + int.from_bytes(stamp[4:], "little"))
                self.clock.observe(self.node.get_clock().now().nanoseconds, self.plant_ns)
        out = [("status", status) for status in statuses]
        if latest_only and len(joints) > 1:
            out.append(("skipped", len(joints) - 1))
            joints = joints[-1:]
        for raw in joints:
            message = deserialize_message(raw, JointState)
            if self.joint_name not in message.name:
                continue
            i = message.name.index(self.joint_name)
            stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
            effort = message.effort[i] if len(message.effort) > i else None
            out.append(("joint", (stamp, message.position[i], message.velocity[i], effort)))
        return out

    def program(self, program_id):
        """The MotorProgram of this id seen on the program topic lately (None if not)."""
        return self._recent_programs.get(program_id)

    def clock_ns(self):
        """The plant clock now [ns] (None before any joint state): see
        :class:`~elbow_motor_program.core.execution.plant_clock.PlantClock`."""
        with self._lock:
            return self.clock.now(self.node.get_clock().now().nanoseconds)

    def latest_state(self):
        """The plant's last ``~/state`` as {name: value} (None if none arrived)."""
        with self._lock:
            while (raw := self._take(self._state)) is not None:
                self._last_state = raw
        if self._last_state is None:
            return None
        message = deserialize_message(self._last_state, Float64MultiArray)
        if len(message.data) != len(STATE_LAYOUT):
            return None
        return dict(zip(STATE_LAYOUT, message.data))

    def close(self):
        self.node.destroy_node()
