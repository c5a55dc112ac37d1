"""The bag core: rosbag2/MCAP layout, independent decoders, crash safety, errors."""

import errno
import math
import os
from pathlib import Path
import shutil
import signal
import struct
import subprocess
import sys
import time
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.writer import MCAP0_MAGIC
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader, ReaderError
from rosbags.serde import SerdeError
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.msg import normalize_msgtype

from elbow_motor_program.apps.cli import main
from elbow_motor_program.recording.bag import writer as bag_module
from elbow_motor_program.recording.bag import (DEFINITION_SEPARATOR, BagReader, BagWriter, message_definition,
                                     qos_profile, reindex, type_hash)
from elbow_motor_program.core.errors import LogError

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message, serialize_message
from rcl_interfaces.msg import Parameter, ParameterEvent, ParameterValue
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray

from elbow_motor_program.ros.conversions import matrix_to_multiarray
from elbow_motor_program_interfaces.srv import PlanMovement

from ros_helpers import spin_until, spinning

REPO = Path(__file__).resolve().parents[1]
SRV = "elbow_motor_program_interfaces/srv/PlanMovement"


def sample_messages():
    """(topic, type name, message) of every type the recorder stores, with non-trivial values."""
    program = np.vstack([np.linspace(0, 0.25, 11), np.linspace(1.4, 2.0, 11), np.r_[np.ones(5),
                                                                                   np.zeros(6)]])
    joint = JointState(name=["elbow"], position=[1.25], velocity=[-0.5], effort=[3.5])
    joint.header.stamp.sec, joint.header.stamp.nanosec = 1_700_000_000, 123_456_789
    joint.header.frame_id = "forearm"
    response = PlanMovement.Response(
        success=True, message="Planned 80.0 deg -> 116.0 deg", duration=0.25, cost=484.0,
        commands=matrix_to_multiarray(program), prediction=matrix_to_multiarray(program[:2]),
        prediction_names=["theta", "theta_dot"], solver_status="Solve_Succeeded", iterations=26,
        solve_time=0.2, final_error=1e-7, max_deviation=2e-7, active_bounds=["N(t) at P_h", "x"])
    event = ParameterEvent(node="/spinal_plant", new_parameters=[
        Parameter(name="inertia", value=ParameterValue(type=3, double_value=0.12)),
        Parameter(name="publish_rate", value=ParameterValue(type=3, double_value=200.0)),
        Parameter(name="use_sim_time", value=ParameterValue(type=1, bool_value=False))])
    event.stamp.sec = 17
    return [
        ("/motor_program/program", "std_msgs/msg/Float64MultiArray", matrix_to_multiarray(program)),
        ("/joint_states", "sensor_msgs/msg/JointState", joint),
        ("/spinal_plant/state", "std_msgs/msg/Float64MultiArray",
         Float64MultiArray(data=[float(v) for v in range(9)])),
        ("/spinal_plant/external_torque", "std_msgs/msg/Float64", Float64(data=-2.5)),
        ("/motor_program/plan/request", f"{SRV}_Request",
         PlanMovement.Request(p0=math.radians(80), pf=math.radians(116), p_h=1.0, duration=0.25,
                              execute=True, intervals=100, ri_gain=1.5)),
        ("/motor_program/plan/response", f"{SRV}_Response", response),
        ("/recorder/parameters", "rcl_interfaces/msg/ParameterEvent", event),
    ]


@pytest.fixture
def payloads(ros_context):
    """{topic: CDR bytes} as DDS delivers them (a raw subscription), as the recorder stores them."""
    node = Node("payloads", context=ros_context)
    qos = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
    received = {}
    for topic, _, message in sample_messages():
        node.create_publisher(type(message), topic, qos).publish(message)
        node.create_subscription(type(message), topic,
                                 lambda data, topic=topic: received.setdefault(topic, data), qos,
                                 raw=True)
    with spinning(ros_context, node) as executor:
        assert spin_until(executor, lambda: len(received) == len(sample_messages()), timeout=10)
    return received


def write_bag(path, payloads, repeat=3, **options):
    """A bag with ``repeat`` copies of every sample, 1 ms apart; returns the log times."""
    times = []
    with BagWriter(path, **options) as writer:
        channels = {topic: writer.add_topic(topic, type_name, offered_qos=[qos_profile()])
                    for topic, type_name, _ in sample_messages()}
        t = 1_700_000_000_000_000_000
        for _ in range(repeat):
            for topic, _, _ in sample_messages():
                writer.write(channels[topic], payloads[topic], t, t - 1000)
                times.append(t)
                t += 1_000_000
    return times


def assert_same(original, decoded, path="msg"):
    """Field by field: the rclpy message and a decoder's object hold the same values."""
    for name in original.get_fields_and_field_types():
        a, b = getattr(original, name), getattr(decoded, name)
        if hasattr(a, "get_fields_and_field_types"):
            assert_same(a, b, f"{path}.{name}")
        elif isinstance(a, (str, bool, int, float)):
            assert a == b, f"{path}.{name}: {a!r} != {b!r}"
        else:
            assert len(a) == len(b), f"{path}.{name}"
            for i, (x, y) in enumerate(zip(a, b)):
                if hasattr(x, "get_fields_and_field_types"):
                    assert_same(x, y, f"{path}.{name}[{i}]")
                else:
                    assert x == y, f"{path}.{name}[{i}]: {x!r} != {y!r}"


def test_definitions_are_complete_rosbag2_text():
    text = message_definition("sensor_msgs/msg/JointState")
    share = Path(sys.prefix) / "share"
    assert text.startswith((share / "sensor_msgs/msg/JointState.msg").read_text())
    for dependency in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time"):
        assert text.count(f"{DEFINITION_SEPARATOR}MSG: {dependency}\n") == 1
    request = message_definition(f"{SRV}_Request")
    assert "float64 p0" in request and "---" not in request and "success" not in request
    response = message_definition(f"{SRV}_Response")
    assert response.startswith("bool success")
    assert [line for line in response.splitlines() if line.startswith("MSG: ")] == [
        "MSG: std_msgs/msg/Float64MultiArray", "MSG: std_msgs/msg/MultiArrayLayout",
        "MSG: std_msgs/msg/MultiArrayDimension"]
    # rosbags computes the RIHS01 hash from our text alone: it must equal rosidl's.
    for name in ("sensor_msgs/msg/JointState", "std_msgs/msg/Float64MultiArray",
                 "rcl_interfaces/msg/ParameterEvent"):
        store = get_typestore(Stores.EMPTY)
        store.register(get_types_from_msg(message_definition(name), name))
        assert store.hash_rihs01(name) == type_hash(name)
    assert type_hash(f"{SRV}_Request").startswith("RIHS01_")


@pytest.mark.parametrize("compression", ["none", "zstd", "lz4"])
def test_round_trip_with_independent_decoders(tmp_path, payloads, compression):
    times = write_bag(tmp_path / "bag", payloads, compression=compression)
    originals = {topic: message for topic, _, message in sample_messages()}
    reader = BagReader(tmp_path / "bag")
    assert reader.complete
    messages = list(reader.messages())
    assert [m.log_time for m in messages] == times
    assert all(m.data == payloads[m.topic] and m.publish_time == m.log_time - 1000
               for m in messages)
    for message in messages:  # our decoder (rosbags typestore from the bag's definitions)
        assert_same(originals[message.topic], reader.decode(message))

    with open(reader.mcap_path, "rb") as stream:  # mcap + mcap-ros2-support
        mcap = make_reader(stream, decoder_factories=[DecoderFactory()])
        assert mcap.get_header().profile == "ros2"
        decoded = list(mcap.iter_decoded_messages(log_time_order=True))
        summary = mcap.get_summary()
    assert [m.log_time for _, _, m, _ in decoded] == times
    for schema, channel, _, value in decoded:
        assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
        assert_same(originals[channel.topic], value)
    assert sum(summary.statistics.channel_message_counts.values()) == len(times)

    with Reader(tmp_path / "bag") as bag:  # rosbags' reader, typestore from the bag's definitions
        store = get_typestore(Stores.EMPTY)
        for connection in bag.connections:
            store.register(get_types_from_msg(connection.msgdef.data, connection.msgtype))
        count = 0
        for connection, timestamp, data in bag.messages():
            assert timestamp == times[count]
            assert_same(originals[connection.topic],
                        store.deserialize_cdr(data, normalize_msgtype(connection.msgtype)))
            count += 1
    assert count == len(times)


def test_metadata_is_rosbag2_version_9(tmp_path, payloads):
    times = write_bag(tmp_path / "bag", payloads)
    information = yaml.safe_load((tmp_path / "bag" / "metadata.yaml").read_text())[
        "rosbag2_bagfile_information"]
    assert list(information) == [
        "version", "storage_identifier", "duration", "starting_time", "message_count",
        "topics_with_message_count", "compression_format", "compression_mode",
        "relative_file_paths", "files", "custom_data", "ros_distro"]
    assert (information["version"], information["storage_identifier"],
            information["ros_distro"]) == (9, "mcap", "jazzy")
    assert information["message_count"] == len(times)
    assert information["starting_time"] == {"nanoseconds_since_epoch": times[0]}
    assert information["duration"] == {"nanoseconds": times[-1] - times[0]}
    assert information["relative_file_paths"] == ["bag_0.mcap"]
    assert information["files"][0]["path"] == "bag_0.mcap"
    topics = {entry["topic_metadata"]["name"]: entry for entry in
              information["topics_with_message_count"]}
    joint = topics["/joint_states"]
    assert joint["message_count"] == 3
    assert joint["topic_metadata"]["type_description_hash"] == type_hash(
        "sensor_msgs/msg/JointState")
    assert joint["topic_metadata"]["offered_qos_profiles"][0]["reliability"] == "reliable"
    assert joint["topic_metadata"]["offered_qos_profiles"][0]["deadline"] == {
        "sec": 9223372036, "nsec": 854775807}
    with open(tmp_path / "bag" / "bag_0.mcap", "rb") as stream:
        mcap = make_reader(stream)
        channels = {c.topic: c for c in mcap.get_summary().channels.values()}
        records = list(mcap.iter_metadata())
    assert yaml.safe_load(channels["/joint_states"].metadata["offered_qos_profiles"])[0][
        "durability"] == "volatile"
    assert channels["/joint_states"].metadata["topic_type_hash"].startswith("RIHS01_")
    assert records[0].name == "rosbag2"
    assert yaml.safe_load(records[0].metadata["serialized_metadata"]) == information
    with AnyReader([tmp_path / "bag"]) as bag:  # opens, type hashes checked against our text
        assert sum(1 for _ in bag.messages()) == len(times)


def test_rclpy_serialize_message_pads_with_stray_bytes(payloads):
    """Why the recorder stores DDS payloads: serialize_message returns Fast DDS's *estimated*
    size (padding bytes uninitialised), which can exceed the message; rosbags refuses that."""
    for topic, _, message in sample_messages():
        serialized = serialize_message(message)
        assert len(serialized) >= len(payloads[topic])
        assert_same(message, deserialize_message(serialized, type(message)))
    padded = serialize_message(PlanMovement.Response(message="ok", prediction_names=["theta"]))
    store = get_typestore(Stores.EMPTY)
    store.register(get_types_from_msg(message_definition(f"{SRV}_Response"), f"{SRV}_Response"))
    with pytest.raises(SerdeError, match="size mismatch"):
        store.deserialize_cdr(padded, normalize_msgtype(f"{SRV}_Response"))


def test_payloads_of_serialize_message_decode(tmp_path):
    """Bags written from serialize_message (rosbag2_py scripts do that) carry Fast-CDR's padding
    before empty float64[] (4 stray bytes each), which rosbags alone refuses; BagReader reads
    them."""
    messages = [("/joint_states", "sensor_msgs/msg/JointState",
                 JointState(name=["elbow"], position=[1.25])),  # velocity, effort empty
                ("/array", "std_msgs/msg/Float64MultiArray", Float64MultiArray())]
    writer = BagWriter(tmp_path / "bag")
    for index, (topic, type_name, message) in enumerate(messages):
        writer.write(writer.add_topic(topic, type_name), serialize_message(message), index + 1)
    writer.close()
    reader = BagReader(tmp_path / "bag")
    decoded = [reader.decode(message) for message in reader.messages()]
    assert list(decoded[0].name) == ["elbow"] and list(decoded[0].position) == [1.25]
    assert not len(decoded[0].effort) and not len(decoded[1].data)


KILLED_WRITER = """
import struct, sys, time
from elbow_motor_program.recording.bag import BagWriter
writer = BagWriter(sys.argv[1], max_chunk_duration=0.05)
channel = writer.add_topic("/counter", "std_msgs/msg/Float64")
for i in range(10**9):
    writer.write(channel, b"\\x00\\x01\\x00\\x00" + struct.pack("<d", i), time.time_ns())
    if i % 100 == 0:
        print(i, flush=True)
    time.sleep(0.0002)
"""


def float64(value):
    return b"\x00\x01\x00\x00" + struct.pack("<d", value)


def counter_values(messages):
    return [struct.unpack("<d", m.data[4:])[0] for m in messages]


def test_sigkilled_writer_leaves_a_readable_bag(tmp_path):
    bag = tmp_path / "killed"
    process = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(bag)],
                               stdout=subprocess.PIPE, text=True,
                               env=dict(os.environ, PYTHONPATH=os.pathsep.join(
                                   [str(REPO), os.environ.get("PYTHONPATH", "")])))
    for line in process.stdout:
        if int(line) >= 2000:
            break
    time.sleep(0.2)  # > max_chunk_duration: message 2000 is in a complete chunk
    process.send_signal(signal.SIGKILL)
    process.wait(timeout=10)
    assert process.returncode == -signal.SIGKILL

    reader = BagReader(bag)
    assert not reader.complete
    values = counter_values(reader.messages())
    assert len(values) > 2000 and values == list(range(len(values)))
    listed = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert 2000 < listed["message_count"] <= len(values)  # rewritten after every chunk
    with pytest.raises(ReaderError):  # other tools need the summary...
        with Reader(bag) as other:
            list(other.messages())
    report = reindex(bag)  # ...which reindex appends
    assert not report.was_complete and report.messages == len(values)
    with Reader(bag) as other:
        assert other.message_count == len(values) == sum(1 for _ in other.messages())
    with open(reader.mcap_path, "rb") as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == len(values)
    assert counter_values(BagReader(bag).messages()) == values
    assert reindex(bag).was_complete


def test_torn_tails_anywhere_are_recovered(tmp_path, payloads):
    write_bag(tmp_path / "full", payloads, repeat=40, chunk_size=4096)
    complete = BagReader(tmp_path / "full")
    mcap = complete.mcap_path.read_bytes()
    chunks = chunk_indexes(complete.mcap_path)
    assert len(chunks) >= 4
    middle = chunks[len(chunks) // 2]
    end = middle.chunk_start_offset + middle.chunk_length
    cuts = {"in the header": 20, "in a chunk": middle.chunk_start_offset + middle.chunk_length // 2,
            "in its message indexes": end + 5,
            "after its message indexes": end + middle.message_index_length,
            "in the summary": len(mcap) - 40}
    total = sum(complete.counts().values())
    for where, cut in cuts.items():
        bag = tmp_path / where.replace(" ", "_")
        bag.mkdir()
        (bag / "torn_0.mcap").write_bytes(mcap[:cut])
        expected = len(list(BagReader(bag).messages()))
        if where == "in the header":
            assert expected == 0
            with pytest.raises(LogError, match="ends before its MCAP header"):
                reindex(bag)
            continue
        assert 0 < expected < total if where != "in the summary" else expected == total, where
        report = reindex(bag)
        assert report.messages == expected, where
        with Reader(bag) as other:
            assert sum(1 for _ in other.messages()) == expected, where
        with open(bag / "torn_0.mcap", "rb") as stream:
            assert sum(1 for _ in make_reader(stream).iter_messages()) == expected, where


def chunk_indexes(mcap_path):
    """The chunk indexes of a complete file, as the mcap library reads its summary."""
    with open(mcap_path, "rb") as stream:
        return make_reader(stream).get_summary().chunk_indexes


@pytest.mark.parametrize("torn", [False, True], ids=["complete", "torn"])
def test_a_corrupt_chunk_in_the_middle_loses_only_itself(tmp_path, payloads, capsys, torn):
    bag = tmp_path / "bag"
    times = write_bag(bag, payloads, repeat=40, chunk_size=4096)
    mcap_path = bag / "bag_0.mcap"
    chunks = chunk_indexes(mcap_path)
    assert len(chunks) >= 6
    bad, last = chunks[len(chunks) // 2], chunks[-1]
    in_bad = [t for t in times if bad.message_start_time <= t <= bad.message_end_time]
    lost = list(in_bad)
    data = bytearray(mcap_path.read_bytes())
    data[bad.chunk_start_offset + bad.chunk_length // 2] ^= 0xFF  # in the chunk's data
    if torn:  # and a writer killed while writing the last chunk
        lost += [t for t in times if t >= last.message_start_time]
        data = data[:last.chunk_start_offset + last.chunk_length // 2]
    mcap_path.write_bytes(data)
    with pytest.raises(LogError, match=r"bag_0\.mcap: the chunk at byte \d+ is corrupt \(CRC mismatch\)"):
        list(BagReader(bag).messages())

    assert main(["reindex", str(bag)]) == 0
    output = capsys.readouterr().out
    kept = [t for t in times if t not in lost]
    assert [m.log_time for m in BagReader(bag).messages()] == kept
    assert (bag / "bag_0.mcap.orig").read_bytes() == data  # the original is kept as it was
    with Reader(bag) as other:
        assert [timestamp for _, timestamp, _ in other.messages()] == kept
    with open(mcap_path, "rb") as stream:
        assert sum(1 for _ in make_reader(stream).iter_messages()) == len(kept)
    first = bad.chunk_start_offset
    span = f"bytes {first}-{first + bad.chunk_length + bad.message_index_length}"
    assert f"{len(kept)} messages from {len(chunks) - 1 - torn} intact chunks" in output
    assert f"dropped corrupt chunk at {span} ({len(in_bad)} messages" in output
    assert "CRC mismatch" in output and "original kept as" in output
    assert ("dropped incomplete tail: bytes" in output) == torn
    assert main(["reindex", str(bag)]) == 0  # now complete: only metadata.yaml rewritten
    assert "was complete" in capsys.readouterr().out


def test_an_unreadable_bag_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "junk.mcap").write_bytes(b"0123456789")
    (tmp_path / "cut.mcap").write_bytes(MCAP0_MAGIC + b"\x01\x05")
    for name, reason in [("junk.mcap", "is not an MCAP file"), ("missing", "does not exist"),
                         ("cut.mcap", "ends before its MCAP header")]:
        assert main(["reindex", str(tmp_path / name)]) == 2
        error = capsys.readouterr().err
        assert error.count("\n") == 1 and reason in error and "Traceback" not in error, error


class Clock:
    """A monotonic clock the test advances (in whole ns): chunk ages exact, whatever the load."""

    def __init__(self):
        self.ns = 1_000_000_000_000

    def monotonic(self):
        return self.ns * 1e-9

    def advance(self, seconds):
        self.ns += round(seconds * 1e9)
        return self.ns


def test_chunks_are_written_within_their_duration(tmp_path, monkeypatch):
    clock, duration = Clock(), 0.0505  # messages 1 ms apart: never on the boundary
    monkeypatch.setattr(bag_module, "time", SimpleNamespace(monotonic=clock.monotonic,
                                                            strftime=time.strftime))
    writer = BagWriter(tmp_path / "bag", max_chunk_duration=duration)
    channel = writer.add_topic("/x", "std_msgs/msg/Float64")
    writer.write(channel, float64(0), clock.ns)
    clock.advance(0.05)
    writer.poll()
    assert not list(BagReader(tmp_path / "bag").messages())  # still in memory
    clock.advance(0.001)
    writer.poll()  # a timer calls this: the chunk goes out although no message came
    assert len(list(BagReader(tmp_path / "bag").messages())) == 1
    log_times = []
    for i in range(300):  # 1 ms apart, with a 30 ms silence (a busy publisher) every 100
        log_times.append(clock.advance(0.031 if i % 100 == 99 else 0.001))
        writer.write(channel, float64(i), log_times[-1])
    writer.close()
    with open(writer.mcap_path, "rb") as stream:
        indexes = make_reader(stream).get_summary().chunk_indexes[1:]
    assert len(indexes) >= 5
    # Each chunk is written at its first message that comes max_chunk_duration or more after
    # its first one: no message waits longer, unless no message comes (then poll writes it).
    for index in indexes[:-1]:
        inside = [t for t in log_times if index.message_start_time <= t <= index.message_end_time]
        assert inside[-2] - inside[0] < duration * 1e9 <= inside[-1] - inside[0], inside


class FullDisk:
    """A file whose writes fail as on a full file system once ``full`` is set."""

    def __init__(self, file):
        self.file, self.full = file, False

    def write(self, data):
        if self.full:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self.file.write(data)

    def __getattr__(self, name):
        return getattr(self.file, name)


def test_a_full_disk_during_the_run_is_an_error_not_a_silent_loss(tmp_path, monkeypatch):
    files = []
    with monkeypatch.context() as patch:  # the writer's file, as the mcap Writer writes to it
        patch.setattr(bag_module, "open", lambda *args: files.append(FullDisk(open(*args))) or files[0],
                      raising=False)
        writer = BagWriter(tmp_path / "bag")
    channel = writer.add_topic("/counter", "std_msgs/msg/Float64")
    for i in range(10):
        writer.write(channel, float64(i), 1_000 + i)
    writer.flush()
    files[0].full = True  # the disk fills up
    for i in range(10, 20):
        writer.write(channel, float64(i), 1_000 + i)
    with pytest.raises(LogError, match=r"cannot write .*bag_0\.mcap: No space left on device; "
                                       r"the bag is readable up to its last complete chunk"):
        writer.flush()
    with pytest.raises(LogError, match="No space left on device"):
        writer.close()  # says so again instead of pretending to close
    assert counter_values(BagReader(tmp_path / "bag").messages()) == list(range(10))
    assert reindex(tmp_path / "bag").messages == 10


def test_errors_name_the_path_and_the_reason(tmp_path):
    (tmp_path / "file").write_text("not a folder")
    with pytest.raises(LogError, match=r"cannot create bag folder .*file/bag: Not a directory"):
        BagWriter(tmp_path / "file" / "bag")
    BagWriter(tmp_path / "bag").close()
    with pytest.raises(LogError, match=r"bag folder .*bag already exists"):
        BagWriter(tmp_path / "bag")
    with pytest.raises(LogError, match=r"only .* MB free on the file system of .*full; "
                                       r"recording needs at least"):
        BagWriter(tmp_path / "full", min_free_space=2**62)
    assert not (tmp_path / "full").exists()
    with pytest.raises(LogError, match="compression 'gzip' is not one of"):
        BagWriter(tmp_path / "other", compression="gzip")
    with pytest.raises(LogError, match=r"bag .*missing does not exist"):
        BagReader(tmp_path / "missing")
    (tmp_path / "junk.mcap").write_bytes(b"0123456789")
    with pytest.raises(LogError, match=r"junk\.mcap is not an MCAP file \(bad magic\)"):
        BagReader(tmp_path / "junk.mcap")
    with pytest.raises(LogError, match="interface package 'no_such_msgs' is not installed"):
        message_definition("no_such_msgs/msg/Thing")
    with pytest.raises(LogError, match="only the _Request, _Response and _Event"):
        message_definition(f"{SRV}_Goal")
    shutil.rmtree(tmp_path / "bag")


def test_service_event_definition_is_rosbag2s_and_why_the_chain_does_not_record_it():
    """Service introspection events get the definition rosbag2 writes (Jazzy), but the
    independent reader mcap-ros2-support 0.6.0 rejects it: the reason the planner publishes
    ~/plan/request and ~/plan/response instead (docs/logging.md, "Service introspection")."""
    text = message_definition(f"{SRV}_Event")
    top = text.split(DEFINITION_SEPARATOR)[0]
    assert top == (f"service_msgs/msg/ServiceEventInfo info\n{SRV}_Request[<=1] request\n"
                   f"{SRV}_Response[<=1] response\n\n")
    headers = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert {f"MSG: {SRV}_Request", f"MSG: {SRV}_Response",
            "MSG: service_msgs/msg/ServiceEventInfo", "MSG: builtin_interfaces/msg/Time"} <= set(headers)
    from mcap.records import Schema
    from mcap_ros2._vendor.rosidl_adapter.parser import InvalidResourceName
    with pytest.raises(InvalidResourceName):
        DecoderFactory().decoder_for("cdr", Schema(id=1, name=f"{SRV}_Event", encoding="ros2msg",
                                                   data=text.encode()))
