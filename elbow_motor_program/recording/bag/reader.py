"""The tolerant bag reader: every intact chunk of a bag, complete or cut short by a crash."""


from dataclasses import dataclass
import heapq
import os
from pathlib import Path
import struct

from mcap.exceptions import InvalidMagic, McapError
from mcap.records import Channel, Chunk, DataEnd, Footer, Header, Message, MessageIndex, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
import yaml

from elbow_motor_program.core.errors import LogError
from elbow_motor_program.recording.bag.metadata import METADATA_FILE, YAML_LOADER, TopicInfo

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


class Scan:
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
            raise CorruptChunk(self.path, chunk, error) from None

    def topics(self):
        """TopicInfo of every channel whose schema is known, in channel order."""
        result = []
        for channel in sorted(self.channels.values(), key=lambda channel: channel.id):
            schema = self.schemas.get(channel.schema_id)
            if schema is None:
                continue
            qos = yaml.load(channel.metadata.get("offered_qos_profiles") or "[]",
                            Loader=YAML_LOADER)
            result.append(TopicInfo(
                channel.topic, schema.name, schema.data.decode(),
                channel.metadata.get("topic_type_hash", ""), qos if isinstance(qos, list) else [],
                channel.message_encoding, channel.id, schema.id))
        return result


class CorruptChunk(LogError):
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
            information = yaml.load(metadata.read_text(), Loader=YAML_LOADER)
        except (OSError, yaml.YAMLError) as error:
            raise LogError(f"cannot read {metadata}: {error}") from None
        try:
            names = information["rosbag2_bagfile_information"]["relative_file_paths"]
        except (KeyError, TypeError):
            raise LogError(f"{metadata} is not rosbag2 metadata (it has no "
                           "rosbag2_bagfile_information.relative_file_paths): a bag folder holds "
                           "the metadata.yaml its writer wrote") from None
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
        self._scan = Scan(self.mcap_path)
        self.topics = {topic.name: topic for topic in self._scan.topics()}
        self._typestore = None

    @property
    def complete(self):
        """Whether the file has its summary and footer (False after a crash, until reindex)."""
        return self._scan.complete

    def damage(self):
        """A sentence on what is missing from the bag, or None if it is whole: a file cut short
        (its writer stopped without closing it) and the messages metadata.yaml counts that the
        file does not hold (they were in the chunk being written)."""
        if self.complete:
            return None
        held = sum(sum((chunk.counts or {}).values()) for chunk in self._scan.chunks) + len(
            self._scan.loose)
        counted = None
        metadata = self.path / METADATA_FILE if self.path.is_dir() else None
        if metadata is not None and metadata.is_file():
            try:
                information = yaml.load(metadata.read_text(), Loader=YAML_LOADER)
                counted = int(information["rosbag2_bagfile_information"]["message_count"])
            except (OSError, yaml.YAMLError, KeyError, TypeError, ValueError):
                counted = None
        lost = (f"; metadata.yaml counts {counted} messages, the file holds {held}"
                if counted is not None and counted > held else f"; it holds {held} messages")
        return (f"{self.path} was cut short (no MCAP summary: its writer stopped without closing "
                f"it): what follows reads up to its last complete chunk{lost}; "
                f"`elbow-motor-program reindex {self.path}` makes it whole for every tool")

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
