"""ROS 2 node ``bag_player``: republishes a bag's messages with their recorded timing.

Like ``ros2 bag play``: one publisher per recorded topic, with the recorded type and a QoS that
offers what the recorded publishers offered (a transient-local topic such as
``/motor_program/program`` keeps its last message for late joiners); each message is published
as its stored CDR payload when ``(log time - first log time) / rate`` has passed on the wall
clock (absolute deadlines: no drift over long bags).
"""

import time

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node

from .bag import BagReader
from .bag_ros import message_class, playback_qos
from .errors import ElbowMotorProgramError, LogError


#: After a subscriber is seen, time for the other side to match the publisher too [s].
MATCH_SETTLING = 0.2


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

    def wait_for_subscribers(self, topics, timeout=30.0):
        """Block until every topic in ``topics`` has a subscriber, then let the matches settle;
        LogError after ``timeout`` [s]."""
        deadline = time.monotonic() + timeout
        for topic in topics:
            while self.count_subscribers(topic) == 0:
                if time.monotonic() > deadline or not self.context.ok():
                    raise LogError(f"no subscriber of {topic} within {timeout:g} s")
                time.sleep(0.02)
        time.sleep(MATCH_SETTLING)

    def play(self, loop=False):
        """Publish the messages in log-time order at their recorded pace (``loop``: again and
        again until shutdown); returns how many were published."""
        published = 0
        while self.context.ok():
            first, start = None, time.monotonic()
            for message in self.reader.messages(self.topics):
                if first is None:
                    first = message.log_time
                delay = start + (message.log_time - first) * 1e-9 / self.rate - time.monotonic()
                if delay > 0:
                    time.sleep(delay)
                if not self.context.ok():
                    break
                self._topic_publishers[message.topic].publish(message.data)
                published += 1
            if not loop or first is None:
                break
        return published


def main(bag, *, rate=1.0, topics=None, loop=False, delay=0.5, wait_for=(), args=None):
    """Replay ``bag`` until its end (or Ctrl-C), after waiting for subscribers of ``wait_for``
    topics and then ``delay`` [s]. Returns the exit status."""
    rclpy.init(args=args)
    node = None
    try:
        node = BagPlayerNode(BagReader(bag), topics, rate)
        node.wait_for_subscribers(wait_for)
        time.sleep(delay)
        started = time.monotonic()
        count = node.play(loop)
        node.get_logger().info(f"published {count} messages of {len(node.topics)} topics in "
                               f"{time.monotonic() - started:.2f} s (rate {rate:g})")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ElbowMotorProgramError as error:
        rclpy.logging.get_logger("bag_player").fatal(f"replay failed: {error}")
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
