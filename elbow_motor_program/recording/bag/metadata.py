"""The rosbag2 layout of a bag folder: ``metadata.yaml`` (version 9, as Jazzy writes it), the
channels' QoS and type-hash metadata, the ``rosbag2`` metadata record and the MCAP writer's
settings."""

from dataclasses import dataclass, field
import os
from pathlib import Path

from mcap.exceptions import McapError
from mcap.writer import CompressionType, IndexType, Writer
import yaml

from elbow_motor_program.core.errors import LogError

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
PROFILE = "ros2"
LIBRARY = "elbow_motor_program.bag"

#: rosbag2's "infinite" QoS duration.
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}
#: Largest uncompressed chunk by default [bytes].
CHUNK_SIZE = 768 * 1024
#: Suffix under which :func:`reindex` keeps the original of a rewritten .mcap file.

COMPRESSIONS = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                 "lz4": CompressionType.LZ4}
CHUNK_COMPRESSIONS = {"": "none", "zstd": "zstd", "lz4": "lz4"}
MESSAGE_OVERHEAD = 31  # bytes of a message record besides its data (opcode, length, fields)


class _Dumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):
    """Block-style YAML without anchors (shared sub-mappings are written out again)."""

    def ignore_aliases(self, data):
        return True


YAML_DUMPER = _Dumper
YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)

def qos_profile(reliability="reliable", durability="volatile", history="keep_last", depth=10):
    """An ``offered_qos_profiles`` entry in the metadata-version-9 form (durations infinite)."""
    return {"history": history, "depth": depth, "reliability": reliability,
            "durability": durability, "deadline": dict(INFINITE_DURATION),
            "lifespan": dict(INFINITE_DURATION), "liveliness": "automatic",
            "liveliness_lease_duration": dict(INFINITE_DURATION),
            "avoid_ros_namespace_conventions": False}


# -- topics and rosbag2 metadata ---------------------------------------------------------------
@dataclass
class TopicInfo:
    """One topic of a bag: its MCAP channel and the rosbag2 topic metadata."""

    name: str
    type: str
    definition: str
    type_hash: str = ""
    offered_qos: list = field(default_factory=list)
    serialization_format: str = "cdr"
    channel_id: int = 0
    schema_id: int = 0


def channel_metadata(topic):
    qos = (yaml.dump(list(topic.offered_qos), Dumper=YAML_DUMPER, sort_keys=False).strip()
           if topic.offered_qos else "")
    return {"offered_qos_profiles": qos, "topic_type_hash": topic.type_hash}


def bag_information(topics, counts, start, end, mcap_name):
    """The rosbag2_bagfile_information mapping of metadata version 9."""
    total = sum(counts.values())
    timing = {"starting_time": {"nanoseconds_since_epoch": start},
              "duration": {"nanoseconds": end - start}}
    return {
        "version": METADATA_VERSION,
        "storage_identifier": "mcap",
        "duration": timing["duration"],
        "starting_time": timing["starting_time"],
        "message_count": total,
        "topics_with_message_count": [
            {"topic_metadata": {"name": topic.name, "type": topic.type,
                                "serialization_format": topic.serialization_format,
                                "offered_qos_profiles": list(topic.offered_qos),
                                "type_description_hash": topic.type_hash},
             "message_count": counts.get(topic.channel_id, 0)}
            for topic in topics],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [mcap_name],
        "files": [{"path": mcap_name, **timing, "message_count": total}],
        "custom_data": None,
        "ros_distro": ROS_DISTRO,
    }


def add_metadata_record(writer, information):
    writer.add_metadata("rosbag2", {"serialized_metadata": yaml.dump(
        information, Dumper=YAML_DUMPER, sort_keys=False)})


def write_metadata_file(folder, information):
    """Replace ``metadata.yaml`` atomically."""
    path = Path(folder) / METADATA_FILE
    temporary = path.with_name(METADATA_FILE + ".tmp")
    try:
        temporary.write_text(yaml.dump({"rosbag2_bagfile_information": information},
                                       Dumper=YAML_DUMPER, sort_keys=False))
        os.replace(temporary, path)
    except OSError as error:
        raise LogError(f"cannot write {path}: {error.strerror}") from None


def mcap_writer(file, compression, chunk_size=CHUNK_SIZE):
    """An ``mcap`` Writer (``chunk_size=None``: it never closes a chunk by itself)."""
    try:
        return Writer(file, chunk_size=chunk_size or 2**63, compression=COMPRESSIONS[compression],
                      index_types=IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA)
    except McapError as error:  # the compression library is not installed
        raise LogError(f"compression {compression!r} is not available: {error}") from None
