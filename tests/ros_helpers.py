"""Helpers for launch-free integration tests spun in the test's own thread: executors on a test's
own Context, bounded spins. (Background spinning, the Context fixture and the domains are in the
shipped plugin, elbow_motor_program.testing.)"""

import contextlib
import time

from rclpy.executors import MultiThreadedExecutor, SingleThreadedExecutor

from elbow_motor_program.testing import next_domain  # noqa: F401 - re-exported for the tests


@contextlib.contextmanager
def spinning(context, *nodes, threads=3):
    """An executor on ``context`` with ``nodes`` (multi-threaded, or single-threaded with
    ``threads=1``); shut down and nodes destroyed on exit."""
    executor = (SingleThreadedExecutor(context=context) if threads == 1
                else MultiThreadedExecutor(num_threads=threads, context=context))
    for node in nodes:
        executor.add_node(node)
    try:
        yield executor
    finally:
        executor.shutdown(timeout_sec=5.0)
        for node in nodes:
            node.destroy_node()


def spin_until(executor, condition, timeout=10.0, step=0.05):
    """Spin until ``condition()`` is true; False if ``timeout`` [s] passed first."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        executor.spin_once(timeout_sec=step)
    return condition()


def call(executor, client, request, timeout=20.0):
    """Call a service and spin until the answer arrives (or fail after ``timeout`` s)."""
    assert client.wait_for_service(timeout_sec=timeout), f"{client.srv_name} not available"
    future = client.call_async(request)
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    assert future.done(), f"no answer from {client.srv_name} within {timeout} s"
    return future.result()


def matched(executor, *endpoints, timeout=10.0):
    """Spin until every (publisher, count) in ``endpoints`` is matched with at least ``count``
    subscriptions (DDS matching, not just discovery in the graph: a volatile message published
    before the match is lost)."""
    return spin_until(executor, lambda: all(publisher.get_subscription_count() >= count
                                            for publisher, count in endpoints), timeout)
