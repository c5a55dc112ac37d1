"""The one way the executables run a node: ``--help``, and a stop on the first SIGINT or SIGTERM
within STOP_GRACE whatever the node is doing.

Before the context shuts down, a node's ``before_shutdown()`` runs (its last messages: the
stimulation node's zero command), whatever ended the spin.

Why not rclpy's own signal handling: rclpy's handler wakes the executors' wait sets through a
guard condition from its own thread, while Python raises KeyboardInterrupt only when the main
thread next runs Python code. An executor that sees the guard condition before the interrupt is
pending goes back to ``wait_set.wait()`` with no timeout, and a node with no timer (the
planning service) then sleeps there until some message arrives (observed: 1 stop in 4 after a
request took 8 s to minutes; py-spy: main thread in ``Executor._wait_for_ready_callbacks``).
So rclpy's handlers are not installed; the executor spins in a thread of its own, the main
thread waits for a stop and ends the spin by shutting the context down, which wakes every
executor (``Context.on_shutdown``) deterministically.
"""

import argparse
import os
import signal
import sys
import threading
import time

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.utilities import remove_ros_args

from elbow_motor_program.core.errors import ElbowMotorProgramError, InvalidInputError

#: How long a stop waits for running callbacks (a solve) before the process leaves them [s];
#: the issue's requirement is a stop within 2 s of the signal.
STOP_GRACE = 1.0
#: How often the main thread looks for a signal; Python runs handlers in the main thread only,
#: and waiting in short slices keeps that thread in Python code [s].
SIGNAL_POLL = 0.02
STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
#: A signal within this time of the first is a duplicate; a later one ends the process at once [s].
REPEAT_GRACE = 0.5


def run_node(make_node, logger_name, args=None, threads=1, *, description=None,
             exit_process=False):
    """Initialise a Context, create the node with ``make_node(context=...)`` and spin it until SIGINT, SIGTERM
    or a shutdown of the context (by the node itself, or an error in a callback); then destroy
    it and shut down. Returns the exit code: 0; 1 if the node stopped on an
    ElbowMotorProgramError (logged as fatal); 2 for bad command-line arguments, a parameter file
    rcl cannot read or a parameter refused at start (one sentence, no traceback).

    ``description`` (an executable's): parse the non-ROS arguments, so ``--help`` prints usage
    and returns 0 instead of starting a node. ``exit_process`` (an executable's): end the
    process right after the clean stop, skipping the interpreter's teardown (about 0.5 s with
    CasADi loaded) and any callback still running after STOP_GRACE."""
    argv = sys.argv if args is None else list(args)
    if description is not None:
        code = _parse_arguments(argv, description)
        if code is not None:
            return _leave(code, exit_process)
    stop = _StopRequest()
    previous = {signum: signal.signal(signum, stop.handle) for signum in STOP_SIGNALS}
    try:
        code = _run(make_node, logger_name, argv, threads, stop)
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
    return _leave(code, exit_process)


class _StopRequest:
    """Set by a signal (no locks in the handler: it runs between two bytecodes of the main
    thread, which may hold any lock), by the context's shutdown or by the end of the spin.
    While the node is being created (a planner warm-up can take a second) a signal interrupts
    that, as Python's default SIGINT handler would."""

    def __init__(self):
        self.signal = None
        self.since = None
        self.creating = True
        self.event = threading.Event()

    def handle(self, signum, _frame):
        if self.signal is not None:
            # A second signal soon after the first is the same request (Ctrl-C reaches the whole
            # process group, and a script may forward it); later, the user insists.
            if time.monotonic() - self.since > REPEAT_GRACE:
                os._exit(128 + signum)
            return
        self.signal, self.since = signum, time.monotonic()
        if self.creating:
            raise KeyboardInterrupt

    def wait(self):
        while self.signal is None and not self.event.wait(SIGNAL_POLL):
            pass


def _run(make_node, logger_name, argv, threads, stop):
    context = rclpy.context.Context()
    try:
        rclpy.init(args=argv, context=context, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as error:  # e.g. a --params-file that is missing or not a parameter file
        _fatal(logger_name, f"cannot start: {_first_line(error)}")
        return 2
    context.on_shutdown(stop.event.set)
    node = executor = None
    failure = []
    try:
        try:
            node = make_node(context=context)
        except KeyboardInterrupt:  # signalled while the node was being created
            return 0
        except (InvalidInputError, ParameterException) as error:  # a bad parameter at start
            _fatal(logger_name, f"cannot start: {error}")
            return 2
        finally:
            stop.creating = False
        executor = (MultiThreadedExecutor(num_threads=threads, context=context) if threads > 1
                    else SingleThreadedExecutor(context=context))
        executor.add_node(node)
        spinner = threading.Thread(target=_spin, args=(executor, stop, failure), daemon=True,
                                   name="spin")
        spinner.start()
        stop.wait()
        deadline = time.monotonic() + STOP_GRACE
        _call_hook(node, "before_shutdown", logger_name)
        context.try_shutdown()  # ends the spin and tells the node's own loops (context.ok())
        spinner.join(max(0.0, deadline - time.monotonic()))
        executor.shutdown(timeout_sec=max(0.0, deadline - time.monotonic()))
        if spinner.is_alive():
            # a callback still runs: destroying its node under it can crash the process, so
            # leave the node and the context to the process's end
            rclpy.logging.get_logger(logger_name).warning(
                f"a callback was still running {STOP_GRACE:g} s after the stop: not destroyed")
            node = None
            return 0
        if failure:
            raise failure[0]
    except ElbowMotorProgramError as error:
        rclpy.logging.get_logger(logger_name).fatal(str(error))
        return 1
    finally:
        if node is not None:
            _call_hook(node, "after_spin", logger_name)
            node.destroy_node()
            context.try_shutdown()
            context.destroy()  # the DDS participant leaves the graph now, not at interpreter exit
        elif executor is None:
            context.try_shutdown()
            context.destroy()
    return 0


def _first_line(error):
    """rcl's errors carry a backtrace of C file names after the first line: the sentence."""
    text = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
    return text.split(", at /")[0].split(", at ")[0]


def _fatal(logger_name, sentence):
    """One sentence on stderr (the logger's format), no traceback."""
    rclpy.logging.get_logger(logger_name).fatal(sentence)


def _call_hook(node, name, logger_name):
    """A node's hook ``name`` (if it has one), in the main thread; an exception is logged, the
    stop goes on. ``before_shutdown()`` runs while the executor still spins and the publishers
    still work: the last messages of every stop path (a signal, a shutdown, an exception in a
    callback), such as the stimulation's zero command; it must return within STOP_GRACE.
    ``after_spin()`` runs once no callback runs, before the node's destruction (the recorder
    closes its bag there)."""
    hook = getattr(node, name, None)
    if hook is None:
        return
    try:
        hook()
    except Exception as error:  # noqa: BLE001 - the stop must go on
        rclpy.logging.get_logger(logger_name).error(
            f"{name} failed: {type(error).__name__}: {error}")


def _spin(executor, stop, failure):
    """The executor's thread: spin until the context is shut down; an exception from a
    callback stops the node (run_node re-raises it in the main thread)."""
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # The context shut down while the executor built its wait set (ros2/rclpy#398): a stop
        # all the same. Anything else is a real error.
        if executor.context.ok():
            failure.append(sys.exc_info()[1])
    except BaseException as error:  # noqa: BLE001 - handed to the main thread
        failure.append(error)
    finally:
        stop.event.set()


def _parse_arguments(argv, description):
    """None to go on; 0 after --help; 2 after bad arguments (argparse prints why)."""
    name = os.path.basename(argv[0]) if argv else "node"
    lines = (description or "").strip().splitlines()
    parser = argparse.ArgumentParser(
        prog=name, description=lines[0] if lines else None,
        usage=f"{name} [-h] [--ros-args [-p NAME:=VALUE] [--params-file FILE] [-r FROM:=TO] ...]",
        epilog="ROS arguments follow --ros-args (rclpy reads them), e.g. "
               f"`{name} --ros-args -r __ns:=/left_arm --params-file "
               "share/elbow_motor_program/config/elbow.yaml`. The node stops on SIGINT or SIGTERM.")
    try:
        parser.parse_args(remove_ros_args(argv)[1:])
    except SystemExit as exit_:
        return int(exit_.code or 0)
    except RCLError as error:  # rcl parses the ROS arguments: a --params-file it cannot read
        rclpy.logging.get_logger(name).fatal(f"cannot start: {_first_line(error)}")
        return 2
    return None


def _leave(code, exit_process):
    if not exit_process:
        return code
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)
