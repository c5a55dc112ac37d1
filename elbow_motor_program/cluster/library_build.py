"""Compute a program library with Dask: one task per entry (amplitude, P_h, duration), a cold
solve with verification at the centre of the joint range, written to the HDF5 file as it
arrives (see :mod:`elbow_motor_program.core.planning.library` for the layout).

Resumable: the file is created with every dataset at its final size and ``done`` false, then
opened in HDF5's single-writer/multiple-reader mode (SWMR), in which the file on disk stays
consistent between writes; each finished entry is written and flushed, so an interrupted build
(Ctrl-C, SIGTERM, a killed process) keeps what it finished and the same command computes only
the rest. A file of other inputs, parameters, grid, solver options or model version is refused.
"""

from dataclasses import dataclass
import json
import math
from pathlib import Path
import signal
import sys
import threading
import time

import h5py
import numpy as np

from elbow_motor_program.core.planning import library as lib
from elbow_motor_program.core.errors import InvalidInputError, check_range
from elbow_motor_program.core.model.parameters import ModelParameters
from elbow_motor_program.core.planning.options import SolverOptions
from elbow_motor_program.core.planning.request import MAX_DURATION, MovementRequest
from elbow_motor_program.core.planning.service import planner_entry

#: Seconds between two progress lines on stderr.
PROGRESS_PERIOD = 1.0
#: How often the build looks for Ctrl-C while it waits for results [s].
INTERRUPT_POLL = 0.2


def solve_entry(amplitude, p_h, duration, p0, params, intervals, options, coactivation_ends="rest"):
    """In a worker: the cold, verified program of one entry, as the arrays the file stores,
    on the process's one planner cache (``service.planner_entry``; a worker process solves
    one entry at a time, thread workers of one process take turns on the planner's lock)."""
    planner, lock = planner_entry(intervals, options)
    with lock:
        start = time.perf_counter()
        program = planner.plan(MovementRequest(p0, p0 + amplitude, p_h, duration,
                                               coactivation_ends), params)
    lam_x, lam_g = program.multipliers
    return {"success": program.success, "cost": program.cost,
            "iterations": program.solver.iterations, "status": program.solver.status,
            "decision": program.decision, "lam_x": lam_x, "lam_g": lam_g,
            "wall": time.perf_counter() - start}


@dataclass
class BuildSummary:
    path: Path
    total: int
    kept: int
    computed: int
    succeeded: int
    wall_s: float

    @property
    def rate(self):
        """Programs computed per second of this run."""
        return self.computed / self.wall_s if self.wall_s > 0 else math.nan


def checked_grid(amplitudes, pulse_heights, durations, params):
    """The three axes as sorted float arrays, every value checked (InvalidInputError)."""
    span = params.theta_max - params.theta_min
    axes = []
    for name, values, low, high in (("amplitude", amplitudes, -span, span),
                                    ("pulse height", pulse_heights, 0.0, 1.0),
                                    ("duration", durations, 0.0, MAX_DURATION)):
        values = [check_range(name, v, low, high, unit="s" if name == "duration" else "",
                              low_open=name != "amplitude") for v in values]
        if not values:
            raise InvalidInputError(f"the library needs at least one {name}")
        if name == "amplitude" and 0.0 in values:
            raise InvalidInputError("amplitude = 0 is not a movement")
        if len(set(values)) != len(values):
            raise InvalidInputError(f"the {name}s {values} repeat a value")
        axes.append(np.array(sorted(values), dtype=float))
    return axes


def _create(path, axes, params, intervals, options, coactivation_ends="rest"):
    shape = tuple(len(a) for a in axes)
    width, constraints = 8 * intervals + 6, 7 * intervals + 1
    temporary = path.with_name(path.name + ".partial")
    with h5py.File(temporary, "w", libver="latest") as f:
        for name, values in zip(("amplitudes", "pulse_heights", "durations"), axes):
            f[name] = values
        f["p0"] = np.array([lib.entry_start(a, params) for a in axes[0]])
        f.create_dataset("done", shape, dtype=bool, fillvalue=False)
        f.create_dataset("success", shape, dtype=bool, fillvalue=False)
        f.create_dataset("cost", shape, dtype=float, fillvalue=math.nan)
        f.create_dataset("iterations", shape, dtype=np.int32, fillvalue=0)
        f.create_dataset("status", shape, dtype="S48")  # fixed length: SWMR writes
        for name, size in (("decision", width), ("lam_x", width), ("lam_g", constraints)):
            f.create_dataset(name, shape + (size,), dtype=float, chunks=(1, 1, 1, size))
        f.attrs.update({
            "format": lib.FORMAT, "format_version": lib.FORMAT_VERSION,
            "model_version": lib.MODEL_VERSION, "intervals": intervals,
            "parameters": json.dumps(params.as_dict(), sort_keys=True),
            "parameters_digest": params.digest(),
            "solver_options": lib.solver_options_json(options),
            "coactivation_ends": lib.ends_json(coactivation_ends),
            "versions": json.dumps(lib.versions(), sort_keys=True),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        })
    temporary.replace(path)  # a half-created file never carries the final name


def _recover(path):
    """A build killed while writing leaves the file readable only as a SWMR reader (its
    consistency flags set): copy what it holds into a closed file of the same name."""
    try:
        with h5py.File(path, "r"):
            return
    except OSError:
        pass
    try:
        source = h5py.File(path, "r", swmr=True)
    except OSError:
        return  # not readable at all: _check_resumable says so
    temporary = path.with_name(path.name + ".recovered")
    with source, h5py.File(temporary, "w", libver="latest") as target:
        for name in source:
            source.copy(source[name], target, name=name)
        target.attrs.update(dict(source.attrs))
    temporary.replace(path)


def _check_resumable(path, axes, params, intervals, options, coactivation_ends="rest"):
    """Refuse to resume into a file made for something else; returns the done mask."""
    def refuse(reason):
        raise InvalidInputError(f"cannot resume the library {path}: {reason}; use another --out "
                                "or delete the file")
    try:
        with h5py.File(path, "r") as f:
            attrs = dict(f.attrs)
            stored = [f[name][()] for name in ("amplitudes", "pulse_heights", "durations")]
            done = f["done"][()]
    except (OSError, KeyError) as error:
        refuse(f"it is not a readable library file ({error})")
    if attrs.get("format") != lib.FORMAT or attrs.get("format_version") != lib.FORMAT_VERSION:
        refuse(f"it is not a library of format {lib.FORMAT} version {lib.FORMAT_VERSION}")
    if attrs.get("model_version") != lib.MODEL_VERSION:
        refuse(f"it was built with model version {attrs.get('model_version')}, not {lib.MODEL_VERSION}")
    if ModelParameters(**json.loads(attrs["parameters"])) != params:
        refuse("it was built with other model parameters")
    if int(attrs["intervals"]) != intervals:
        refuse(f"it was built on {int(attrs['intervals'])} intervals, not {intervals}")
    if attrs["solver_options"] != lib.solver_options_json(options):
        refuse(f"it was built with other solver options ({attrs['solver_options']})")
    stored_ends = lib.ends_from_json(attrs.get("coactivation_ends"))
    if stored_ends != coactivation_ends:
        refuse(f"it was built with coactivation_ends = {stored_ends!r}, not {coactivation_ends!r}")
    for name, old, new in zip(("amplitudes", "pulse heights", "durations"), stored, axes):
        if old.shape != new.shape or not np.array_equal(old, new):
            refuse(f"its {name} are {np.round(old, 6).tolist()}, not {np.round(new, 6).tolist()}")
    return done


def _client(scheduler, workers, processes):
    """(client, cluster or None): the scheduler at ``scheduler``, else a LocalCluster."""
    from distributed import Client, LocalCluster
    if scheduler:
        try:
            return Client(scheduler, timeout="10s"), None
        except (OSError, ValueError, TypeError) as error:
            raise InvalidInputError(f"--scheduler {scheduler}: cannot connect to a Dask scheduler "
                                    f"there ({error})") from None
    # The workers ignore Ctrl-C (they inherit the ignored SIGINT): the build stops them itself
    # when interrupted, keeping the finished entries, instead of each printing a traceback.
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                               dashboard_address=None, silence_logs=50)
    finally:
        signal.signal(signal.SIGINT, previous)
    return Client(cluster), cluster


class _Interruption:
    """Ctrl-C during the build, seen between two results (a KeyboardInterrupt raised at any
    bytecode can land in a finalizer or a library's handler and be lost: a CI run's build went on
    to the end after SIGINT). In the main thread only; elsewhere the caller's handling stands."""

    def __init__(self):
        self.signalled = False
        self._previous = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, _signum, _frame):
        self.signalled = True

    def check(self):
        if self.signalled:
            raise KeyboardInterrupt

    def __exit__(self, *_):
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
        return False


def stderr_progress(done, total, kept, rate):
    print(f"\rlibrary: {done}/{total} programs ({kept} kept from an earlier run), "
          f"{rate:.1f} programs/s", end="" if done < total else "\n", file=sys.stderr, flush=True)


def build_library(path, amplitudes, pulse_heights, durations, params=ModelParameters(),
                  intervals=100, options=SolverOptions(), scheduler=None, workers=2,
                  processes=True, progress=stderr_progress, client=None, coactivation_ends="rest"):
    """Compute the missing entries of the library at ``path`` (created if missing) on Dask:
    ``client`` if given, else the scheduler at ``scheduler``, else a LocalCluster of
    ``workers`` single-threaded workers (processes, or threads with ``processes=False``); every
    entry planned with ``coactivation_ends`` (a :class:`MovementRequest` boundary choice).
    Returns a :class:`BuildSummary`. Interrupted (KeyboardInterrupt), it keeps what finished."""
    path = Path(path)
    axes = checked_grid(amplitudes, pulse_heights, durations, params)
    ends = MovementRequest(params.theta_min, params.theta_min, 1.0, 1.0,
                           coactivation_ends).validated(params)
    coactivation_ends, end = ends.coactivation_ends, ends.end_coactivations(params)[1]
    if coactivation_ends != "rest" and end is not None and min(axes[1]) < end:
        raise InvalidInputError(
            f"coactivation_ends = {coactivation_ends!r} ends at c(t_f) = {end:g}, which a pulse "
            f"height below it cannot reach (eq. (7)); the smallest pulse height is {min(axes[1]):g}")
    if not path.parent.is_dir():
        raise InvalidInputError(f"--out {path}: the folder {path.parent} does not exist")
    exists = path.exists()
    if exists:
        _recover(path)
        done = _check_resumable(path, axes, params, intervals, options, coactivation_ends)
    else:
        done = np.zeros(tuple(len(a) for a in axes), dtype=bool)
    missing = [tuple(int(v) for v in index) for index in np.argwhere(~done)]
    total, kept = done.size, int(done.sum())
    start = time.perf_counter()
    computed = succeeded = 0
    if missing:
        own = client is None
        cluster = None
        if own:  # connect before creating the file: a wrong --scheduler leaves nothing behind
            client, cluster = _client(scheduler, workers, processes)
        if not exists:
            _create(path, axes, params, intervals, options, coactivation_ends)
        futures = []
        interrupted = _Interruption()
        try:
            from distributed import wait
            with interrupted, h5py.File(path, "r+", libver="latest") as f:
                f.swmr_mode = True  # the file on disk stays consistent between writes
                p0 = f["p0"][()]
                futures = [client.submit(solve_entry, axes[0][i], axes[1][j], axes[2][k], p0[i],
                                         params, intervals, options, coactivation_ends, pure=False)
                           for i, j, k in missing]
                where = {future.key: index for future, index in zip(futures, missing)}
                last = 0.0
                pending = set(futures)
                while pending:
                    interrupted.check()
                    try:
                        finished, pending = wait(pending, timeout=INTERRUPT_POLL,
                                                 return_when="FIRST_COMPLETED")
                    except TimeoutError:  # none finished meanwhile (Dask raises it)
                        continue
                    for future in finished:
                        interrupted.check()
                        result = future.result()
                        index = where[future.key]
                        result["status"] = result["status"].encode()[:48]
                        for name in ("success", "cost", "iterations", "status", "decision", "lam_x",
                                     "lam_g"):
                            f[name][index] = result[name]
                        f["done"][index] = True
                        f.flush()
                        computed += 1
                        succeeded += bool(result["success"])
                        now = time.perf_counter()
                        if progress and (now - last >= PROGRESS_PERIOD or computed == len(missing)):
                            progress(kept + computed, total, kept, computed / (now - start))
                            last = now
        finally:
            import logging
            for future in futures:
                future.cancel()
            if own:
                logging.getLogger("distributed").setLevel(logging.CRITICAL)  # a quiet stop
                client.close()
                if cluster is not None:
                    cluster.close()
    elif progress:
        progress(total, total, kept, 0.0)
    return BuildSummary(path, total, kept, computed, succeeded, time.perf_counter() - start)
