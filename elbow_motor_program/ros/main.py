"""The one way the executables run a node: clean exits on Ctrl-C, SIGTERM and external shutdown."""

import rclpy
from rclpy._rclpy_pybind11 import RCLError
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor, SingleThreadedExecutor

from elbow_motor_program.core.errors import ElbowMotorProgramError


def run_node(make_node, logger_name, args=None, threads=1):
    """Initialise rclpy, create the node with ``make_node()`` and spin it until Ctrl-C, SIGTERM
    or an external shutdown; then destroy it and shut down. Returns the exit code: 0, or 1 if
    the node could not be created or stopped on an ElbowMotorProgramError (logged as fatal)."""
    rclpy.init(args=args)
    node = None
    try:
        node = make_node()
        executor = (MultiThreadedExecutor(num_threads=threads) if threads > 1
                    else SingleThreadedExecutor())
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except RCLError:
        # rclpy's signal handler shuts the context down from another thread; landing while the
        # executor builds its wait set raises "context is not valid" (ros2/rclpy#398): a clean
        # shutdown all the same. Anything else is a real error.
        if rclpy.ok():
            raise
    except ElbowMotorProgramError as error:
        rclpy.logging.get_logger(logger_name).fatal(str(error))
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
