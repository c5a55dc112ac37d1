"""rosbag2 bags (MCAP storage, CDR messages) without rosbag2 and without rclpy.

A bag is a folder holding ``metadata.yaml`` (rosbag2 metadata version 9, as Jazzy writes it)
and one ``<folder name>_0.mcap`` file: profile ``ros2``, schema encoding ``ros2msg`` with the
complete definition text (dependencies appended in rosbag2's ``===...\\nMSG: pkg/msg/Name``
format), message encoding ``cdr``, channel metadata ``offered_qos_profiles`` and
``topic_type_hash``, and a ``rosbag2`` metadata record with the serialised metadata.

Crash safety. Schema and channel records are written and flushed outside chunks as soon as a
topic is added; messages collect in memory and go to the file as one complete chunk (plus its
message indexes) when the chunk reaches ``chunk_size`` bytes or ``max_chunk_duration`` seconds
(checked at every write and by :meth:`BagWriter.poll`). After every chunk ``metadata.yaml`` is
rewritten atomically, so a writer killed at any instant leaves a bag that is valid up to its
last complete chunk: :class:`BagReader` reads it as it is, and :func:`reindex` truncates the
incomplete tail and appends the summary and footer, after which every MCAP/rosbag2 tool opens it.
Only process crashes are covered: without ``fsync`` a power loss may drop what the operating
system had not yet written (the CRC of every chunk lets :func:`reindex` detect that).

The message-definition text and the RIHS01 type hash of an interface come from the rosidl files
installed in ``<prefix>/share/<package>/`` (found with ament_index_python): ``msg/<Name>.msg``,
``srv/<Name>.srv`` (split at ``---`` for ``<Name>_Request`` and ``<Name>_Response``) and the
generated ``<Name>.json`` for the hash.
"""

from array import array
from dataclasses import dataclass, field
import functools
import heapq
import json
import os
from pathlib import Path
import re
import shutil
import struct
import time
import zlib

import yaml

from elbow_motor_program.core.errors import LogError

METADATA_FILE = "metadata.yaml"
METADATA_VERSION = 9
ROS_DISTRO = "jazzy"
PROFILE = "ros2"
LIBRARY = "elbow_motor_program.bag"
DEFINITION_SEPARATOR = "=" * 80 + "\n"
#: rosbag2's "infinite" QoS duration.
INFINITE_DURATION = {"sec": 9223372036, "nsec": 854775807}

_MAGIC = b"\x89MCAP0\r\n"
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX, _CHUNK_INDEX = range(1, 9)
_STATISTICS, _METADATA, _METADATA_INDEX, _SUMMARY_OFFSET, _DATA_END = range(0x0B, 0x10)
_RECORD = struct.Struct("<BQ")
_MESSAGE_RECORD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log, publish
_MESSAGE_FIELDS = struct.Struct("<HIQQ")
_CHUNK_FIELDS = struct.Struct("<QQQI")
_COMPRESSIONS = {"none": "", "zstd": "zstd", "lz4": "lz4"}
_PRIMITIVES = frozenset(
    "bool byte char float32 float64 int8 uint8 int16 uint16 int32 uint32 int64 uint64 "
    "string wstring".split())
_SRV_SEPARATOR = re.compile(r"^---[ \t]*\r?\n?", re.MULTILINE)


class _Dumper(getattr(yaml, "CSafeDumper", yaml.SafeDumper)):
    """Block-style YAML without anchors (shared sub-mappings are written out again)."""

    def ignore_aliases(self, data):
        return True


_YAML_DUMPER = _Dumper
_YAML_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


# -- interface definitions ---------------------------------------------------------------------
def _split_type(type_name):
    """(package, kind, name) of ``pkg/msg/Name``, ``pkg/srv/Name_Request`` or ``pkg/Name``."""
    parts = type_name.split("/")
    if len(parts) == 2:
        parts.insert(1, "msg")
    if len(parts) != 3 or parts[1] not in ("msg", "srv") or not all(parts):
        raise LogError(f"type name {type_name!r} is not of the form package/msg/Name "
                       f"or package/srv/Name_Request|_Response")
    return tuple(parts)


def _share(package):
    from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    try:
        return Path(get_package_share_directory(package))
    except PackageNotFoundError:
        raise LogError(f"interface package {package!r} is not installed (not in the ament "
                       f"index of AMENT_PREFIX_PATH)") from None


def _read(path):
    try:
        return path.read_text()
    except OSError as error:
        raise LogError(f"cannot read interface file {path}: {error.strerror}") from None


@functools.lru_cache(maxsize=None)
def _interface_text(type_name):
    """The .msg text of a message type, or the request/response part of a .srv file."""
    package, kind, name = _split_type(type_name)
    if kind == "msg":
        return _read(_share(package) / "msg" / f"{name}.msg")
    base, _, part = name.rpartition("_")
    if part not in ("Request", "Response") or not base:
        raise LogError(f"{type_name}: only the _Request and _Response messages of a service "
                       f"have a definition here")
    path = _share(package) / "srv" / f"{base}.srv"
    sections = _SRV_SEPARATOR.split(_read(path), maxsplit=1)
    if len(sections) != 2:
        raise LogError(f"{path} has no '---' line between request and response")
    return sections[0 if part == "Request" else 1]


def _dependencies(text, package):
    """The normalised ``pkg/msg/Name`` types of the fields of a .msg text."""
    found = set()
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        base = tokens[0].split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        parts = base.split("/")
        found.add("/".join((package, "msg", base)) if len(parts) == 1
                  else "/".join((parts[0], "msg", parts[-1])))
    return found


@functools.lru_cache(maxsize=None)
def message_definition(type_name):
    """Full ``ros2msg`` definition text of ``type_name``: its own text, then every nested type
    once (depth first, sorted), each after ``===...\\nMSG: pkg/msg/Name``, as rosbag2 writes."""
    seen = set()

    def expand(name, text):
        for dependency in sorted(_dependencies(text, _split_type(name)[0]) - seen):
            if dependency in seen:  # added while expanding an earlier sibling
                continue
            seen.add(dependency)
            text += (f"\n{DEFINITION_SEPARATOR}MSG: {dependency}\n"
                     + expand(dependency, _interface_text(dependency)))
        return text

    return expand(type_name, _interface_text(type_name))


@functools.lru_cache(maxsize=None)
def type_hash(type_name):
    """The RIHS01 type hash that rosidl generated for ``type_name`` ('' if not installed)."""
    package, kind, name = _split_type(type_name)
    base = name.rpartition("_")[0] if kind == "srv" else name
    path = _share(package) / kind / f"{base}.json"
    try:
        hashes = json.loads(path.read_text())["type_hashes"]
    except (OSError, ValueError, KeyError):
        return ""
    full_name = "/".join((package, kind, name))
    return next((entry["hash_string"] for entry in hashes if entry["type_name"] == full_name), "")


def qos_profile(reliability="reliable", durability="volatile", history="keep_last", depth=10):
    """An ``offered_qos_profiles`` entry in the metadata-version-9 form (durations infinite)."""
    return {"history": history, "depth": depth, "reliability": reliability,
            "durability": durability, "deadline": dict(INFINITE_DURATION),
            "lifespan": dict(INFINITE_DURATION), "liveliness": "automatic",
            "liveliness_lease_duration": dict(INFINITE_DURATION),
            "avoid_ros_namespace_conventions": False}


# -- MCAP records ------------------------------------------------------------------------------
def _string(text):
    data = text.encode()
    return struct.pack("<I", len(data)) + data


def _map(mapping):
    body = b"".join(_string(key) + _string(value) for key, value in sorted(mapping.items()))
    return struct.pack("<I", len(body)) + body


def _record(opcode, body):
    return _RECORD.pack(opcode, len(body)) + body


class _Cursor:
    """Reads the fields of one record body."""

    def __init__(self, data, offset=0):
        self.data, self.offset = data, offset

    def unpack(self, fmt):
        values = struct.unpack_from(fmt, self.data, self.offset)
        self.offset += struct.calcsize(fmt)
        return values if len(values) > 1 else values[0]

    def bytes(self):
        size = self.unpack("<I")
        start, self.offset = self.offset, self.offset + size
        return bytes(self.data[start:self.offset])

    def string(self):
        return self.bytes().decode()

    def map(self):
        end = self.unpack("<I") + self.offset
        result = {}
        while self.offset < end:
            key = self.string()
            result[key] = self.string()
        return result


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


@dataclass
class _ChunkInfo:
    """Where a chunk is and what it holds (the summary's chunk index, plus message counts)."""

    offset: int
    length: int
    start: int
    end: int
    compression: str
    compressed_size: int
    uncompressed_size: int
    crc: int = 0
    data_offset: int = 0
    index_offsets: dict = field(default_factory=dict)
    index_length: int = 0
    counts: dict = field(default_factory=dict)

    def index_record(self):
        offsets = b"".join(struct.pack("<HQ", channel, offset)
                           for channel, offset in sorted(self.index_offsets.items()))
        return _record(_CHUNK_INDEX, struct.pack("<QQQQ", self.start, self.end, self.offset,
                                                 self.length)
                       + struct.pack("<I", len(offsets)) + offsets
                       + struct.pack("<Q", self.index_length) + _string(self.compression)
                       + struct.pack("<QQ", self.compressed_size, self.uncompressed_size))


def _index_records(chunk, indexes):
    """The message index records that follow ``chunk`` ({channel: array of log time, offset
    pairs}); sets the chunk's index offsets, index length and message counts."""
    records, position = b"", chunk.offset + chunk.length
    for channel in sorted(indexes):
        entries = indexes[channel]
        chunk.index_offsets[channel] = position + len(records)
        chunk.counts[channel] = len(entries) // 2
        records += _record(_MESSAGE_INDEX, struct.pack("<HI", channel, 8 * len(entries))
                           + entries.tobytes())
    chunk.index_length = len(records)
    return records


def _schema_record(topic):
    return _record(_SCHEMA, struct.pack("<H", topic.schema_id) + _string(topic.type)
                   + _string("ros2msg") + _string(topic.definition))


def _channel_record(topic):
    metadata = {"offered_qos_profiles": _qos_text(topic.offered_qos),
                "topic_type_hash": topic.type_hash}
    return _record(_CHANNEL, struct.pack("<HH", topic.channel_id, topic.schema_id)
                   + _string(topic.name) + _string(topic.serialization_format) + _map(metadata))


def _qos_text(profiles):
    if not profiles:
        return ""
    return yaml.dump(list(profiles), Dumper=_YAML_DUMPER, sort_keys=False).strip()


def _totals(chunks):
    """({channel: message count}, first log time, last log time) of a list of chunks."""
    counts = {}
    for chunk in chunks:
        for channel, count in chunk.counts.items():
            counts[channel] = counts.get(channel, 0) + count
    start = min((chunk.start for chunk in chunks), default=0)
    return counts, start, max((chunk.end for chunk in chunks), default=start)


def _metadata(topics, totals, mcap_name):
    """The rosbag2_bagfile_information mapping of metadata version 9."""
    counts, start, end = totals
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


def _write_metadata_file(folder, information):
    """Replace ``metadata.yaml`` atomically."""
    path = Path(folder) / METADATA_FILE
    temporary = path.with_name(METADATA_FILE + ".tmp")
    try:
        temporary.write_text(yaml.dump({"rosbag2_bagfile_information": information},
                                       Dumper=_YAML_DUMPER, sort_keys=False))
        os.replace(temporary, path)
    except OSError as error:
        raise LogError(f"cannot write {path}: {error.strerror}") from None


def _summary(topics, chunks, totals, information, position):
    """Bytes from the rosbag2 metadata record to the closing magic, for a data section that
    ends at ``position``."""
    metadata_record = _record(_METADATA, _string("rosbag2") + _map(
        {"serialized_metadata": yaml.dump(information, Dumper=_YAML_DUMPER, sort_keys=False)}))
    data_end = _record(_DATA_END, struct.pack("<I", 0))
    summary_start = position + len(metadata_record) + len(data_end)
    counts, start, end = totals
    channel_counts = b"".join(struct.pack("<HQ", c, n) for c, n in sorted(counts.items()))
    schemas = {topic.schema_id: topic for topic in topics}
    statistics = struct.pack(
        "<QHIIIIQQ", sum(counts.values()), len(schemas), len(topics), 0, 1, len(chunks),
        start, end)
    groups = [
        (_SCHEMA, b"".join(_schema_record(schemas[key]) for key in sorted(schemas))),
        (_CHANNEL, b"".join(_channel_record(topic) for topic in topics)),
        (_STATISTICS, _record(_STATISTICS, statistics + struct.pack("<I", len(channel_counts))
                              + channel_counts)),
        (_CHUNK_INDEX, b"".join(chunk.index_record() for chunk in chunks)),
        (_METADATA_INDEX, _record(_METADATA_INDEX, struct.pack(
            "<QQ", position, len(metadata_record)) + _string("rosbag2"))),
    ]
    summary, offsets = b"", b""
    for opcode, group in groups:
        if group:
            offsets += _record(_SUMMARY_OFFSET, struct.pack(
                "<BQQ", opcode, summary_start + len(summary), len(group)))
            summary += group
    footer_fields = _RECORD.pack(_FOOTER, 20) + struct.pack(
        "<QQ", summary_start, summary_start + len(summary))
    crc = zlib.crc32(footer_fields, zlib.crc32(summary + offsets))
    return (metadata_record + data_end + summary + offsets + footer_fields
            + struct.pack("<I", crc) + _MAGIC)


def _compressor(compression):
    if compression == "zstd":
        import zstandard
        return zstandard.ZstdCompressor(level=1).compress
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.compress
    return None


def _decompress(compression, data, size):
    if compression == "":
        return data
    if compression == "zstd":
        import zstandard
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame
        return lz4.frame.decompress(data)
    raise LogError(f"unsupported chunk compression {compression!r}")


# -- writing -----------------------------------------------------------------------------------
def new_bag_path(output_dir):
    """A bag folder path ``run_YYYY_MM_DD-HH_MM_SS`` (``_1``, ``_2``... if taken) in
    ``output_dir``."""
    base = Path(output_dir) / time.strftime("run_%Y_%m_%d-%H_%M_%S")
    path, number = base, 0
    while path.exists():
        number += 1
        path = base.with_name(f"{base.name}_{number}")
    return path


class BagWriter:
    """Writes a rosbag2 bag (MCAP) from serialised CDR messages; see the module docstring.

    ``path`` is the bag folder to create (it must not exist). ``compression``: "none" (as
    rosbag2's default), "zstd" or "lz4" (per chunk). A missing, unwritable or nearly full
    (< ``min_free_space`` bytes) file system raises :class:`LogError` here, not later.
    """

    def __init__(self, path, *, chunk_size=768 * 1024, max_chunk_duration=0.5,
                 compression="none", min_free_space=64 * 2**20):
        self.path = Path(path)
        if compression not in _COMPRESSIONS:
            raise LogError(f"compression {compression!r} is not one of {sorted(_COMPRESSIONS)}")
        if not max_chunk_duration > 0 or not chunk_size > 0:
            raise LogError("chunk_size and max_chunk_duration must be positive")
        self.chunk_size, self.max_chunk_duration = int(chunk_size), float(max_chunk_duration)
        self._compression = _COMPRESSIONS[compression]
        self._compress = _compressor(compression)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self.topics = []
        self._by_name, self._schemas = {}, {}
        self._chunks, self._counts = [], {}
        self._first, self._last = 2**64 - 1, 0
        self._reset_chunk()
        self._file, self._size, self._failure = None, 0, None
        if self.path.exists():
            raise LogError(f"bag folder {self.path} already exists")
        try:
            self.path.mkdir(parents=True)
        except OSError as error:
            raise LogError(f"cannot create bag folder {self.path}: {error.strerror}") from None
        free = shutil.disk_usage(self.path).free
        if free < min_free_space:
            self.path.rmdir()
            raise LogError(f"only {free / 1e6:.1f} MB free on the file system of {self.path}; "
                           f"recording needs at least {min_free_space / 1e6:.1f} MB")
        try:
            self._file = open(self.mcap_path, "xb")
        except OSError as error:
            raise LogError(f"cannot create {self.mcap_path}: {error.strerror}") from None
        self._append(_MAGIC + _record(_HEADER, _string(PROFILE) + _string(LIBRARY)))
        self._write_metadata()

    # -- topics and messages -------------------------------------------------------------------
    def add_topic(self, name, type_name, *, definition=None, type_hash_string=None,
                  offered_qos=(), serialization_format="cdr"):
        """Register a topic; returns its channel id for :meth:`write`. Written and flushed at once.

        The definition and the hash default to the installed interface files, except that
        service request/response types get no hash: rosbags renames ``pkg/srv/X`` to
        ``pkg/srv/msg/X`` and its AnyReader would refuse the whole bag on the hash check.
        """
        if name in self._by_name:
            raise LogError(f"{self.path}: topic {name} is already in the bag")
        if type_hash_string is None:
            type_hash_string = type_hash(type_name) if _split_type(type_name)[1] == "msg" else ""
        schema_id = self._schemas.get(type_name)
        topic = TopicInfo(
            name, type_name, message_definition(type_name) if definition is None else definition,
            type_hash_string,
            list(offered_qos), serialization_format, len(self.topics) + 1,
            schema_id or len(self._schemas) + 1)
        records = b""
        if schema_id is None:
            self._schemas[type_name] = topic.schema_id
            records += _schema_record(topic)
        self.topics.append(topic)
        self._by_name[name] = topic
        self._append(records + _channel_record(topic))
        self._write_metadata()
        return topic.channel_id

    def topic(self, name):
        """The :class:`TopicInfo` of a registered topic, or None."""
        return self._by_name.get(name)

    def write(self, channel_id, data, log_time, publish_time=None, sequence=0):
        """Add one serialised message; times in ns since the epoch (publish defaults to log)."""
        chunk = self._chunk
        if not chunk:
            self._chunk_opened = time.monotonic()
        index = self._indexes.get(channel_id)
        if index is None:
            if not 0 < channel_id <= len(self.topics):
                raise LogError(f"{self.path}: unknown channel id {channel_id}")
            index = self._indexes[channel_id] = array("Q")
        index.append(log_time)
        index.append(len(chunk))
        chunk += _MESSAGE_RECORD.pack(_MESSAGE, 22 + len(data), channel_id, sequence, log_time,
                                      log_time if publish_time is None else publish_time)
        chunk += data
        if log_time < self._start:
            self._start = log_time
        if log_time > self._end:
            self._end = log_time
        if (len(chunk) >= self.chunk_size
                or time.monotonic() - self._chunk_opened >= self.max_chunk_duration):
            self.flush()

    def poll(self):
        """Write the open chunk if it is older than ``max_chunk_duration`` (call periodically)."""
        if self._chunk and time.monotonic() - self._chunk_opened >= self.max_chunk_duration:
            self.flush()

    def flush(self):
        """Write the open chunk and its message indexes, then rewrite ``metadata.yaml``."""
        if not self._chunk:
            return
        data = bytes(self._chunk)
        compressed = self._compress(data) if self._compress else data
        offset = self._size
        chunk = _record(_CHUNK, _CHUNK_FIELDS.pack(self._start, self._end, len(data),
                                                    zlib.crc32(data))
                        + _string(self._compression) + struct.pack("<Q", len(compressed))
                        + compressed)
        info = _ChunkInfo(offset, len(chunk), self._start, self._end, self._compression,
                          len(compressed), len(data))
        indexes = _index_records(info, self._indexes)
        self._reset_chunk()
        self._append(chunk + indexes)
        self._chunks.append(info)
        for channel, count in info.counts.items():
            self._counts[channel] = self._counts.get(channel, 0) + count
        self._first, self._last = min(self._first, info.start), max(self._last, info.end)
        self._write_metadata()

    def close(self):
        """Write the last chunk, the rosbag2 metadata record, the summary and the footer
        (again the LogError of an earlier write failure, if there was one)."""
        if self._file is None:
            if self._failure is not None:
                raise self._failure
            return
        self.flush()
        information = self.information()
        self._append(_summary(self.topics, self._chunks, self._totals(), information,
                              self._size))
        try:
            os.fsync(self._file.fileno())
            self._file.close()
        except OSError as error:
            raise LogError(f"cannot write {self.mcap_path}: {error.strerror}") from None
        finally:
            self._file = None
        _write_metadata_file(self.path, information)

    def information(self):
        """The metadata of what is on disk (complete chunks only)."""
        return _metadata(self.topics, self._totals(), self.mcap_path.name)

    def _totals(self):
        return self._counts, *((self._first, self._last) if self._chunks else (0, 0))

    @property
    def message_count(self):
        """Messages in complete chunks plus the open one."""
        return (sum(self._counts.values())
                + sum(len(entries) // 2 for entries in self._indexes.values()))

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()

    # -- internals -----------------------------------------------------------------------------
    def _reset_chunk(self):
        self._chunk = bytearray()
        self._indexes = {}
        self._start, self._end = 2**64 - 1, 0
        self._chunk_opened = 0.0

    def _append(self, data):
        """Write and flush; after a failure the file is left as it is (for :func:`reindex`)."""
        if self._file is None:
            raise self._failure or LogError(f"{self.mcap_path} is closed")
        try:
            self._file.write(data)
            self._file.flush()
            self._size += len(data)
        except OSError as error:
            file, self._file = self._file, None
            try:
                file.close()
            except OSError:
                pass  # the write error is the one to report
            self._failure = LogError(f"cannot write {self.mcap_path}: {error.strerror}; the "
                                     f"bag is readable up to its last complete chunk")
            raise self._failure from None

    def _write_metadata(self):
        _write_metadata_file(self.path, self.information())


# -- reading -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class BagMessage:
    """One recorded message: serialised CDR ``data``, times in ns since the epoch."""

    topic: str
    type: str
    log_time: int
    publish_time: int
    sequence: int
    data: bytes


class _Scan:
    """Everything found by one pass over the records of an MCAP file (tolerates a torn tail)."""

    def __init__(self, path):
        self.path = Path(path)
        self.schemas, self.channels, self.chunks, self.loose = {}, {}, [], []
        self.header = self.data_end = self.footer = False
        self.valid_end = 0
        try:
            with open(self.path, "rb") as stream:
                self._read(stream, os.fstat(stream.fileno()).st_size)
        except OSError as error:
            raise LogError(f"cannot read {self.path}: {error.strerror}") from None
        self.size = self.path.stat().st_size

    def _read(self, stream, size):
        if stream.read(len(_MAGIC)) != _MAGIC:
            raise LogError(f"{self.path} is not an MCAP file (bad magic)")
        position = self.valid_end = len(_MAGIC)
        last_chunk = None
        while position + _RECORD.size <= size:
            stream.seek(position)
            opcode, length = _RECORD.unpack(stream.read(_RECORD.size))
            end = position + _RECORD.size + length
            if not _HEADER <= opcode <= _DATA_END or end > size:
                return  # torn or corrupt tail
            if opcode == _FOOTER:
                self.footer = True
                return
            if opcode == _CHUNK:
                head = _Cursor(stream.read(min(length, 4096)))
                start, stop, uncompressed, crc = head.unpack("<QQQI")
                compression = head.string()
                compressed = head.unpack("<Q")
                last_chunk = _ChunkInfo(position, end - position, start, stop, compression,
                                        compressed, uncompressed, crc,
                                        position + _RECORD.size + head.offset)
                if not self.data_end:
                    self.chunks.append(last_chunk)
            elif opcode == _MESSAGE_INDEX and last_chunk is not None and not self.data_end:
                channel = struct.unpack("<H", stream.read(2))[0]
                last_chunk.index_offsets[channel] = position
                last_chunk.index_length = end - (last_chunk.offset + last_chunk.length)
            elif opcode in (_SCHEMA, _CHANNEL):
                self._definition(opcode, stream.read(length))
            elif opcode == _MESSAGE and not self.data_end:
                self.loose.append(position)
            elif opcode == _DATA_END:
                self.data_end = True
            elif opcode == _HEADER:
                self.header = True
            position = end
            if not self.data_end:
                self.valid_end = end

    def _definition(self, opcode, body):
        cursor = _Cursor(body)
        if opcode == _SCHEMA:
            schema_id = cursor.unpack("<H")
            self.schemas[schema_id] = (cursor.string(), cursor.string(), cursor.bytes().decode())
            return
        channel_id, schema_id = cursor.unpack("<HH")
        topic, encoding, metadata = cursor.string(), cursor.string(), cursor.map()
        self.channels[channel_id] = (schema_id, topic, encoding, metadata)

    @property
    def complete(self):
        return self.data_end and self.footer

    def topics(self):
        """TopicInfo of every channel whose schema is known, in channel order."""
        result = []
        for channel_id in sorted(self.channels):
            schema_id, name, encoding, metadata = self.channels[channel_id]
            if schema_id not in self.schemas:
                continue
            type_name, _, definition = self.schemas[schema_id]
            qos = yaml.load(metadata.get("offered_qos_profiles") or "[]", Loader=_YAML_LOADER)
            result.append(TopicInfo(
                name, type_name, definition, metadata.get("topic_type_hash", ""),
                qos if isinstance(qos, list) else [], encoding, channel_id, schema_id))
        return result

    def chunk_records(self, chunk, stream):
        """The uncompressed records of a chunk; LogError if its CRC does not match."""
        stream.seek(chunk.data_offset)
        data = _decompress(chunk.compression, stream.read(chunk.compressed_size),
                           chunk.uncompressed_size)
        if len(data) != chunk.uncompressed_size or (chunk.crc and zlib.crc32(data) != chunk.crc):
            raise LogError(f"{self.path}: the chunk at byte {chunk.offset} is corrupt "
                           f"(size or CRC mismatch)")
        return data

    def messages(self, records):
        """(channel, sequence, log_time, publish_time, offset, data) of the message records in
        ``records``, registering schemas and channels found among them."""
        view, position = memoryview(records), 0
        while position < len(records):
            opcode, length = _RECORD.unpack_from(records, position)
            body = position + _RECORD.size
            if opcode == _MESSAGE:
                fields = _MESSAGE_FIELDS.unpack_from(records, body)
                yield (*fields, position,
                       bytes(view[body + _MESSAGE_FIELDS.size:body + length]))
            elif opcode in (_SCHEMA, _CHANNEL):
                self._definition(opcode, records[body:body + length])
            position = body + length


def _mcap_file(path):
    """The .mcap file of a bag folder (from metadata.yaml if present) or the file itself."""
    path = Path(path)
    if path.is_file():
        return path
    if not path.is_dir():
        raise LogError(f"bag {path} does not exist")
    metadata = path / METADATA_FILE
    if metadata.is_file():
        try:
            information = yaml.load(metadata.read_text(), Loader=_YAML_LOADER)
            names = information["rosbag2_bagfile_information"]["relative_file_paths"]
        except (OSError, yaml.YAMLError, KeyError, TypeError) as error:
            raise LogError(f"cannot read {metadata}: {error}") from None
        if len(names) != 1 or not (path / names[0]).is_file():
            raise LogError(f"{metadata} names {names}; one existing .mcap file is supported")
        return path / names[0]
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise LogError(f"bag folder {path} has no metadata.yaml and {len(files)} .mcap files")
    return files[0]


class BagReader:
    """Reads a bag folder (or an .mcap file), also one whose writer crashed: everything up to
    the last complete chunk. Messages come in log-time order."""

    def __init__(self, path):
        self.path = Path(path)
        self.mcap_path = _mcap_file(path)
        self._scan = _Scan(self.mcap_path)
        self.topics = {topic.name: topic for topic in self._scan.topics()}
        self._typestore = None

    @property
    def complete(self):
        """Whether the file has its summary and footer (False after a crash, until reindex)."""
        return self._scan.complete

    @property
    def start_time(self):
        return min((chunk.start for chunk in self._scan.chunks), default=0)

    @property
    def end_time(self):
        return max((chunk.end for chunk in self._scan.chunks), default=0)

    def messages(self, topics=None):
        """Iterate :class:`BagMessage` of ``topics`` (names; default all) by log time."""
        wanted = {t.channel_id: t for t in self.topics.values()
                  if topics is None or t.name in topics}
        scan, heap, order = self._scan, [], 0
        try:
            stream = open(self.mcap_path, "rb")
        except OSError as error:
            raise LogError(f"cannot read {self.mcap_path}: {error.strerror}") from None
        with stream:
            blocks = [(chunk.start, chunk) for chunk in scan.chunks]
            if scan.loose:
                blocks.append((0, None))
            for start, chunk in sorted(blocks, key=lambda block: block[0]):
                while heap and heap[0][0] < start:
                    yield heapq.heappop(heap)[2]
                records = (self._loose(stream) if chunk is None
                           else scan.chunk_records(chunk, stream))
                for channel, sequence, log_time, publish_time, _, data in scan.messages(records):
                    topic = wanted.get(channel)
                    if topic is not None:
                        heapq.heappush(heap, (log_time, order, BagMessage(
                            topic.name, topic.type, log_time, publish_time, sequence, data)))
                        order += 1
            while heap:
                yield heapq.heappop(heap)[2]

    def _loose(self, stream):
        records = bytearray()
        for position in self._scan.loose:
            stream.seek(position)
            length = _RECORD.unpack(stream.read(_RECORD.size))[1]
            records += _RECORD.pack(_MESSAGE, length) + stream.read(length)
        return bytes(records)

    def decode(self, message):
        """The message as an object (a rosbags dataclass), from the definitions in the bag."""
        from rosbags.typesys import get_typestore, get_types_from_msg, Stores
        from rosbags.typesys.msg import normalize_msgtype
        if self._typestore is None:
            self._typestore = get_typestore(Stores.EMPTY)
            types = {}
            for topic in self.topics.values():
                types.update(get_types_from_msg(topic.definition, topic.type))
            self._typestore.register(types)
        return self._typestore.deserialize_cdr(message.data, normalize_msgtype(message.type))

    def counts(self):
        """{topic: message count} (decodes every chunk)."""
        names = {t.channel_id: t.name for t in self.topics.values()}
        result = dict.fromkeys(self.topics, 0)
        with open(self.mcap_path, "rb") as stream:
            for chunk in self._scan.chunks:
                for channel, entries in _chunk_indexes(self._scan, chunk, stream).items():
                    if channel in names:
                        result[names[channel]] += len(entries) // 2
        return result


def _chunk_indexes(scan, chunk, stream):
    """{channel: array of (log time, offset) pairs} of the messages of a chunk."""
    indexes = {}
    for channel, _, log_time, _, offset, _ in scan.messages(scan.chunk_records(chunk, stream)):
        entries = indexes.setdefault(channel, array("Q"))
        entries.append(log_time)
        entries.append(offset)
    return indexes


@dataclass(frozen=True)
class ReindexReport:
    """What :func:`reindex` did."""

    mcap_path: Path
    was_complete: bool
    chunks: int
    messages: int
    dropped_bytes: int


def reindex(path):
    """Make a bag whose writer died readable by every tool: drop the torn tail (and any chunk
    failing its CRC, with everything after it), regenerate missing message indexes, append the
    summary and footer, and rewrite ``metadata.yaml`` from the MCAP file. A complete bag only
    gets its ``metadata.yaml`` rewritten."""
    path = Path(path)
    folder = path if path.is_dir() else path.parent
    mcap_path = (sorted(folder.glob("*.mcap")) or [None])[0] if path.is_dir() else path
    if mcap_path is None:
        raise LogError(f"bag folder {folder} holds no .mcap file")
    scan = _Scan(mcap_path)
    if not scan.header:
        raise LogError(f"{mcap_path} ends before its MCAP header: nothing was recorded")
    cut, tail = scan.valid_end, b""
    try:
        with open(mcap_path, "rb") as stream:
            for position, chunk in enumerate(scan.chunks):
                try:
                    indexes = _chunk_indexes(scan, chunk, stream)
                except LogError:
                    cut, scan.chunks = chunk.offset, scan.chunks[:position]
                    break
                if set(chunk.index_offsets) != set(indexes):  # torn after the chunk itself
                    cut = chunk.offset + chunk.length
                    chunk.index_offsets = {}
                    tail = _index_records(chunk, indexes)
                    scan.chunks = scan.chunks[:position + 1]
                    break
                chunk.counts = {channel: len(entries) // 2 for channel, entries in indexes.items()}
        topics, totals = scan.topics(), _totals(scan.chunks)
        information = _metadata(topics, totals, mcap_path.name)
        repaired = not scan.complete or cut < scan.valid_end
        if repaired:
            with open(mcap_path, "r+b") as stream:
                stream.truncate(cut)
                stream.seek(cut)
                stream.write(tail + _summary(topics, scan.chunks, totals, information,
                                             cut + len(tail)))
                os.fsync(stream.fileno())
    except OSError as error:
        raise LogError(f"cannot reindex {mcap_path}: {error.strerror}") from None
    _write_metadata_file(folder, information)
    return ReindexReport(mcap_path, not repaired, len(scan.chunks),
                         information["message_count"], scan.size - cut if repaired else 0)
