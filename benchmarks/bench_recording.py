"""Recording speed: the bag writer alone, then the recorder node against the plant at 1 kHz.

1. Writer core: BagWriter.write of the plant's two 1 kHz messages (JointState, the 9-value
   /spinal_plant/state), chunk writes and metadata.yaml rewrites included, per compression.
2. Recorder node (the installed executable, its own process) recording the real spinal_plant
   node publishing at its default 200 Hz and at 1000 Hz (/joint_states and /spinal_plant/state:
   2000 messages/s), then a synthetic JointState publisher at rising rates. Lost messages:
   gaps in the plant's sequence numbers stored in the bag, or published minus recorded for
   the synthetic publisher. CPU time of the recorder process per message comes from /proc.
   Prints markdown tables.

Run with the ROS environment: ``source tools/ros_env.sh; python benchmarks/bench_recording.py``.
"""

import argparse
import os
from pathlib import Path
import signal
import subprocess
import sys
import tempfile
import time

from elbow_motor_program.recording.bag import BagReader, BagWriter

REPO = Path(__file__).resolve().parents[1]
LIB = REPO / "install" / "elbow_motor_program" / "lib" / "elbow_motor_program"
TICKS = os.sysconf("SC_CLK_TCK")

PUBLISHER = """
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import JointState
rate, seconds = float(sys.argv[1]), float(sys.argv[2])
rclpy.init()
node = Node("bench_publisher")
publisher = node.create_publisher(JointState, "/joint_states", 10)
while node.count_subscribers("/joint_states") == 0:
    time.sleep(0.01)
time.sleep(0.5)
message = JointState(name=["elbow"], position=[0.0], velocity=[0.0], effort=[0.0])
start, count = time.monotonic(), int(rate * seconds)
for i in range(count):
    message.position[0] = i * 1e-6
    publisher.publish(message)
    while time.monotonic() < start + (i + 1) / rate:
        pass
print(count, time.monotonic() - start, flush=True)
time.sleep(1.0)
rclpy.shutdown()
"""


def payloads():
    """CDR of a JointState and a 9-value state message (the same sizes DDS carries)."""
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray
    joint = JointState(name=["elbow"], position=[1.4], velocity=[0.1], effort=[2.0])
    return serialize_message(joint), serialize_message(Float64MultiArray(data=[0.5] * 9))


def bench_writer(compression, messages=200_000):
    joint, state = payloads()
    with tempfile.TemporaryDirectory() as folder:
        writer = BagWriter(Path(folder) / "bag", compression=compression)
        channels = (writer.add_topic("/joint_states", "sensor_msgs/msg/JointState"),
                    writer.add_topic("/spinal_plant/state", "std_msgs/msg/Float64MultiArray"))
        data = (joint, state)
        t = time.time_ns()
        start = time.perf_counter()
        for i in range(messages):
            writer.write(channels[i & 1], data[i & 1], t + 500_000 * i)  # 2 kHz of log time
        writer.close()
        elapsed = time.perf_counter() - start
        size = writer.mcap_path.stat().st_size
    run_seconds = messages / 2000
    return {"us": 1e6 * elapsed / messages, "rate": messages / elapsed,
            "mb_per_s": size / run_seconds / 1e6}


def cpu_seconds(pid):
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


def record(output, publisher_command, topics, settle):
    """Start the recorder (bag in a fresh ``output`` folder), then the publisher process."""
    recorder = subprocess.Popen(
        [str(LIB / "motor_program_recorder"), "--ros-args", "-p", f"output_dir:={output}",
         "-p", "parameter_nodes:=['/none']", "-p", f"topics:={topics}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 30
    while not list(Path(output).glob("run_*")):
        if time.monotonic() > deadline:
            raise RuntimeError("the recorder did not start")
        time.sleep(0.05)
    publisher = subprocess.Popen(publisher_command, stdout=subprocess.PIPE,
                                 stderr=subprocess.DEVNULL, text=True)
    time.sleep(settle)
    return recorder, publisher, cpu_seconds(recorder.pid), time.monotonic()


def finish(recorder, publisher, cpu_start, wall_start, stop_publisher):
    """Stop the publisher (or wait for it), then the recorder; (CPU s, wall s, output)."""
    if stop_publisher:
        publisher.send_signal(signal.SIGINT)
    output, _ = publisher.communicate(timeout=120)
    cpu, wall = cpu_seconds(recorder.pid) - cpu_start, time.monotonic() - wall_start
    recorder.send_signal(signal.SIGINT)
    recorder.wait(timeout=60)
    return cpu, wall, output


def analyse(output, topics):
    """(messages, lost messages, bag MB per s, recorded span s) of the bag in ``output``."""
    (bag,) = Path(output).glob("run_*")
    reader = BagReader(bag)
    received = lost = 0
    for topic in topics:
        sequences = [m.sequence for m in reader.messages([topic])]
        received += len(sequences)
        if sequences:
            lost += sequences[-1] - sequences[0] + 1 - len(sequences)
    span = (reader.end_time - reader.start_time) * 1e-9
    return received, lost, reader.mcap_path.stat().st_size / span / 1e6, span


def bench_plant(output, seconds, rate):
    topics = ["/joint_states", "/spinal_plant/state"]
    recorder, plant, cpu_start, wall_start = record(
        output, [str(LIB / "spinal_plant"), "--ros-args", "-p", f"publish_rate:={rate:.1f}"],
        "['/joint_states','/spinal_plant/state']", settle=1.5)
    time.sleep(seconds)
    cpu, wall, _ = finish(recorder, plant, cpu_start, wall_start, stop_publisher=True)
    received, lost, mb_per_s, span = analyse(output, topics)
    return {"scenario": f"spinal_plant node at {rate:g} Hz (2 topics)", "rate": received / span,
            "received": received, "lost": lost, "cpu_us": 1e6 * cpu / (received / span * wall),
            "mb_per_s": mb_per_s}


def bench_synthetic(output, rate, seconds):
    recorder, publisher, cpu_start, wall_start = record(
        output, [sys.executable, "-c", PUBLISHER, str(rate), str(seconds)], "['/joint_states']",
        settle=0.0)
    cpu, wall, text = finish(recorder, publisher, cpu_start, wall_start, stop_publisher=False)
    published, duration = text.split()[-2:]
    received, lost, mb_per_s, _ = analyse(output, ["/joint_states"])
    return {"scenario": f"JointState publisher at {rate:g} msg/s",
            "rate": int(published) / float(duration), "received": received,
            "lost": int(published) - received, "cpu_us": 1e6 * cpu / int(published),
            "mb_per_s": mb_per_s}


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each run [s]")
    parser.add_argument("--rates", type=float, nargs="+", default=[2000, 5000, 10000, 20000],
                        help="synthetic publisher rates [msg/s]")
    args = parser.parse_args()
    print("| writer core, compression | us / message | messages / s | bag MB per s of run "
          "(2 x 1 kHz) |")
    print("|---|---|---|---|")
    for compression in ("none", "zstd", "lz4"):
        r = bench_writer(compression)
        print(f"| {compression} | {r['us']:.2f} | {r['rate']:,.0f} | {r['mb_per_s']:.3f} |")
    print()
    print("| recorder node, scenario | messages / s | recorded | lost | recorder CPU us / message "
          "| bag MB per s of run |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory() as folder:
        rows = [bench_plant(Path(folder) / f"plant_{rate}", args.seconds, rate)
                for rate in (200, 1000)]
        rows += [bench_synthetic(Path(folder) / f"rate_{rate:g}", rate, args.seconds / 2)
                 for rate in args.rates]
    for r in rows:
        print(f"| {r['scenario']} | {r['rate']:,.0f} | {r['received']:,} | {r['lost']} | "
              f"{r['cpu_us']:.0f} | {r['mb_per_s']:.3f} |")


if __name__ == "__main__":
    main()
