"""The plant's measurements for the planner's closed loop, taken in by a node of their own.

Why a node of its own: the ``motor_program`` node's MultiThreadedExecutor rebuilds its wait set
(service, action, parameter services, timers) for every message in Python; with the plant's
two 200 Hz topics on it the idle server used a whole core (measured: 90-100 % with `ps`). Here
the subscriptions sit on a hidden node (``_measurements`` in the planner's namespace) spun by a
SingleThreadedExecutor in a thread of its own, and they are raw: a callback only queues the
serialised bytes (and the stamp), decoded when the loop uses them.
"""

import collections
import threading

from elbow_motor_program_interfaces.msg import PlantStatus
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from elbow_motor_program.core import names
from elbow_motor_program.core.names import STATE_LAYOUT
from elbow_motor_program.ros.qos import STATUS_QOS

#: Measurements kept while the loop is busy (a plan): 2 s of joint states at 200 Hz.
QUEUE = 400
#: Offset of header.stamp in a serialised JointState (CDR encapsulation 4 bytes, then
#: int32 sec, uint32 nanosec): the stamp is read without decoding the message.
_STAMP = slice(4, 12)


class PlantMeasurements:
    """Joint states, the plant's state and its status reports, queued in arrival order.

    ``changed`` is notified on every arrival; :meth:`drain` hands the queued items over
    (("joint", JointState), ("status", PlantStatus)); :attr:`latest_state` is the plant's last
    ``~/state`` as a {name: value} dict (decoded on demand); :attr:`plant_ns` the latest
    joint-state stamp: the plant clock."""

    def __init__(self, context, namespace, joint_name):
        self.node = Node("_measurements", namespace=namespace or None, context=context)
        self.joint_name = joint_name
        self.changed = threading.Condition()
        self._queue = collections.deque(maxlen=QUEUE)
        self._state_raw = None
        self.plant_ns = None
        self.arrivals = 0
        self.node.create_subscription(JointState, names.relative("joint_states"), self._on_joint,
                                      10, raw=True)
        self.node.create_subscription(Float64MultiArray, names.relative("plant_state"),
                                      self._on_state, 10, raw=True)
        self.node.create_subscription(PlantStatus, names.relative("plant_status"),
                                      self._on_status, STATUS_QOS)
        self._executor = SingleThreadedExecutor(context=context)
        self._executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True, name="measurements")
        self._thread.start()

    def _spin(self):
        try:
            self._executor.spin()
        except (ExternalShutdownException, Exception):  # noqa: BLE001 - the context shut down
            pass

    def _on_joint(self, data):
        seconds = int.from_bytes(data[_STAMP][:4], "little", signed=True)
        nanoseconds = int.from_bytes(data[_STAMP][4:], "little")
        with self.changed:
            self.plant_ns = seconds * 1_000_000_000 + nanoseconds
            self._queue.append(("joint", data))
            self.arrivals += 1
            self.changed.notify_all()

    def _on_state(self, data):
        self._state_raw = data

    def _on_status(self, message):
        with self.changed:
            self._queue.append(("status", message))
            self.changed.notify_all()

    @property
    def latest_state(self):
        raw = self._state_raw
        if raw is None:
            return None
        message = deserialize_message(raw, Float64MultiArray)
        if len(message.data) != len(STATE_LAYOUT):
            return None
        return dict(zip(STATE_LAYOUT, message.data))

    def wait(self, timeout):
        """Wait up to ``timeout`` [s] for something new; whether there is."""
        with self.changed:
            return self.changed.wait_for(lambda: bool(self._queue), timeout)

    def drain(self):
        """The queued items, decoded: ("joint", (stamp ns, theta, theta_dot, effort)) for this
        joint, ("status", PlantStatus)."""
        with self.changed:
            items = list(self._queue)
            self._queue.clear()
        out = []
        for kind, item in items:
            if kind == "joint":
                message = deserialize_message(item, JointState)
                if self.joint_name not in message.name:
                    continue
                i = message.name.index(self.joint_name)
                stamp = message.header.stamp.sec * 1_000_000_000 + message.header.stamp.nanosec
                effort = message.effort[i] if len(message.effort) > i else None
                out.append(("joint", (stamp, message.position[i], message.velocity[i], effort)))
            else:
                out.append((kind, item))
        return out

    def close(self):
        self._executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()
