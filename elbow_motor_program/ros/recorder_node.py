"""ROS 2 node ``motor_program_recorder``: records a run of the chain as a rosbag2 bag (MCAP).

Each start creates one bag folder ``run_YYYY_MM_DD-HH_MM_SS`` inside ``output_dir`` (logged).
Topics (parameter ``topics``, names relative to the recorder's namespace, so a recorder started
in ``/left_arm`` records that arm's chain) are subscribed as their publishers appear, with their discovered
type and a QoS adapted to the publishers (reliable / transient local only if all of them are),
and stored as the DDS payloads arrive (raw CDR; log time = reception time, publish time =
the source timestamp, sequence = the publisher's sequence number). The parameters in force of
the nodes in ``parameter_nodes`` are fetched whenever such a node appears and published (and
so recorded) on ``~/parameters`` as rcl_interfaces/ParameterEvent snapshots
(transient local); later changes come with ``/parameter_events``.

Chunks are written at least every ``max_chunk_duration`` seconds (see elbow_motor_program.recording.bag),
so after a crash the bag is readable up to its last chunk; SIGINT and SIGTERM close it
properly. A folder that cannot be created or a file system with less than ``min_free_space``
bytes free stops the node at start with the path and the reason. A topic whose advertised type
has no installed message class or definition is not recorded (one warning per topic and type);
the others are.
"""

from functools import partial
import time

from rclpy.node import Node
from rcl_interfaces.msg import Parameter, ParameterEvent
from rcl_interfaces.srv import GetParameters, ListParameters

from elbow_motor_program.recording.bag import BagWriter, message_definition, new_bag_path
from elbow_motor_program.ros.bag_types import message_class, qos_to_metadata, recording_qos
from elbow_motor_program.core.errors import LogError
from elbow_motor_program.ros.main import run_node
from elbow_motor_program.ros.parameter_schema import Entry, Schema
from elbow_motor_program.ros.qos import PARAMETERS_QOS
from elbow_motor_program.core import names

#: What is recorded by default: the chain's names relative to the recorder's namespace.
DEFAULT_TOPICS = [names.relative(key) for key in (
    "plan_request", "plan_response", "program", "planned", "joint_states", "plant_state",
    "plant_status", "descending_command", "external_torque", "parameter_events",
    "recorder_parameters", "joint_trajectory", "impedance", "stimulation_command",
    "stimulation_status", "device_sent", "device_status")]
DEFAULT_PARAMETER_NODES = [names.PLANNER_NODE, names.PLANT_NODE, names.STIMULATION_NODE,
                           names.DEVICE_NODE]
DISCOVERY_PERIOD = 0.1  # s
_SEQUENCE_MASK = 0xFFFFFFFF  # MCAP sequence numbers are 32 bits


SCHEMA = Schema("motor_program_recorder", [
    Entry("output_dir", "bags", "folder in which each run gets a bag folder of its own",
          read_only=True),
    Entry("topics", list(DEFAULT_TOPICS), "topics to record, relative to this node's namespace "
          "or absolute (subscribed when a publisher appears)", read_only=True),
    Entry("parameter_nodes", list(DEFAULT_PARAMETER_NODES), "nodes whose parameters are "
          "snapshotted on ~/parameters, relative to this node's namespace or absolute",
          read_only=True),
    Entry("max_chunk_duration", 0.5, "longest time a message waits in memory before its chunk "
          "is written", "s", 0.01, 60.0, read_only=True),
    Entry("chunk_size", 768 * 1024, "largest uncompressed chunk", "bytes", 1024, 2**31,
          read_only=True),
    Entry("compression", "none", "chunk compression", choices=("none", "zstd", "lz4"),
          read_only=True),
    Entry("min_free_space", 64 * 2**20, "free space required at start", "bytes", 0, 2**63 - 1,
          read_only=True),
])


class RecorderNode(Node):
    """Subscribes the chain's topics as they appear and writes them to a bag."""

    def __init__(self, **node_options):
        super().__init__("motor_program_recorder", **node_options)
        values = SCHEMA.declare(self)
        self._pending = [self.resolve_topic_name(topic) for topic in values["topics"]]
        nodes = [names.resolve(node, self.get_namespace()) for node in values["parameter_nodes"]]
        self.bag = BagWriter(
            new_bag_path(values["output_dir"]), chunk_size=values["chunk_size"],
            max_chunk_duration=values["max_chunk_duration"], compression=values["compression"],
            min_free_space=values["min_free_space"])
        self._parameter_publisher = self.create_publisher(
            ParameterEvent, names.declared("recorder_parameters"), PARAMETERS_QOS)
        # Two clients per node, not rclpy's AsyncParameterClient (six), created when the node
        # first appears in the graph (a chain without the FES nodes has none for them): every
        # client is in the executor's wait set, which is rebuilt for every message received.
        self._parameter_nodes = nodes
        self._parameter_clients = {}
        self._closed = None  # the bag's closing outcome (after_spin)
        self._snapshotted = set()
        self._unresolved = {}  # topic: advertised type without message class or definition
        self.create_timer(DISCOVERY_PERIOD, self._discover)
        self.create_timer(values["max_chunk_duration"] / 4, self.bag.poll)
        self.get_logger().info(f"recording to {self.bag.path}")

    def _discover(self):
        for topic in list(self._pending):
            publishers = self.get_publishers_info_by_topic(topic)
            types = {info.topic_type for info in publishers}
            if len(types) != 1:
                continue  # no publisher yet (or conflicting types: wait for them to settle)
            type_name = types.pop()
            if self._unresolved.get(topic) == type_name:
                continue  # warned already; tried again only if the advertised type changes
            try:
                # Both before anything goes into the bag: a channel only for a known type.
                cls, definition = message_class(type_name), message_definition(type_name)
            except LogError as error:
                self._unresolved[topic] = type_name
                self.get_logger().warning(f"not recording {topic}: {error}")
                continue
            # From here a LogError is a write error of the bag: it stops the recorder.
            offered = [info.qos_profile for info in publishers]
            channel = self.bag.add_topic(topic, type_name, definition=definition,
                                         offered_qos=[qos_to_metadata(p) for p in offered])
            self.create_subscription(cls, topic, partial(self._record, channel),
                                     recording_qos(offered), raw=True)
            self._pending.remove(topic)
            self._unresolved.pop(topic, None)
            self.get_logger().info(f"recording {topic} ({type_name})")
        if len(self._parameter_clients) < len(self._parameter_nodes):
            present = {names.resolve(node, namespace) for node, namespace in
                       self.get_node_names_and_namespaces()}
            for name in self._parameter_nodes:
                if name in present and name not in self._parameter_clients:
                    self._parameter_clients[name] = (
                        self.create_client(ListParameters, f"{name}/list_parameters"),
                        self.create_client(GetParameters, f"{name}/get_parameters"))
        for name, (lister, getter) in self._parameter_clients.items():
            if not (lister.service_is_ready() and getter.service_is_ready()):
                self._snapshotted.discard(name)  # snapshot again when the node comes back
            elif name not in self._snapshotted:
                self._snapshotted.add(name)
                future = lister.call_async(ListParameters.Request())
                future.add_done_callback(partial(self._on_names, name))

    def _record(self, channel, data, info):
        self.bag.write(channel, data, info["received_timestamp"] or time.time_ns(),
                       info["source_timestamp"],
                       (info["publication_sequence_number"] or 0) & _SEQUENCE_MASK)

    def _on_names(self, name, future):
        result = future.result()
        if result is None:
            self._snapshotted.discard(name)
            return
        names = list(result.result.names)
        future = self._parameter_clients[name][1].call_async(GetParameters.Request(names=names))
        future.add_done_callback(partial(self._on_values, name, names))

    def _on_values(self, name, names, future):
        result = future.result()
        if result is None:
            self._snapshotted.discard(name)
            return
        self._parameter_publisher.publish(ParameterEvent(
            stamp=self.get_clock().now().to_msg(), node=name,
            new_parameters=[Parameter(name=n, value=v) for n, v in zip(names, result.values)]))
        self.get_logger().info(f"parameters of {name}: {len(names)} recorded")

    def after_spin(self):
        """Close the bag (summary, footer, metadata.yaml) and log the outcome, once: run_node
        calls it as soon as the spin has ended, before the node's destruction (Fast DDS has
        taken 3-4 s for that on busy cores), so the bag is complete and said so first."""
        if self._closed is None:
            began = time.monotonic()
            try:
                self.bag.close()
                outcome = (f"closed {self.bag.path}: {self.bag.message_count} messages, "
                           f"{self.bag.mcap_path.stat().st_size / 1e6:.2f} MB")
            except (LogError, OSError) as error:
                outcome = (f"bag {self.bag.path} not closed properly: {error}; "
                           f"`elbow-motor-program reindex` recovers it")
            self._closed = f"{outcome} (closing the bag took {time.monotonic() - began:.3f} s)"
            # to the console: rosout may be gone by then
            self.get_logger().info(self._closed)
        return self._closed

    def destroy_node(self):
        """Close the bag (if :meth:`after_spin` has not), then the node."""
        self.after_spin()
        began = time.monotonic()
        result = super().destroy_node()
        # how long the stop's steps took (a stop must end within 2 s: tests/test_stopping.py)
        self.get_logger().info(f"node destroyed in {time.monotonic() - began:.3f} s")
        return result


def main(args=None):
    """Record until Ctrl-C, SIGTERM or an external shutdown; 1 if the bag cannot be written."""
    return run_node(RecorderNode, "motor_program_recorder", args, description=__doc__,
                    exit_process=True)


if __name__ == "__main__":
    raise SystemExit(main())
