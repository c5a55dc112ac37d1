"""Service round trips and throughput against the naive reference solve measured in the same run.

The server is the installed motor_program node as its own process (as `ros2 run` starts it),
the clients are in this process (DDS on loopback, ROS_DOMAIN_ID from the environment). Rows,
each with its ratio to the naive reference (benchmarks/bench_planner.py's, Fig. 2, cold):

* round trip of the Fig. 2 movement, cold solve (target <= 0.5 x), and in-process plan();
* round trip answered from the library, exact (shifted entry; target <= 0.25 x);
* a velocity-scaled request (duration 0) answered from the library (target <= 1.5 x), and
  without a library;
* library build: programs/s on 1 and 2 local Dask workers (warm cluster) and the scaling;
* throughput: 1, 2 and 8 concurrent clients x ``--requests`` each, serialised (no pool) and on
  a pool of 2 solver processes: plans/s and p99 latency.
"""

import argparse
import math
import os
from pathlib import Path
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planner import FIG2, naive_reference  # noqa: E402

from elbow_motor_program.core.names import PLAN_SERVICE  # noqa: E402
from elbow_motor_program.core.model.parameters import ModelParameters  # noqa: E402
from elbow_motor_program.core.planning.service import plan, planner_for  # noqa: E402
from elbow_motor_program.cluster.library_build import build_library  # noqa: E402
from elbow_motor_program_interfaces.srv import PlanMovement  # noqa: E402

D = math.radians
#: The library of this benchmark: amplitudes (deg), pulse heights, durations (s).
AMPLITUDES = (20.0, 36.0, 50.0)
PULSE_HEIGHTS = (1.0, 0.5)
DURATIONS = tuple(np.round(np.arange(0.20, 0.42, 0.02), 3))


def start_server(library="", pool=0, code=None):
    command = [sys.executable, "-m", "elbow_motor_program.ros.motor_program_node", "--ros-args",
               "-p", f"solver_pool:={pool}", "--log-level", "warn"]
    if library:
        command += ["-p", f"library:={library}"]
    # ``code``: a folder with another version of the package (python -m puts it first on sys.path)
    return subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            cwd=code)


def stop(process):
    process.terminate()
    try:
        process.wait(10)
    except subprocess.TimeoutExpired:
        process.kill()


class Clients:
    def __init__(self, context, count):
        self.node = Node(f"bench_service_clients_{os.getpid()}", context=context)
        self.clients = [self.node.create_client(PlanMovement, PLAN_SERVICE) for _ in range(count)]
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)

    def wait(self, timeout=60.0):
        deadline = time.monotonic() + timeout
        for client in self.clients:
            if not client.wait_for_service(timeout_sec=max(0.1, deadline - time.monotonic())):
                raise RuntimeError(f"{PLAN_SERVICE} not available within {timeout} s")

    def call(self, request, timeout=30.0):
        start = time.perf_counter()
        future = self.clients[0].call_async(request)
        self.executor.spin_until_future_complete(future, timeout_sec=timeout)
        if not future.done():
            raise RuntimeError(f"no answer within {timeout} s")
        return future.result(), time.perf_counter() - start

    def concurrent(self, requests_of, count, per_client, timeout=120.0):
        """``count`` clients, each calling ``per_client`` times in a row; (latencies, wall, ok)."""
        pending, latencies, ok = {}, [], 0
        issued = [0] * count
        start = time.perf_counter()
        for index in range(count):
            pending[index] = (self.clients[index].call_async(requests_of(index, 0)), time.perf_counter())
            issued[index] = 1
        deadline = time.monotonic() + timeout
        while pending and time.monotonic() < deadline:
            self.executor.spin_once(timeout_sec=0.01)
            for index, (future, sent) in list(pending.items()):
                if future.done():
                    latencies.append(time.perf_counter() - sent)
                    ok += bool(future.result().success)
                    if issued[index] < per_client:
                        pending[index] = (self.clients[index].call_async(
                            requests_of(index, issued[index])), time.perf_counter())
                        issued[index] += 1
                    else:
                        del pending[index]
        if pending:
            raise RuntimeError("concurrent clients timed out")
        return latencies, time.perf_counter() - start, ok

    def close(self):
        self.executor.shutdown(timeout_sec=5.0)
        self.node.destroy_node()


def fig2_request(duration=FIG2.duration, p0=FIG2.p0, amplitude=FIG2.pf - FIG2.p0):
    return PlanMovement.Request(p0=p0, pf=p0 + amplitude, p_h=FIG2.p_h, duration=duration)


def median_ms(values):
    return 1000 * statistics.median(values)


def build_rates(path, workers_list):
    """Programs/s of library builds on warm LocalClusters of each worker count (the best of
    the rounds: ``workers_list`` alternates the counts, so both see the same load)."""
    from distributed import Client, LocalCluster
    rates = {}
    for round_, workers in enumerate(workers_list):
        with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                          dashboard_address=None, silence_logs=50) as cluster, Client(cluster) as client:
            # Warm-up: every worker builds its planner on a first tiny library.
            build_library(path.with_name(f"warm{round_}.h5"), [D(30)], [1.0],
                          [0.3 + 0.01 * w for w in range(workers)], client=client, progress=None)
            target = path.with_name(f"rate{round_}.h5")
            summary = build_library(target, [D(a) for a in (24, 40)], [1.0, 0.6],
                                    [0.25, 0.28, 0.31, 0.34, 0.37, 0.4], client=client,
                                    progress=None)
            rates[workers] = max(rates.get(workers, 0.0), summary.rate)
    return rates


def overhead(context, planner, reference, code, repeats):
    """ROS overhead of a cold Fig. 2 round trip (round trip - in-process plan(), medians) for
    the node of ``code`` (a checkout, e.g. `git archive main`) and for this one, alternating."""
    print("\n| node | round trip (ms) | in-process plan() (ms) | overhead (ms) | reference (ms) |"
          "\n|---|---|---|---|---|")
    for label, folder in (("before (" + code + ")", code), ("this one", None)) * 2:
        server = start_server(code=folder)
        try:
            clients = Clients(context, 1)
            clients.wait()
            for _ in range(2):
                clients.call(fig2_request())
            trips, plans, references = [], [], []
            for _ in range(repeats):
                trips.append(clients.call(fig2_request())[1])
                begin = time.perf_counter()
                plan(FIG2, planner=planner)
                plans.append(time.perf_counter() - begin)
                references.append(reference()[0])
            clients.close()
        finally:
            stop(server)
        print(f"| {label} | {median_ms(trips):.1f} | {median_ms(plans):.1f} | "
              f"{median_ms(trips) - median_ms(plans):.1f} | {median_ms(references):.1f} |")


def server_side_costs(context, repeats=200):
    """Per-request work of the node outside plan() (ms), the former way and this one: the
    topic publications (every call; now only while subscribed: none here), the
    Float64MultiArray fill (list: checked item by item; now array('d')), the log line."""
    import array
    from std_msgs.msg import Float64MultiArray
    from elbow_motor_program.ros.conversions import program_message
    from elbow_motor_program.ros.motor_program_node import MotorProgramNode, fill_response
    node = MotorProgramNode(context=context)
    program = plan(FIG2, planner=planner_for())
    request = fig2_request()

    def timed(work):
        begin = time.perf_counter()
        for _ in range(repeats):
            work()
        return 1000 * (time.perf_counter() - begin) / repeats

    def as_list():
        message = Float64MultiArray()
        message.data = program.prediction().ravel().tolist()
        message2 = Float64MultiArray()
        message2.data = program.commands().ravel().tolist()

    def as_array():
        message = Float64MultiArray()
        message.data = array.array("d", program.prediction().tobytes())
        message2 = Float64MultiArray()
        message2.data = array.array("d", program.commands().tobytes())
    response = fill_response(PlanMovement.Response(), program)
    rows = [
        ("publish ~/plan/request", timed(lambda: node._request_publisher.publish(request))),
        ("program_message + publish ~/planned",
         timed(lambda: node._planned_publisher.publish(program_message(program, "elbow")))),
        ("publish ~/plan/response", timed(lambda: node._response_publisher.publish(response))),
        ("commands + prediction arrays as lists (former)", timed(as_list)),
        ("commands + prediction arrays as array('d') (now)", timed(as_array)),
        ("whole fill_response (now)", timed(lambda: fill_response(PlanMovement.Response(), program))),
    ]
    node.destroy_node()
    print("\n| server-side work per request, outside plan() | ms |\n|---|---|")
    for label, value in rows:
        print(f"| {label} | {value:.3f} |")


def threads_against_serial(solves=6):
    """Does a solve release the GIL? (s one after the other, s on two threads) for ``solves``
    verified Fig. 2 plans on each of two planners."""
    import threading
    from elbow_motor_program.core.planning.ocp import MotorProgramPlanner
    planners = [MotorProgramPlanner(100) for _ in range(2)]
    for planner in planners:
        planner.plan(FIG2)

    def work(planner):
        for _ in range(solves):
            planner.plan(FIG2)
    begin = time.perf_counter()
    for planner in planners:
        work(planner)
    serial = time.perf_counter() - begin
    threads = [threading.Thread(target=work, args=(planner,)) for planner in planners]
    begin = time.perf_counter()
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return serial, time.perf_counter() - begin


def main():
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=15)
    parser.add_argument("--requests", type=int, default=10, help="requests per concurrent client")
    parser.add_argument("--before", metavar="DIR",
                        help="only the ROS overhead, of the node in DIR (another checkout) and this one")
    args = parser.parse_args()
    if args.before:
        context = rclpy.context.Context()
        rclpy.init(context=context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "63")))
        try:
            planner = planner_for()
            server_side_costs(context)
            overhead(context, planner, naive_reference(planner, FIG2, ModelParameters()),
                     args.before, args.repeats)
        finally:
            rclpy.shutdown(context=context)
        return
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    folder = Path(tempfile.mkdtemp(prefix="bench_service_"))
    library = folder / "library.h5"
    load = os.getloadavg()[0]
    start = time.perf_counter()
    build_library(library, [D(a) for a in AMPLITUDES], PULSE_HEIGHTS, DURATIONS, progress=None)
    build_s = time.perf_counter() - start
    rates = build_rates(folder / "rates.h5", (1, 2, 1, 2))

    planner = planner_for()
    reference = naive_reference(planner, FIG2, ModelParameters())
    context = rclpy.context.Context()
    rclpy.init(context=context, domain_id=int(os.environ.get("ROS_DOMAIN_ID", "63")))
    servers = []
    try:
        # One server at a time (they answer on the same service name): without, then with the
        # library, then with and without a pool.
        plain = start_server()
        servers.append(plain)
        samples = {name: [] for name in ("reference", "plan", "cold", "scaled_cold", "library",
                                         "scaled")}
        sources = {}
        clients = Clients(context, 8)
        clients.wait()
        cold, scaled = fig2_request(), fig2_request(duration=0.0, p0=D(60), amplitude=D(36))
        scaled.p_h = 0.5
        exact = fig2_request(duration=0.24, p0=D(70), amplitude=D(36))
        for _ in range(2):  # warm-up: DDS matching, first solves
            clients.call(cold), clients.call(scaled)
        for step in range(args.repeats):
            samples["reference"].append(reference()[0])
            begin = time.perf_counter()
            plan(FIG2, planner=planner)
            samples["plan"].append(time.perf_counter() - begin)
            for name, message in (("cold", cold), ("scaled_cold", scaled)):
                if name == "scaled_cold" and step >= 3:
                    continue  # 8-13 solves each: three are enough for a median
                response, elapsed = clients.call(message)
                assert response.success, response.message
                samples[name].append(elapsed)
                sources[name] = response.source
        clients.close()
        stop(plain)
        servers.remove(plain)
        with_library = start_server(str(library))
        servers.append(with_library)
        clients = Clients(context, 8)
        clients.wait()
        for _ in range(2):
            clients.call(exact), clients.call(scaled)
        for _ in range(args.repeats):
            samples["reference"].append(reference()[0])
            for name, message in (("library", exact), ("scaled", scaled)):
                response, elapsed = clients.call(message)
                assert response.success, response.message
                samples[name].append(elapsed)
                sources[name] = response.source
        clients.close()
        stop(with_library)
        servers.remove(with_library)
        reference_ms = median_ms(samples["reference"])
        print(f"load average before the run: {load:.2f} (2 cores); naive reference "
              f"(SX nlpsol, IPOPT defaults, states-then-controls, cold, Fig. 2): {reference_ms:.1f} ms\n")
        print("| measurement | median (ms) | ratio to reference | target | answered by |")
        print("|---|---|---|---|---|")
        for name, label, target in (
                ("plan", "in-process plan() with verification, Fig. 2", "<= 0.35"),
                ("cold", "service round trip, Fig. 2, solved (no warm start)", "<= 0.5"),
                ("library", "service round trip answered from the library (36 deg, shifted)", "<= 0.25"),
                ("scaled", "velocity-scaled request (duration 0, 36 deg, P_h 0.5) from the library",
                 "<= 1.5"),
                ("scaled_cold", "the same velocity-scaled request without a library", "-")):
            value = median_ms(samples[name])
            print(f"| {label} | {value:.1f} | {value / reference_ms:.2f} | {target} | "
                  f"{sources.get(name, 'in-process')} |")
        print(f"\nlibrary build: {len(AMPLITUDES) * len(PULSE_HEIGHTS) * len(DURATIONS)} programs "
              f"in {build_s:.1f} s on 2 local workers including the cluster start; warm cluster: "
              f"{rates[1]:.1f} programs/s on 1 worker, {rates[2]:.1f} on 2, best of 2 rounds (scaling "
              f"{rates[2] / rates[1]:.2f} x)")
        serial, threaded = threads_against_serial()
        print(f"\nGIL: 2 x 6 plans take {serial:.2f} s one after the other, {threaded:.2f} s on two "
              f"threads ({serial / threaded:.2f} x): the pool is of processes")
        print("\n| solvers | clients | requests | correct | plans/s | p50 latency (ms) | "
              "p99 latency (ms) |\n|---|---|---|---|---|---|---|")
        for pool in (0, 2):
            server = start_server(pool=pool)
            servers.append(server)
            clients = Clients(context, 8)
            clients.wait()
            clients.call(fig2_request())
            for count in (1, 2, 8):
                def request_of(index, step):
                    # distinct cold movements: amplitude and duration vary per client and step
                    return fig2_request(duration=0.25 + 0.005 * step,
                                        amplitude=D(30 + index + 0.5 * step))
                latencies, wall, ok = clients.concurrent(request_of, count, args.requests)
                print(f"| {'in the node (serialised)' if pool == 0 else f'pool of {pool} processes'} "
                      f"| {count} | {len(latencies)} | {ok} | {len(latencies) / wall:.1f} | "
                      f"{median_ms(latencies):.0f} | {1000 * np.percentile(latencies, 99):.0f} |")
            clients.close()
            stop(server)
            servers.clear()
    finally:
        for server in servers:
            stop(server)
        rclpy.shutdown(context=context)


if __name__ == "__main__":
    main()
