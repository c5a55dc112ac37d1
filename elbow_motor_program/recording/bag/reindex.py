"""Recovery of a bag cut short or damaged: :func:`reindex` rewrites it whole, keeping every intact
chunk, and reports what it dropped."""


from dataclasses import dataclass
import os
from pathlib import Path
import shutil

from mcap.records import Channel, Message, Schema

from elbow_motor_program.core.errors import LogError
from elbow_motor_program.recording.bag.metadata import (CHUNK_COMPRESSIONS, LIBRARY, add_metadata_record,
                                                        bag_information, mcap_writer, write_metadata_file)
from elbow_motor_program.recording.bag.reader import CorruptChunk, Scan

ORIGINAL_SUFFIX = ".orig"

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
                except CorruptChunk as error:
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
        return bag_information(self.topics, self.counts, self.start or 0, self.end, mcap_name)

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
    scan = Scan(mcap_path)
    if scan.header is None:
        raise LogError(f"{mcap_path} ends before its MCAP header: nothing was recorded")
    temporary = mcap_path.with_name(mcap_path.name + ".tmp")
    tail = dict(tail_offset=scan.valid_end, tail_bytes=scan.size - scan.valid_end,
                tail_after_data=scan.data_end) if not scan.complete else {}
    try:
        recovery = _Recovery(scan).run() if scan.complete else None
        if recovery is not None and not recovery.dropped and not recovery.unknown:
            information = recovery.information(mcap_path.name)
            write_metadata_file(mcap_path.parent, information)
            return ReindexReport(mcap_path, True, recovery.kept, information["message_count"],
                                 recovery.start or 0)
        free = shutil.disk_usage(mcap_path.parent).free
        if free < scan.size:
            raise LogError(f"only {free / 1e6:.1f} MB free beside {mcap_path}; reindex needs "
                           f"{scan.size / 1e6:.1f} MB for the repaired copy")
        compression = CHUNK_COMPRESSIONS.get(scan.chunks[0].compression if scan.chunks else "",
                                              "none")
        with open(temporary, "wb") as file:
            writer = mcap_writer(file, compression)
            recovery = _Recovery(scan).run(writer)
            information = recovery.information(mcap_path.name)
            add_metadata_record(writer, information)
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
    write_metadata_file(mcap_path.parent, information)
    return ReindexReport(mcap_path, False, recovery.kept, information["message_count"],
                         recovery.start or 0, tuple(recovery.dropped),
                         unknown_channel_messages=recovery.unknown, original=original, **tail)
