"""rosbag2 bags (MCAP storage, CDR messages) without rosbag2 and without rclpy.

A bag is a folder holding ``metadata.yaml`` (rosbag2 metadata version 9, as Jazzy writes it)
and one ``<folder name>_0.mcap`` file: profile ``ros2``, schema encoding ``ros2msg`` with the
complete definition text (dependencies appended in rosbag2's ``===...\\nMSG: pkg/msg/Name``
format), message encoding ``cdr``, channel metadata ``offered_qos_profiles`` and
``topic_type_hash``, and a ``rosbag2`` metadata record with the serialised metadata. The MCAP
records (chunks, CRCs, message indexes, statistics, summary) are written by ``mcap.writer`` and
read by ``mcap.stream_reader``; this module adds what they lack for a recorder.

Crash safety. Schema and channel records are written and flushed outside chunks as soon as a
topic is added (so no chunk is needed to read any other). Messages collect in memory and go to
the file as one complete chunk (plus its message indexes) when the chunk reaches ``chunk_size``
bytes or ``max_chunk_duration`` seconds (checked at every write and by :meth:`BagWriter.poll`).
After every chunk ``metadata.yaml`` is rewritten atomically, so a writer killed at any instant
leaves a bag that is valid up to its last complete chunk: :class:`BagReader` reads it as it is,
and :func:`reindex` rewrites it whole (summary and footer included), after which every
MCAP/rosbag2 tool opens it. Only process crashes are covered: without ``fsync`` a power loss
may drop what the operating system had not yet written (chunk CRCs let :func:`reindex` see it).

Recovery. :func:`reindex` keeps every intact chunk: a chunk failing its CRC or its
decompression is skipped and reported (bytes, log times, message count from its message
indexes), and so is the incomplete tail. The original file is kept beside the repaired one as
``<name>.mcap.orig``.

The message-definition text and the RIHS01 type hash of an interface come from the rosidl files
installed in ``<prefix>/share/<package>/`` (found with ament_index_python): ``msg/<Name>.msg``,
``srv/<Name>.srv`` (split at ``---`` for ``<Name>_Request`` and ``<Name>_Response``) and the
generated ``<Name>.json`` for the hash.
"""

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

from mcap.data_stream import RecordBuilder
from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, MessageIndex, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, IndexType, Writer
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
#: Largest uncompressed chunk by default [bytes].
CHUNK_SIZE = 768 * 1024
#: Suffix under which :func:`reindex` keeps the original of a rewritten .mcap file.
ORIGINAL_SUFFIX = ".orig"

_COMPRESSIONS = {"none": CompressionType.NONE, "zstd": CompressionType.ZSTD,
                 "lz4": CompressionType.LZ4}
_CHUNK_COMPRESSIONS = {"": "none", "zstd": "zstd", "lz4": "lz4"}
_MESSAGE_OVERHEAD = 31  # bytes of a message record besides its data (opcode, length, fields)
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
    if part not in ("Request", "Response", "Event") or not base:
        raise LogError(f"{type_name}: only the _Request, _Response and _Event messages of a "
                       f"service have a definition here")
    if part == "Event":  # service introspection: what rosidl generates, as rosbag2 writes it
        return (f"service_msgs/msg/ServiceEventInfo info\n"
                f"{package}/srv/{base}_Request[<=1] request\n"
                f"{package}/srv/{base}_Response[<=1] response\n")
    path = _share(package) / "srv" / f"{base}.srv"
    sections = _SRV_SEPARATOR.split(_read(path), maxsplit=1)
    if len(sections) != 2:
        raise LogError(f"{path} has no '---' line between request and response")
    return sections[0 if part == "Request" else 1]


def _dependencies(text, package):
    """The normalised ``pkg/msg/Name`` (or ``pkg/srv/Name_Request``) types of the fields of a
    .msg text."""
    found = set()
    for line in text.splitlines():
        tokens = line.split("#", 1)[0].split()
        if not tokens:
            continue
        base = tokens[0].split("[", 1)[0].split("<=", 1)[0]
        if base in _PRIMITIVES:
            continue
        parts = base.split("/")
        if len(parts) == 1:
            found.add("/".join((package, "msg", base)))
        else:  # pkg/Name or pkg/msg/Name; pkg/srv/Name_Request in a service event
            found.add("/".join((parts[0], parts[1] if len(parts) == 3 else "msg", parts[-1])))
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


def _channel_metadata(topic):
    qos = (yaml.dump(list(topic.offered_qos), Dumper=_YAML_DUMPER, sort_keys=False).strip()
           if topic.offered_qos else "")
    return {"offered_qos_profiles": qos, "topic_type_hash": topic.type_hash}


def _metadata(topics, counts, start, end, mcap_name):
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


def _add_metadata_record(writer, information):
    writer.add_metadata("rosbag2", {"serialized_metadata": yaml.dump(
        information, Dumper=_YAML_DUMPER, sort_keys=False)})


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


def _mcap_writer(file, compression, chunk_size=CHUNK_SIZE):
    """An ``mcap`` Writer (``chunk_size=None``: it never closes a chunk by itself)."""
    try:
        return Writer(file, chunk_size=chunk_size or 2**63, compression=_COMPRESSIONS[compression],
                      index_types=IndexType.CHUNK | IndexType.MESSAGE | IndexType.METADATA)
    except McapError as error:  # the compression library is not installed
        raise LogError(f"compression {compression!r} is not available: {error}") from None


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

    def __init__(self, path, *, chunk_size=CHUNK_SIZE, max_chunk_duration=0.5,
                 compression="none", min_free_space=64 * 2**20):
        self.path = Path(path)
        if compression not in _COMPRESSIONS:
            raise LogError(f"compression {compression!r} is not one of {sorted(_COMPRESSIONS)}")
        if not max_chunk_duration > 0 or not chunk_size > 0:
            raise LogError("chunk_size and max_chunk_duration must be positive")
        self.chunk_size, self.max_chunk_duration = int(chunk_size), float(max_chunk_duration)
        self.mcap_path = self.path / f"{self.path.name}_0.mcap"
        self.topics, self._by_name, self._schemas = [], {}, {}
        self._counts, self._open = {}, {}  # {channel: messages} in written chunks / the open one
        self._chunks, self._first, self._last = 0, 0, 0
        self._open_bytes, self._opened, self._open_start, self._open_end = 0, 0.0, 0, 0
        self._file, self._failure = None, None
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
        # Every chunk is closed here (by size or by age, with the Writer's public flush), so
        # that metadata.yaml is rewritten after each one.
        self._mcap = _mcap_writer(self._file, compression, chunk_size=None)
        self._guard(self._mcap.start, PROFILE, LIBRARY)
        self._guard(self._file.flush)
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
        topic = TopicInfo(name, type_name,
                          message_definition(type_name) if definition is None else definition,
                          type_hash_string, list(offered_qos), serialization_format)
        records = RecordBuilder()
        topic.schema_id = self._schemas.get(type_name, 0)
        if not topic.schema_id:
            data = topic.definition.encode()
            topic.schema_id = self._schemas[type_name] = self._mcap.register_schema(
                type_name, "ros2msg", data)
            Schema(topic.schema_id, data, "ros2msg", type_name).write(records)
        metadata = _channel_metadata(topic)
        topic.channel_id = self._mcap.register_channel(name, serialization_format,
                                                       topic.schema_id, metadata)
        Channel(topic.channel_id, name, serialization_format, metadata,
                topic.schema_id).write(records)
        # The Writer keeps these records in the open chunk only. Written here too, outside
        # chunks and at once, they survive a crash and a corrupt chunk (MCAP allows identical
        # duplicates). Safe between Writer calls: it has nothing buffered then, and takes chunk
        # offsets from the file position.
        self._guard(self._write_now, records.end())
        self.topics.append(topic)
        self._by_name[name] = topic
        self._counts[topic.channel_id] = self._open[topic.channel_id] = 0
        self._write_metadata()
        return topic.channel_id

    def topic(self, name):
        """The :class:`TopicInfo` of a registered topic, or None."""
        return self._by_name.get(name)

    def write(self, channel_id, data, log_time, publish_time=None, sequence=0):
        """Add one serialised message; times in ns since the epoch (publish defaults to log)."""
        try:
            self._open[channel_id] += 1
        except KeyError:
            raise LogError(f"{self.path}: unknown channel id {channel_id}") from None
        if not self._open_bytes:
            self._opened, self._open_start, self._open_end = time.monotonic(), log_time, log_time
        elif log_time < self._open_start:
            self._open_start = log_time
        elif log_time > self._open_end:
            self._open_end = log_time
        self._mcap.add_message(channel_id, log_time, data,
                               log_time if publish_time is None else publish_time, sequence)
        self._open_bytes += _MESSAGE_OVERHEAD + len(data)
        if (self._open_bytes >= self.chunk_size
                or time.monotonic() - self._opened >= self.max_chunk_duration):
            self.flush()

    def poll(self):
        """Write the open chunk if it is older than ``max_chunk_duration`` (call periodically)."""
        if self._open_bytes and time.monotonic() - self._opened >= self.max_chunk_duration:
            self.flush()

    def flush(self):
        """Write the open chunk and its message indexes, then rewrite ``metadata.yaml``."""
        if not self._open_bytes:
            return
        self._guard(self._mcap.flush)  # public: finishes the open chunk, flushes the file
        for channel, count in self._open.items():
            self._counts[channel] += count
            self._open[channel] = 0
        self._first = min(self._first, self._open_start) if self._chunks else self._open_start
        self._last = max(self._last, self._open_end)
        self._chunks += 1
        self._open_bytes = 0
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
        self._guard(self._finish, information)
        self._file = None
        _write_metadata_file(self.path, information)

    def information(self):
        """The metadata of what is on disk (complete chunks only)."""
        return _metadata(self.topics, self._counts, self._first, self._last, self.mcap_path.name)

    @property
    def message_count(self):
        """Messages in complete chunks plus the open one."""
        return sum(self._counts.values()) + sum(self._open.values())

    def topic_message_count(self, name):
        """Messages of topic ``name`` written so far (0 for an unregistered topic)."""
        topic = self.topic(name)
        if topic is None:
            return 0
        return self._counts[topic.channel_id] + self._open[topic.channel_id]

    def __enter__(self):
        return self

    def __exit__(self, *exc_info):
        self.close()

    # -- internals -----------------------------------------------------------------------------
    def _guard(self, action, *args):
        """Run a writing action; after an OSError the file is left as it is (for reindex)."""
        if self._file is None:
            raise self._failure or LogError(f"{self.mcap_path} is closed")
        try:
            return action(*args)
        except OSError as error:
            file, self._file = self._file, None
            try:
                file.close()
            except OSError:
                pass  # the write error is the one to report
            self._failure = LogError(f"cannot write {self.mcap_path}: {error.strerror}; the "
                                     f"bag is readable up to its last complete chunk")
            raise self._failure from None

    def _write_now(self, data):
        self._file.write(data)
        self._file.flush()

    def _finish(self, information):
        _add_metadata_record(self._mcap, information)
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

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


@dataclass
class _Place:
    """A chunk found in a file: its bytes, its header's log times, its message indexes."""

    offset: int
    length: int  # of the chunk record
    start_time: int
    end_time: int
    compression: str
    index_length: int = 0
    counts: dict = None  # {channel: messages} from the message indexes, if there were any


class _Scan:
    """One tolerant pass (``mcap`` StreamReader) over the records of an MCAP file: schemas and
    channels (wherever they are, the summary included), the chunks and loose messages of the
    data section, and where its readable part ends (a torn or corrupt record stops the pass)."""

    def __init__(self, path):
        self.path = Path(path)
        self.header, self.schemas, self.channels, self.chunks, self.loose = None, {}, {}, [], []
        self.data_end = self.complete = False
        self.valid_end = 0
        try:
            with open(self.path, "rb") as stream:
                self.size = os.fstat(stream.fileno()).st_size
                self._read(stream)
        except OSError as error:
            raise LogError(f"cannot read {self.path}: {error.strerror}") from None

    def _read(self, stream):
        position = self.valid_end = 8  # after the magic
        try:
            for record in StreamReader(stream, emit_chunks=True,
                                       record_size_limit=self.size).records:
                end = stream.tell()
                self._add(record, position, end)
                if not self.data_end or isinstance(record, DataEnd):
                    self.valid_end = end
                position = end
            self.complete = True
        except InvalidMagic:
            if self.header is None:
                raise LogError(f"{self.path} is not an MCAP file (bad magic)") from None
        except (McapError, struct.error, ValueError):
            pass  # torn or corrupt: the rest cannot be framed

    def _add(self, record, offset, end):
        if isinstance(record, Header):
            self.header = record
        elif isinstance(record, Schema):
            self.schemas.setdefault(record.id, record)
        elif isinstance(record, Channel):
            self.channels.setdefault(record.id, record)
        elif self.data_end or isinstance(record, Footer):
            return  # the summary's indexes are regenerated, never trusted
        elif isinstance(record, Chunk):
            self.chunks.append(_Place(offset, end - offset, record.message_start_time,
                                      record.message_end_time, record.compression))
        elif isinstance(record, MessageIndex) and self.chunks and offset == _end(self.chunks[-1]):
            chunk = self.chunks[-1]
            chunk.index_length += end - offset
            chunk.counts = {**(chunk.counts or {}), record.channel_id: len(record.records)}
        elif isinstance(record, Message):
            self.loose.append(record)
        elif isinstance(record, DataEnd):
            self.data_end = True

    def chunk_records(self, stream, chunk):
        """The records inside a chunk; LogError if it cannot be decompressed or fails its CRC."""
        stream.seek(chunk.offset)
        try:
            record = next(StreamReader(stream, skip_magic=True, emit_chunks=True).records)
            if not record.compression and len(record.data) != record.uncompressed_size:
                raise ValueError("size mismatch")
            return breakup_chunk(record, validate_crc=True)
        except Exception as error:  # the decompressors have exception types of their own
            raise _CorruptChunk(self.path, chunk, error) from None

    def topics(self):
        """TopicInfo of every channel whose schema is known, in channel order."""
        result = []
        for channel in sorted(self.channels.values(), key=lambda channel: channel.id):
            schema = self.schemas.get(channel.schema_id)
            if schema is None:
                continue
            qos = yaml.load(channel.metadata.get("offered_qos_profiles") or "[]",
                            Loader=_YAML_LOADER)
            result.append(TopicInfo(
                channel.topic, schema.name, schema.data.decode(),
                channel.metadata.get("topic_type_hash", ""), qos if isinstance(qos, list) else [],
                channel.message_encoding, channel.id, schema.id))
        return result


class _CorruptChunk(LogError):
    def __init__(self, path, chunk, error):
        self.reason = ("CRC mismatch" if "crc" in str(error) else
                       f"{type(error).__name__}: {error}".rstrip(": "))
        super().__init__(f"{path}: the chunk at byte {chunk.offset} is corrupt ({self.reason}); "
                         f"`elbow-motor-program reindex` recovers the other chunks")


def _end(chunk):
    return chunk.offset + chunk.length + chunk.index_length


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
        return min([c.start_time for c in self._scan.chunks]
                   + [m.log_time for m in self._scan.loose], default=0)

    @property
    def end_time(self):
        return max([c.end_time for c in self._scan.chunks]
                   + [m.log_time for m in self._scan.loose], default=0)

    def messages(self, topics=None):
        """Iterate :class:`BagMessage` of ``topics`` (names; default all) by log time."""
        wanted = {t.channel_id: t for t in self.topics.values()
                  if topics is None or t.name in topics}
        scan, heap, order = self._scan, [], 0
        blocks = sorted((chunk.start_time, number, chunk)
                        for number, chunk in enumerate(scan.chunks))
        if scan.loose:
            blocks.insert(0, (0, -1, None))
        try:
            stream = open(self.mcap_path, "rb")
        except OSError as error:
            raise LogError(f"cannot read {self.mcap_path}: {error.strerror}") from None
        with stream:
            for start, _, chunk in blocks:
                while heap and heap[0][0] < start:
                    yield heapq.heappop(heap)[2]
                for record in scan.loose if chunk is None else scan.chunk_records(stream, chunk):
                    topic = wanted.get(record.channel_id) if isinstance(record, Message) else None
                    if topic is not None:
                        heapq.heappush(heap, (record.log_time, order, BagMessage(
                            topic.name, topic.type, record.log_time, record.publish_time,
                            record.sequence, record.data)))
                        order += 1
            while heap:
                yield heapq.heappop(heap)[2]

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
        typename = normalize_msgtype(message.type)
        try:
            return self._typestore.deserialize_cdr(message.data, typename)
        except Exception as error:  # rosbags' SerdeError
            if "size mismatch" not in str(error):
                raise
        # Fast-CDR (rclpy, the rmw) pads before an empty float64[] (4 bytes each); rosbags allows
        # 3 bytes of slack at the end and refuses such messages: parse them without that check.
        data = message.data
        msgdef = self._typestore.get_msgdef(typename)
        parse = msgdef.deserialize_cdr_le if data[1] else msgdef.deserialize_cdr_be
        return parse(data[4:], 0, msgdef.cls, self._typestore)[0]

    def counts(self):
        """{topic: message count} (decodes every chunk)."""
        result = dict.fromkeys(self.topics, 0)
        for message in self.messages():
            result[message.topic] += 1
        return result


# -- recovery ----------------------------------------------------------------------------------
@dataclass(frozen=True)
class DroppedChunk:
    """A chunk :func:`reindex` could not keep: bytes ``offset`` to ``offset + length`` of the
    original file (the chunk and its message indexes), the log times its header gives [ns]."""

    offset: int
    length: int
    start_time: int
    end_time: int
    messages: int | None  # from its message indexes; None if it had none
    reason: str


@dataclass(frozen=True)
class ReindexReport:
    """What :func:`reindex` did. ``chunks``: intact chunks of the original that were kept;
    ``messages``: messages in the bag now; the incomplete tail is ``tail_bytes`` from byte
    ``tail_offset`` (``tail_after_data``: only summary bytes, no messages in it)."""

    mcap_path: Path
    was_complete: bool
    chunks: int
    messages: int
    start_time: int = 0
    dropped_chunks: tuple = ()
    tail_offset: int = 0
    tail_bytes: int = 0
    tail_after_data: bool = False
    unknown_channel_messages: int = 0
    original: Path | None = None  # where the original file was kept, if it was rewritten

    @property
    def dropped_bytes(self):
        return self.tail_bytes + sum(chunk.length for chunk in self.dropped_chunks)


class _Recovery:
    """The intact content of a scanned file, chunk by chunk, optionally copied to a Writer."""

    def __init__(self, scan):
        self.scan, self.dropped, self.kept, self.unknown = scan, [], 0, 0
        self.ids, self.schema_ids, self.topics, self.counts = {}, {}, [], {}
        self.start, self.end = None, 0

    def run(self, writer=None):
        """Read every chunk (and loose message); with ``writer``, write what is intact."""
        scan = self.scan
        if writer is not None:
            writer.start(scan.header.profile, LIBRARY)
            for channel_id in sorted(scan.channels):
                self._channel(writer, channel_id)
        with open(scan.path, "rb") as stream:
            for chunk in scan.chunks:
                try:
                    records = scan.chunk_records(stream, chunk)
                except _CorruptChunk as error:
                    self.dropped.append(DroppedChunk(
                        chunk.offset, chunk.length + chunk.index_length, chunk.start_time,
                        chunk.end_time, None if chunk.counts is None else sum(
                            chunk.counts.values()), error.reason))
                    continue
                self.kept += 1
                self._copy(writer, records)
        self._copy(writer, scan.loose)
        return self

    def information(self, mcap_name):
        return _metadata(self.topics, self.counts, self.start or 0, self.end, mcap_name)

    def _copy(self, writer, records):
        for record in records:
            if isinstance(record, Schema):  # (other writers define them inside chunks)
                self.scan.schemas.setdefault(record.id, record)
            elif isinstance(record, Channel):
                self.scan.channels.setdefault(record.id, record)
            elif isinstance(record, Message):
                channel = self._channel(writer, record.channel_id)
                if channel is None:
                    self.unknown += 1
                    continue
                self.counts[channel] += 1
                self.start = record.log_time if self.start is None else min(self.start,
                                                                            record.log_time)
                self.end = max(self.end, record.log_time)
                if writer is not None:
                    writer.add_message(channel, record.log_time, record.data,
                                       record.publish_time, record.sequence)

    def _channel(self, writer, channel_id):
        """The channel id in the output of a channel of the input (None if it is unknown)."""
        if channel_id not in self.ids:
            channel = self.scan.channels.get(channel_id)
            schema = self.scan.schemas.get(getattr(channel, "schema_id", 0))
            if schema is None:  # no definition: these messages cannot be written
                return None
            new_id = channel_id
            if writer is not None:
                if schema.id not in self.schema_ids:
                    self.schema_ids[schema.id] = writer.register_schema(
                        schema.name, schema.encoding, schema.data)
                new_id = writer.register_channel(channel.topic, channel.message_encoding,
                                                 self.schema_ids[schema.id], channel.metadata)
            self.ids[channel_id], self.counts[new_id] = new_id, 0
            (topic,) = [t for t in self.scan.topics() if t.channel_id == channel_id]
            topic.channel_id, topic.schema_id = new_id, self.schema_ids.get(schema.id, schema.id)
            self.topics.append(topic)
        return self.ids[channel_id]


def _reindex_target(path):
    path = Path(path)
    if not path.is_dir():
        if not path.is_file():
            raise LogError(f"bag {path} does not exist")
        return path
    files = sorted(path.glob("*.mcap"))
    if len(files) != 1:
        raise LogError(f"bag folder {path} holds {len(files)} .mcap files; reindex needs one")
    return files[0]


def _free_name(path):
    number, candidate = 0, path
    while candidate.exists():
        number += 1
        candidate = path.with_name(f"{path.name}.{number}")
    return candidate


def reindex(path):
    """Make a bag whose writer died (or whose file was damaged) readable by every tool.

    A complete, intact bag only gets its ``metadata.yaml`` rewritten. Otherwise the file is
    rewritten with every intact chunk's messages (a chunk failing its CRC or decompression is
    skipped, also in the middle; the incomplete tail is dropped), a fresh summary and footer;
    the original stays beside it as ``<name>.mcap.orig`` (``.orig.1``... if taken) and the
    report says what was dropped. Running it twice is harmless.
    """
    mcap_path = _reindex_target(path)
    scan = _Scan(mcap_path)
    if scan.header is None:
        raise LogError(f"{mcap_path} ends before its MCAP header: nothing was recorded")
    temporary = mcap_path.with_name(mcap_path.name + ".tmp")
    tail = dict(tail_offset=scan.valid_end, tail_bytes=scan.size - scan.valid_end,
                tail_after_data=scan.data_end) if not scan.complete else {}
    try:
        recovery = _Recovery(scan).run() if scan.complete else None
        if recovery is not None and not recovery.dropped and not recovery.unknown:
            information = recovery.information(mcap_path.name)
            _write_metadata_file(mcap_path.parent, information)
            return ReindexReport(mcap_path, True, recovery.kept, information["message_count"],
                                 recovery.start or 0)
        free = shutil.disk_usage(mcap_path.parent).free
        if free < scan.size:
            raise LogError(f"only {free / 1e6:.1f} MB free beside {mcap_path}; reindex needs "
                           f"{scan.size / 1e6:.1f} MB for the repaired copy")
        compression = _CHUNK_COMPRESSIONS.get(scan.chunks[0].compression if scan.chunks else "",
                                              "none")
        with open(temporary, "wb") as file:
            writer = _mcap_writer(file, compression)
            recovery = _Recovery(scan).run(writer)
            information = recovery.information(mcap_path.name)
            _add_metadata_record(writer, information)
            writer.finish()
            file.flush()
            os.fsync(file.fileno())
        original = _free_name(mcap_path.with_name(mcap_path.name + ORIGINAL_SUFFIX))
        try:
            os.link(mcap_path, original)  # the original stays whole, under its new name too
        except OSError:  # a file system without hard links
            os.rename(mcap_path, original)
        os.replace(temporary, mcap_path)
    except OSError as error:
        raise LogError(f"cannot reindex {mcap_path}: {error.strerror}") from None
    finally:
        temporary.unlink(missing_ok=True)
    _write_metadata_file(mcap_path.parent, information)
    return ReindexReport(mcap_path, False, recovery.kept, information["message_count"],
                         recovery.start or 0, tuple(recovery.dropped),
                         unknown_channel_messages=recovery.unknown, original=original, **tail)
