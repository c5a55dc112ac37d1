"""The bag writer: topics, messages collected into chunks, crash-safe metadata (see the
package's docstring)."""


import os
from pathlib import Path
import shutil
import time

from mcap.data_stream import RecordBuilder
from mcap.records import Channel, Schema

from elbow_motor_program.core.errors import LogError
from elbow_motor_program.recording.bag.definitions import message_definition, split_type, type_hash
from elbow_motor_program.recording.bag.metadata import (CHUNK_SIZE, COMPRESSIONS, LIBRARY, MESSAGE_OVERHEAD,
                                                        PROFILE, TopicInfo, add_metadata_record,
                                                        bag_information, channel_metadata, mcap_writer,
                                                        write_metadata_file)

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
        if compression not in COMPRESSIONS:
            raise LogError(f"compression {compression!r} is not one of {sorted(COMPRESSIONS)}")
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
        self._mcap = mcap_writer(self._file, compression, chunk_size=None)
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
            type_hash_string = type_hash(type_name) if split_type(type_name)[1] == "msg" else ""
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
        metadata = channel_metadata(topic)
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
        self._open_bytes += MESSAGE_OVERHEAD + len(data)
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
        write_metadata_file(self.path, information)

    def information(self):
        """The metadata of what is on disk (complete chunks only)."""
        return bag_information(self.topics, self._counts, self._first, self._last, self.mcap_path.name)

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
        add_metadata_record(self._mcap, information)
        self._mcap.finish()
        self._file.flush()
        os.fsync(self._file.fileno())
        self._file.close()

    def _write_metadata(self):
        write_metadata_file(self.path, self.information())
