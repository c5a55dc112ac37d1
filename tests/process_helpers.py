"""The installed executables started as separate processes, the way `ros2 run` starts them."""

import os
import signal
import subprocess
import threading
import time
from pathlib import Path


def installed_executable(name):
    """Path of an installed executable of the package (install/<pkg>/lib/<pkg>/<name>)."""
    from ament_index_python.packages import get_package_prefix
    return Path(get_package_prefix("elbow_motor_program")) / "lib" / "elbow_motor_program" / name


class ExecutableProcess:
    """An installed executable with ``--ros-args`` ``ros_args``, its output collected by a thread
    (and copied to ``log``), so a test can wait for a line without polling."""

    def __init__(self, name, ros_args=(), log=None, env=None):
        self.name = name
        arguments = [str(installed_executable(name))] + (["--ros-args", *ros_args] if ros_args else [])
        self.popen = subprocess.Popen(arguments, env=dict(env or os.environ), text=True,
                                      stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.lines = []
        self.exit_time = None  # time.monotonic() when the process exited
        self._log = open(log, "w") if log else None  # noqa: SIM115 - closed by kill()
        self._changed = threading.Condition()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for line in self.popen.stdout:
            with self._changed:
                self.lines.append(line)
                if self._log:
                    self._log.write(line)
                    self._log.flush()
                self._changed.notify_all()
        self.popen.wait()
        with self._changed:
            self.exit_time = time.monotonic()
            self._changed.notify_all()

    def wait_for_line(self, text, timeout):
        """True once a line containing ``text`` was printed; False after ``timeout`` [s] or exit."""
        deadline = time.monotonic() + timeout
        with self._changed:
            while not any(text in line for line in self.lines):
                remaining = deadline - time.monotonic()
                if remaining <= 0 or not self._reader.is_alive():
                    return any(text in line for line in self.lines)
                self._changed.wait(remaining)
            return True

    def wait_exit(self, since, timeout):
        """Seconds from ``since`` (time.monotonic) until the process exited (seen by the reader
        thread, so processes waited for in turn are timed independently); None if it was still
        running ``timeout`` [s] after ``since``."""
        with self._changed:
            self._changed.wait_for(lambda: self.exit_time is not None,
                                   max(0.0, since + timeout - time.monotonic()))
            return None if self.exit_time is None else self.exit_time - since

    @property
    def output(self):
        self._reader.join(timeout=5)
        return "".join(self.lines)

    def describe(self):
        """The command's name, exit status and last lines, for assertion messages."""
        status = self.popen.poll()
        tail = "".join(self.lines[-15:])
        return f"{self.name} (exit status {status}):\n{tail}"

    def kill(self):
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGKILL)
        self.popen.wait()
        self._reader.join(timeout=5)
        if self._log:
            self._log.close()


#: The naive reference of the real-time tests: a process of its own that sleeps until each of
#: ``count`` instants ``period`` apart from ``start`` (time.time()) and prints how late it woke
#: (JSON, seconds). What the host's scheduler gives any process in the same run.
_SLEEP_PROBE = """
import json, sys, time
start, period, count = float(sys.argv[1]), float(sys.argv[2]), int(sys.argv[3])
late = []
for k in range(count):
    wait = start + period * k - time.time()
    if wait > 0.0:
        time.sleep(wait)
    late.append(time.time() - (start + period * k))
print(json.dumps(late))
"""


class SleepProbe:
    """:data:`_SLEEP_PROBE` running beside a real-time measurement; :meth:`lateness` its
    wake-up lateness [s] (numpy array) once it is done."""

    def __init__(self, start, period, count):
        import sys
        self.popen = subprocess.Popen([sys.executable, "-c", _SLEEP_PROBE, repr(start),
                                       repr(period), str(count)], stdout=subprocess.PIPE,
                                      text=True)

    def lateness(self, timeout=30.0):
        import json
        import numpy as np
        out, _ = self.popen.communicate(timeout=timeout)
        return np.array(json.loads(out))
