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

The package's modules: :mod:`.definitions` (schema texts and type hashes), :mod:`.metadata`
(the rosbag2 layout), :mod:`.writer`, :mod:`.reader`, :mod:`.reindex`.
"""

from elbow_motor_program.recording.bag.definitions import (DEFINITION_SEPARATOR, message_definition,
                                                           type_hash)
from elbow_motor_program.recording.bag.metadata import (CHUNK_SIZE, METADATA_FILE, TopicInfo,
                                                        qos_profile)
from elbow_motor_program.recording.bag.reader import BagMessage, BagReader
from elbow_motor_program.recording.bag.reindex import DroppedChunk, ReindexReport, reindex
from elbow_motor_program.recording.bag.writer import BagWriter, new_bag_path

__all__ = ["BagMessage", "BagReader", "BagWriter", "CHUNK_SIZE", "DEFINITION_SEPARATOR",
           "DroppedChunk", "METADATA_FILE", "ReindexReport", "TopicInfo", "message_definition",
           "new_bag_path", "qos_profile", "reindex", "type_hash"]
