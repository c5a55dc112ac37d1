"""A pool of solver processes: concurrent requests solved in parallel.

Measured (benchmarks/bench_service.py, README "Speed"): a CasADi solve releases the GIL but
takes it back again and again, so two planners on two threads ran only 1.1-1.3 x faster than
one after the other; the pool is of processes, each with the one planner cache of
:mod:`~elbow_motor_program.core.planning.service`, spawned (not forked: a node has DDS and
executor threads) and warmed up at start (default grid, reference movement). A worker that dies
(killed, crashed) breaks the pool: it is started anew and the request solved once more.
"""

from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
import multiprocessing
import os
import threading

from elbow_motor_program.core.errors import ElbowMotorProgramError
from elbow_motor_program.core.planning.scaling import warm_up
from elbow_motor_program.core.planning.service import plan, planner_for


def _warm(intervals, options, params):
    try:
        warm_up(planner_for(intervals, options), params)
    except ElbowMotorProgramError:
        pass  # the node reports an infeasible reference itself
    return os.getpid()


def _plan(movement, params, intervals, options, warm_start):
    return plan(movement, params, intervals, options, warm_start)


class SolverPool:
    """``size`` worker processes; :meth:`plan` blocks the calling thread until its answer.
    ``restarts`` counts the pools started anew after a worker died."""

    def __init__(self, size, intervals, options, params):
        self.size = int(size)
        self._warm_arguments = (intervals, options, params)
        self.restarts = 0
        self._lock = threading.Lock()
        # One BLAS thread per solver process (the children inherit the environment): the pool
        # already uses the cores, more threads per process only contend.
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")
        self._executor = self._start()

    def _start(self):
        executor = ProcessPoolExecutor(self.size, mp_context=multiprocessing.get_context("spawn"))
        # One warm-up per worker: the tasks block until every worker has built its planner.
        self.pids = [future.result() for future in
                     [executor.submit(_warm, *self._warm_arguments) for _ in range(self.size)]]
        return executor

    def plan(self, movement, params, intervals, options, warm_start=None):
        """:func:`~elbow_motor_program.core.planning.service.plan` in a worker."""
        executor = self._executor
        try:
            return executor.submit(_plan, movement, params, intervals, options, warm_start).result()
        except BrokenProcessPool:
            with self._lock:
                if self._executor is executor:  # the first to see it starts the pool anew
                    executor.shutdown(wait=False, cancel_futures=True)
                    self._executor = self._start()
                    self.restarts += 1
            return self._executor.submit(_plan, movement, params, intervals, options,
                                         warm_start).result()

    def close(self):
        self._executor.shutdown(wait=True, cancel_futures=True)
