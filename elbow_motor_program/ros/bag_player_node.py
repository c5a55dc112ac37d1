"""ROS 2 node ``bag_player``: republishes a bag's messages with their recorded timing.

Like ``ros2 bag play``: one publisher per recorded topic, with the recorded type and a QoS that
offers what the recorded publishers offered (a transient-local topic such as
``/motor_program/program`` keeps its last message for late joiners); each message is published
as its stored CDR payload when ``(log time - first log time) / rate`` has passed on the wall
clock (absolute deadlines: no drift over long bags). A topic recorded with another definition of
its type than the installed one (an older bag, e.g. a MotorProgram of an earlier release) is
decoded with the recorded definition and converted field by field (logged once per topic):
its CDR would not parse as the installed type. :func:`main` runs the node with
:func:`~elbow_motor_program.ros.main.run_node` like the other executables: the replay starts
from a one-shot timer and ends by shutting the context down.
"""

import time

from rclpy.duration import Duration
from rclpy.node import Node

from elbow_motor_program.recording.bag import BagReader, message_definition
from elbow_motor_program.ros.bag_types import converted, message_class, playback_qos
from elbow_motor_program.core.errors import LogError
from elbow_motor_program.ros.main import run_node


#: Longest single sleep of the player: how soon it notices Ctrl-C in a silent stretch [s].
SLEEP_SLICE = 0.1
#: How long the player waits, after the last message, for its subscribers' acknowledgements [s].
ACK_TIMEOUT = 2.0


class BagPlayerNode(Node):
    """Publishers for the selected topics of a :class:`BagReader`; :meth:`play` replays."""

    def __init__(self, reader, topics=None, rate=1.0, **node_options):
        super().__init__("bag_player", **node_options)
        if not rate > 0:
            raise LogError(f"rate = {rate} must be positive")
        unknown = sorted(set(topics or ()) - set(reader.topics))
        if unknown:
            raise LogError(f"{reader.path} has no topic {', '.join(unknown)} "
                           f"(it has {', '.join(sorted(reader.topics))})")
        self.reader, self.rate = reader, float(rate)
        self.topics = sorted(topics or reader.topics)
        self._topic_publishers = {
            name: self.create_publisher(message_class(reader.topics[name].type), name,
                                        playback_qos(reader.topics[name].offered_qos))
            for name in self.topics}
        self._converted = {}  # topic -> installed class, for topics recorded with another definition
        for name in self.topics:
            topic = reader.topics[name]
            if topic.definition and topic.definition != message_definition(topic.type):
                self._converted[name] = message_class(topic.type)
                self.get_logger().warning(
                    f"{name} was recorded with another definition of {topic.type} than the "
                    "installed one: its messages are converted (fields missing in the recording "
                    "keep their defaults)")

    def wait_for_subscribers(self, topics, timeout=30.0):
        """Block until every topic in ``topics`` has a subscriber matched with this player's
        publisher (DDS matching, not only discovery: what is published before the match is lost
        for a volatile subscriber); LogError after ``timeout`` [s]; returns early if the context
        is shut down (Ctrl-C). A topic not played is waited for in the graph."""
        deadline = time.monotonic() + timeout
        for topic in topics:
            publisher = self._topic_publishers.get(topic)
            while (publisher.get_subscription_count() if publisher is not None
                   else self.count_subscribers(topic)) == 0:
                if not self.context.ok():
                    return
                if time.monotonic() > deadline:
                    raise LogError(f"no subscriber of {topic} within {timeout:g} s")
                time.sleep(0.02)

    def _sleep_until(self, deadline):
        """Sleep until ``deadline`` (time.monotonic) in slices, so that Ctrl-C is noticed within
        SLEEP_SLICE; returns whether the context is still up."""
        while self.context.ok():
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return True
            time.sleep(min(remaining, SLEEP_SLICE))
        return False

    def start(self, loop=False, delay=0.5, wait_for=()):
        """Replay as soon as the node spins (in run_node): wait for subscribers of ``wait_for``,
        then ``delay`` [s], play, log the count, and shut the context down, which ends the spin
        as Ctrl-C does. A LogError (no subscriber in time) leaves the spin: exit status 1."""
        def replay():
            timer.cancel()  # one shot
            self.wait_for_subscribers(wait_for)
            if self._sleep_until(time.monotonic() + delay):
                started = time.monotonic()
                count = self.play(loop)
                self.get_logger().info(
                    f"published {count} messages of {len(self.topics)} topics in "
                    f"{time.monotonic() - started:.2f} s (rate {self.rate:g})")
                self._wait_for_acknowledgements()
            self.context.try_shutdown()

        timer = self.create_timer(0.0, replay)

    def _wait_for_acknowledgements(self, timeout=ACK_TIMEOUT):
        """Before the node goes: until the reliable subscribers acknowledged every message (a
        player that exits at once destroys its writers with the last messages still in flight
        to a reader whose side of the match came late), at most ``timeout`` [s] in all."""
        deadline = time.monotonic() + timeout
        for topic, publisher in self._topic_publishers.items():
            left = deadline - time.monotonic()
            if left <= 0 or not publisher.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))):
                self.get_logger().warning(f"{topic}: not every subscriber acknowledged the last "
                                          f"messages within {timeout:g} s")

    def play(self, loop=False):
        """Publish the messages in log-time order at their recorded pace (``loop``: again and
        again until shutdown); returns how many were published."""
        published = 0
        while self.context.ok():
            first, start = None, time.monotonic()
            for message in self.reader.messages(self.topics):
                if first is None:
                    first = message.log_time
                if not self._sleep_until(
                        start + (message.log_time - first) * 1e-9 / self.rate):
                    break
                cls = self._converted.get(message.topic)
                try:
                    data = message.data if cls is None else converted(self.reader.decode(message), cls)
                except Exception as error:  # a field whose type changed between the versions
                    self.get_logger().warning(
                        f"skipped a message of {message.topic} that does not convert to the "
                        f"installed {cls.__name__}: {type(error).__name__}: {error}",
                        throttle_duration_sec=5.0)
                    continue
                self._topic_publishers[message.topic].publish(data)
                published += 1
            if not loop or first is None:
                break
        return published


def main(bag, *, rate=1.0, topics=None, loop=False, delay=0.5, wait_for=(), args=None):
    """Replay ``bag`` until its end (or Ctrl-C), after waiting for subscribers of ``wait_for``
    topics and then ``delay`` [s]. Returns the exit status (1 if the bag cannot be replayed)."""

    def make_node(context):
        node = BagPlayerNode(BagReader(bag), topics, rate, context=context)
        node.start(loop=loop, delay=delay, wait_for=wait_for)
        return node

    return run_node(make_node, "bag_player", args)
