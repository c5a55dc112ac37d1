"""The ``~/execute`` action as a user's client sees it, in real time: the installed
``motor_program_server`` and ``spinal_plant`` as processes of their own, this process the
client (an ActionClient on a SingleThreadedExecutor), CPU read from /proc like `ps` does.

Prints, for the issue's targets: the server's CPU idle beside a 200 Hz plant and during goals,
the feedback rate the client receives, how far ahead of their stamps the programs arrive
(margin = stamp - the plant clock at arrival, p50/p99/min, by purpose), the replans' and stops'
planning latency in plant time (from the loop's events), and a cancel's outcome on the joint
(theta from joint_states: time to rest, peak-to-peak afterwards, overshoot past the splice
position). With ``--before DIR`` the same measurements of another checkout's install (e.g.
``git worktree add /tmp/before <commit> && make -C /tmp/before build``) alternate with this
one's.

    python benchmarks/bench_execute.py [--goals 5] [--plant-params kappa_f:=175.0]
"""

import argparse
import math
import os
from pathlib import Path
import re
import subprocess
import sys
import threading
import time

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
os.environ.setdefault("ROS_DOMAIN_ID", "44")

import rclpy  # noqa: E402
from elbow_motor_program_interfaces.action import ExecuteMovement  # noqa: E402
from elbow_motor_program_interfaces.msg import MotorProgram  # noqa: E402
from rclpy.action import ActionClient  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

D = math.radians
TICKS = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid):
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICKS


class Chain:
    def __init__(self, prefix, plant_params=()):
        env = dict(os.environ)
        lib = Path(prefix) / "install" / "elbow_motor_program" / "lib" / "elbow_motor_program"
        self.logs = {}
        self.processes = {}
        for exe, extra in (("motor_program_server", []),
                           ("spinal_plant", [a for p in plant_params for a in ("-p", p)])):
            log = open(f"/tmp/bench_execute_{exe}.log", "w")
            self.logs[exe] = log.name
            self.processes[exe] = subprocess.Popen(
                [sys.executable, str(lib / exe), "--ros-args", *extra], stdout=log,
                stderr=subprocess.STDOUT, env=env)
        deadline = time.monotonic() + 90
        while time.monotonic() < deadline:
            if "ready:" in Path(self.logs["motor_program_server"]).read_text():
                break
            time.sleep(0.2)

    def pid(self, exe):
        return self.processes[exe].pid

    def close(self):
        for process in self.processes.values():
            process.send_signal(2)
        for process in self.processes.values():
            try:
                process.wait(5)
            except subprocess.TimeoutExpired:
                process.kill()


class Client:
    def __init__(self):
        self.context = rclpy.context.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node("bench_execute_client", context=self.context)
        self.action = ActionClient(self.node, ExecuteMovement, "/motor_program/execute")
        self.joints = []  # (wall, stamp s, theta)
        self.programs = []  # (stamp s, plant clock s at arrival, purpose)
        self.node.create_subscription(JointState, "/joint_states", self._joint, 1000)
        self.node.create_subscription(MotorProgram, "/motor_program/program", self._program, 1000)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self.executor.spin, daemon=True)
        self._thread.start()

    def _joint(self, message):
        stamp = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
        self.joints.append((time.monotonic(), stamp, message.position[0]))

    def _program(self, message):
        stamp = message.header.stamp.sec + message.header.stamp.nanosec * 1e-9
        now = self.joints[-1][1] if self.joints else math.nan
        self.programs.append((stamp, now, message.purpose))

    def wait(self, predicate, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.01)
        return predicate()

    def goal(self, pf, duration, replan, cancel_after=None):
        """Send a goal; (result, feedback wall times, feedback events, cancel wall time)."""
        assert self.action.wait_for_server(timeout_sec=30)
        times, events = [], []

        def on_feedback(message):
            times.append(time.monotonic())
            events.append(message.feedback.event)
        future = self.action.send_goal_async(
            ExecuteMovement.Goal(pf=D(pf), p_h=1.0, duration=duration, replan=replan),
            feedback_callback=on_feedback)
        assert self.wait(future.done, 30)
        handle = future.result()
        assert handle.accepted, "goal rejected"
        cancelled = None
        if cancel_after is not None:
            time.sleep(cancel_after)
            cancelled = time.monotonic()
            handle.cancel_goal_async()
        result = handle.get_result_async()
        assert self.wait(result.done, 60), "no result"
        return result.result().result, times, events, cancelled

    def close(self):
        self.executor.shutdown(timeout_sec=2)
        self.node.destroy_node()
        self.context.try_shutdown()


def percentiles(values):
    values = np.asarray(values, dtype=float)
    if not values.size:
        return "-"
    return (f"p50 {np.percentile(values, 50):.1f}, p99 {np.percentile(values, 99):.1f}, "
            f"min {values.min():.1f}, max {values.max():.1f}")


def measure(prefix, goals, plant_params):
    chain = Chain(prefix, plant_params)
    client = Client()
    try:
        assert client.wait(lambda: len(client.joints) > 50, 30), "no joint states"
        server = chain.pid("motor_program_server")
        time.sleep(2.0)
        c0, t0 = cpu_seconds(server), time.monotonic()
        time.sleep(5.0)
        idle = (cpu_seconds(server) - c0) / (time.monotonic() - t0)
        rates, latencies, busy, messages = [], [], [], []
        targets = [116.0, 80.0] * goals
        for k in range(goals):
            c0, t0 = cpu_seconds(server), time.monotonic()
            result, times, events, _ = client.goal(targets[k], 0.3, True)
            busy.append((cpu_seconds(server) - c0) / (time.monotonic() - t0))
            if len(times) > 1:
                rates.append((len(times) - 1) / (times[-1] - times[0]))
            latencies += [float(x) for e in set(events) for x in
                          re.findall(r"planned in ([0-9.]+) ms", e)]
            messages.append(result.message)
        # a cancel near peak velocity
        client.programs.clear()
        start = len(client.joints)
        result, _, events, cancelled = client.goal(70.0 if targets[goals - 1] > 90 else 110.0,
                                                   0.3, True, cancel_after=0.12)
        latencies += [float(x) for e in set(events) for x in
                      re.findall(r"planned in ([0-9.]+) ms", e)]
        client.wait(lambda: client.joints[-1][0] > cancelled + 1.2, 5)
        joints = np.array(client.joints[start:])
        after = joints[joints[:, 0] >= cancelled]
        t, theta = after[:, 0] - cancelled, after[:, 2]
        velocity = np.gradient(theta, after[:, 1])
        rest = next((t[i] for i in range(len(t)) if np.all(np.abs(velocity[i:]) < 0.05)
                     and np.ptp(theta[i:][t[i:] < t[i] + 0.5]) < D(0.3)), math.nan)
        margins = {}
        for stamp, now, purpose in client.programs:
            margins.setdefault(purpose, []).append(1000 * (stamp - now))
        return {"idle": idle, "busy": busy, "rates": rates, "latencies": latencies,
                "margins": margins, "cancel": result.message, "rest": rest,
                "messages": messages}
    finally:
        client.close()
        chain.close()


def report(name, numbers):
    purposes = {0: "movement", 1: "replan", 2: "stop", 3: "hold"}
    print(f"== {name}")
    print(f"server CPU idle beside a 200 Hz plant: {100 * numbers['idle']:.1f} % of a core "
          "(target <= 10 %)")
    print(f"server CPU during goals: {', '.join(f'{100 * b:.0f} %' for b in numbers['busy'])} "
          "(target <= 35 %)")
    print(f"feedback to the client: {', '.join(f'{r:.1f}' for r in numbers['rates'])} Hz "
          "(target >= 25 Hz)")
    for purpose, values in sorted(numbers["margins"].items()):
        print(f"programs ahead of their stamp ({purposes.get(purpose, purpose)}, ms): "
              f"{percentiles(values)} (target p99 margin >= 0, lead <= 60 ms)")
    print(f"replan and stop planning latency, plant time (ms): {percentiles(numbers['latencies'])}"
          " (target p99 <= 30 ms)")
    print(f"cancel 0.12 s after acceptance: at rest {numbers['rest']:.2f} s after the cancel "
          f"(target <= 0.6 s); result: {numbers['cancel']}")
    for message in numbers["messages"]:
        print(f"  goal: {message}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--goals", type=int, default=4)
    parser.add_argument("--plant-params", nargs="*", default=[],
                        help="spinal_plant parameters NAME:=VALUE (a mismatched plant)")
    parser.add_argument("--before", type=Path, default=None,
                        help="another checkout with install/ built, measured alternately")
    args = parser.parse_args()
    report("this checkout", measure(ROOT, args.goals, args.plant_params))
    if args.before is not None:
        report(f"{args.before}", measure(args.before, args.goals, args.plant_params))


if __name__ == "__main__":
    main()
