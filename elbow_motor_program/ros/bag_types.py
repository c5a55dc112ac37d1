"""ROS side of the bag core, shared by the recorder and the player nodes: message classes from
type names, and QoS profiles to and from the ``offered_qos_profiles`` form of the metadata."""

import importlib

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.type_support import check_for_type_support

from elbow_motor_program.core.errors import LogError

#: History kept by the recorder's subscriptions and the player's publishers for volatile topics:
#: 1 s of a 1 kHz topic, so a busy moment of the recorder loses nothing.
HISTORY_DEPTH = 1000


def message_class(type_name):
    """The Python class of ``pkg/msg/Name`` or ``pkg/srv/Name_Request|_Response``, with its C
    type support loaded; LogError if the type is not installed (or not usable) here."""
    parts = type_name.split("/")
    if len(parts) != 3 or parts[1] not in ("msg", "srv"):
        raise LogError(f"type name {type_name!r} is not of the form package/msg|srv/Name")
    package, kind, name = parts
    try:
        module = importlib.import_module(f"{package}.{kind}")
        if kind == "msg":
            cls = getattr(module, name)
        else:
            service, _, part = name.rpartition("_")
            cls = getattr(getattr(module, service), part)
    except (ImportError, AttributeError):
        raise LogError(f"no Python message class for {type_name} (is its package built and "
                       f"sourced?)") from None
    try:
        check_for_type_support(cls)  # what create_subscription/create_publisher would do
    except Exception as error:  # ImportError, UnsupportedTypeSupport, NoTypeSupportImported...
        raise LogError(f"no usable type support for {type_name}: {error!r}") from None
    return cls


def _duration(duration):
    seconds, nanoseconds = divmod(duration.nanoseconds, 1_000_000_000)
    return {"sec": seconds, "nsec": nanoseconds}


def qos_to_metadata(profile):
    """A QoSProfile (e.g. a publisher's, from discovery) in the metadata-version-9 form."""
    return {
        "history": profile.history.name.lower(),
        "depth": profile.depth,
        "reliability": profile.reliability.name.lower(),
        "durability": profile.durability.name.lower(),
        "deadline": _duration(profile.deadline),
        "lifespan": _duration(profile.lifespan),
        "liveliness": profile.liveliness.name.lower(),
        "liveliness_lease_duration": _duration(profile.liveliness_lease_duration),
        "avoid_ros_namespace_conventions": profile.avoid_ros_namespace_conventions,
    }


def recording_qos(offered):
    """Subscription QoS that matches every offered QoSProfile (as rosbag2 adapts it): reliable
    and transient local only if all publishers are, a deep history."""
    reliable = bool(offered) and all(p.reliability == ReliabilityPolicy.RELIABLE for p in offered)
    latched = bool(offered) and all(
        p.durability == DurabilityPolicy.TRANSIENT_LOCAL for p in offered)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=HISTORY_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def playback_qos(profiles):
    """Publisher QoS that offers what the recorded publishers offered (reliable and transient
    local if they all were; a transient-local topic keeps its last message for late joiners)."""
    reliable = bool(profiles) and all(p.get("reliability") == "reliable" for p in profiles)
    latched = bool(profiles) and all(p.get("durability") == "transient_local" for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=1 if latched else HISTORY_DEPTH,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def converted(value, cls):
    """A ``cls`` message from ``value``, a message decoded (rosbags) with another version of the
    definition, as recorded in an older bag: the fields both versions have, nested messages and
    sequences of them converted alike; fields the recording lacks keep their defaults."""
    message = cls()
    for name in cls.get_fields_and_field_types():
        if not hasattr(value, name):
            continue
        item, default = getattr(value, name), getattr(message, name)
        if hasattr(default, "get_fields_and_field_types"):
            item = converted(item, type(default))
        elif isinstance(item, list) and item and hasattr(item[0], "__msgtype__"):
            item = [converted(element, message_class(element.__msgtype__)) for element in item]
        setattr(message, name, item)
    return message
