"""Where a program's conversion (:func:`.design.stimulation_schedule`) runs, so that the running
program's pulses keep their time meanwhile (:data:`CONVERSIONS`):

* ``"process"`` (the default, by measurement: README, FES section): one worker process,
  spawned (not forked: a node has DDS and executor threads) and warmed up at start (its imports
  and the design's CasADi function, about 1 s of CPU once); the pulse thread never waits for a
  conversion's GIL;
* ``"thread"``: one worker thread of the node's process; the pulse thread takes the GIL back
  within the interpreter's switch interval, or later when the worker, holding it, waits for a
  busy core;
* ``"executor"``: in the caller's thread, at once (the former design; the benchmark's
  reference: a conversion delays the pulses due meanwhile by its whole duration).

:meth:`Converter.submit` returns at once (``"executor"``: after the conversion); ``done(job,
result, seconds)`` is called with the schedule or the InvalidInputError that refused it, in the
worker's thread (``"thread"``), the pool's result thread (``"process"``) or the caller's
(``"executor"``). Conversions finish in the order they were submitted.

A converter limits numpy's and scipy's BLAS to one thread in its process (and its worker
process): the design's least squares are small (600 x 80), and on two busy cores OpenBLAS's
threads spun against everything else; measured here, a 1.5 s replan converted in 0.79 s with
OpenBLAS's two threads and in 0.19 s with one (``numpy.linalg.lstsq``: 0.40 s -> 0.02 s).
"""

import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from concurrent.futures.process import BrokenProcessPool

from threadpoolctl import threadpool_limits

from elbow_motor_program.core.errors import InvalidInputError
from elbow_motor_program.core.outputs.stimulation.design import pulse_function, stimulation_schedule

CONVERSIONS = ("process", "thread", "executor")
#: How long a worker process may take to start (its imports) [s].
WARM_UP_TIMEOUT = 60.0


def _convert(arguments):
    """The conversion, timed where it runs: (schedule or InvalidInputError, seconds)."""
    begin = time.perf_counter()
    try:
        result = stimulation_schedule(**arguments)
    except InvalidInputError as error:
        result = error
    return result, time.perf_counter() - begin


def limit_blas_threads():
    """One BLAS thread in this process (see the module docstring)."""
    threadpool_limits(limits=1, user_api="blas")


def _worker_start():
    """A worker process ignores SIGINT: Ctrl-C reaches the whole process group, and the node
    (its parent) stops it; it ends with its parent."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _warm(params, period):
    """A worker's imports and the design's CasADi function, paid before the first program."""
    limit_blas_threads()
    pulse_function(params, period)
    return os.getpid()


class Converter:
    """Runs conversions in ``mode`` (one of :data:`CONVERSIONS`) for the model ``params`` at
    ``frequency`` (warmed up at start). ``close()`` drops those not yet started."""

    def __init__(self, mode, params, frequency):
        if mode not in CONVERSIONS:
            raise InvalidInputError(f"conversion = {mode!r} is not one of "
                                    f"{', '.join(map(repr, CONVERSIONS))}")
        self.mode = mode
        limit_blas_threads()
        self._lock = threading.Lock()  # submissions in order
        self._warm_arguments = (params, 1.0 / frequency)
        self.restarts = 0  # worker processes started anew after one died
        self.pid = os.getpid()  # where conversions run
        if mode == "executor":
            self._pool = None
            _warm(*self._warm_arguments)
        elif mode == "thread":
            self._pool = ThreadPoolExecutor(1, thread_name_prefix="stimulation-conversion")
            self._pool.submit(_warm, *self._warm_arguments).result()
        else:
            self._pool = self._start_process()

    def _start_process(self, wait=True):
        """The worker process, warmed up before this returns (about 1 s of CPU, once: a
        conversion never waits for the imports, and they never compete with pulses); without
        ``wait`` (a new worker after one died, on the caller's executor) the warm-up runs
        first in the worker, the caller goes on."""
        # one BLAS thread (the child inherits the environment; more would contend)
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")
        pool = ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_worker_start)
        warm = pool.submit(_warm, *self._warm_arguments)
        if not wait:
            return pool
        try:
            self.pid = warm.result(timeout=WARM_UP_TIMEOUT)
        except Exception as error:  # noqa: BLE001 - a sentence, the node stops at start
            pool.shutdown(wait=False, cancel_futures=True)
            raise InvalidInputError(f"the conversion process did not start within "
                                    f"{WARM_UP_TIMEOUT:g} s: {type(error).__name__}: "
                                    f"{error}") from None
        return pool

    def submit(self, job, done, **arguments):
        """Convert (``arguments`` of :func:`.design.stimulation_schedule`) and call
        ``done(job, result, seconds)``; an unexpected failure comes as an InvalidInputError
        naming it (the program is refused, the node goes on)."""
        if self._pool is None:
            done(job, *_convert(arguments))
            return

        def finished(future):
            if future.cancelled():  # closed before it started
                return
            error = future.exception()
            if error is not None:
                result = (InvalidInputError(f"the conversion failed: {type(error).__name__}: "
                                            f"{error}"), 0.0)
            else:
                result = future.result()
            done(job, *result)

        with self._lock:
            try:
                future = self._pool.submit(_convert, arguments)
            except BrokenProcessPool:  # the worker died (killed, crashed): a new one
                self._pool.shutdown(wait=False, cancel_futures=True)
                self._pool = self._start_process(wait=False)
                self.restarts += 1
                future = self._pool.submit(_convert, arguments)
            future.add_done_callback(finished)

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
