"""A pool of solver processes for the motor_program node: concurrent requests solved in parallel.

Measured (benchmarks/bench_service.py, README "Speed"): a CasADi solve releases the GIL but
takes it back again and again, so two planners on two threads ran only 1.1-1.3 x faster than
one after the other; the pool is of processes, one planner cache each
(:func:`elbow_motor_program.core.planning.service.planner_for`), spawned (not forked: the node has DDS
and executor threads) and warmed up at start (default grid, reference movement).
"""

from concurrent.futures import ProcessPoolExecutor
import multiprocessing
import os

from elbow_motor_program.core.errors import ElbowMotorProgramError
from elbow_motor_program.core.planning.service import plan, planner_for
from elbow_motor_program.core.planning.scaling import warm_up


def _warm(intervals, options, params):
    try:
        warm_up(planner_for(intervals, options), params)
    except ElbowMotorProgramError:
        pass  # the node reports an infeasible reference itself


def _plan(movement, params, intervals, options, warm_start):
    return plan(movement, params, planner=planner_for(intervals, options), warm_start=warm_start)


class SolverPool:
    """``size`` worker processes; :meth:`plan` blocks the calling thread until its answer."""

    def __init__(self, size, intervals, options, params):
        self.size = int(size)
        # One BLAS thread per solver process (the children inherit the environment): the pool
        # already uses the cores, more threads per process only contend.
        for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(name, "1")
        self._executor = ProcessPoolExecutor(self.size, mp_context=multiprocessing.get_context("spawn"))
        # One warm-up per worker: the tasks block until every worker has built its planner.
        for future in [self._executor.submit(_warm, intervals, options, params)
                       for _ in range(self.size)]:
            future.result()

    def plan(self, movement, params, intervals, options, warm_start=None):
        """:func:`elbow_motor_program.core.planning.service.plan` in a worker, on its planner cache."""
        return self._executor.submit(_plan, movement, params, intervals, options, warm_start).result()

    def close(self):
        self._executor.shutdown(wait=True, cancel_futures=True)
