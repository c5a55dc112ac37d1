"""Evaluate one function over many samples on Dask, resumably, with progress: the engine of the
Monte Carlo over model parameters (:mod:`elbow_motor_program.reproduction.monte_carlo`), and of
any fit that evaluates a model at many parameter sets.

The store is a JSON-lines file: a header line (format, the run's ``config`` and the number of
samples), then one line per finished sample, ``{"index", "result", "wall_s", "worker"}``,
appended and flushed (and fsync'ed) as each arrives, in completion order. An interrupted run
(Ctrl-C, SIGTERM, a killed process) keeps every finished line; a line cut short by a kill is
dropped when the file is read again. Running the same run again computes only the missing
samples; a store of another ``config`` or sample count is refused. Dask as the library build:
a LocalCluster of ``workers`` single-threaded processes by default, or an existing scheduler.
"""

from dataclasses import dataclass
import json
import math
import os
from pathlib import Path
import sys
import time

from elbow_motor_program.cluster.library_build import _client
from elbow_motor_program.core.errors import InvalidInputError

FORMAT = "elbow_motor_program.samples"
FORMAT_VERSION = 1
#: Seconds between two progress lines on stderr.
PROGRESS_PERIOD = 5.0


@dataclass
class SamplingSummary:
    """One run: ``total`` samples, ``kept`` from an earlier run, ``computed`` now in ``wall_s``
    on ``workers`` workers; ``failed`` the computed samples whose task raised."""

    path: Path
    total: int
    kept: int
    computed: int
    failed: int
    wall_s: float
    workers: int

    @property
    def rate(self):
        """Samples computed per second of this run."""
        return self.computed / self.wall_s if self.wall_s > 0 else math.nan


def read_store(path):
    """(header, {index: record}) of a store; InvalidInputError if it is not one. A last line cut
    short (a run killed while writing) is ignored."""
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as error:
        raise InvalidInputError(f"{path}: cannot read it: {error.strerror}") from None
    records = {}
    header = None
    for number, line in enumerate(lines):
        try:
            item = json.loads(line)
        except json.JSONDecodeError:
            if number == len(lines) - 1:
                break  # cut short by a kill
            raise InvalidInputError(f"{path}: line {number + 1} is not JSON") from None
        if number == 0:
            header = item
            if not isinstance(item, dict) or item.get("format") != FORMAT:
                raise InvalidInputError(f"{path}: not a sample store of format {FORMAT}")
            continue
        records[int(item["index"])] = item
    if header is None:
        raise InvalidInputError(f"{path}: empty, not a sample store")
    return header, records


def _open_store(path, config, total):
    """The done indices of the store at ``path`` (created with its header if missing)."""
    header = {"format": FORMAT, "format_version": FORMAT_VERSION, "config": config,
              "samples": total, "created": time.strftime("%Y-%m-%dT%H:%M:%S%z")}
    if not path.exists():
        if not path.parent.is_dir():
            raise InvalidInputError(f"{path}: the folder {path.parent} does not exist")
        path.write_text(json.dumps(header, sort_keys=True) + "\n")
        return set()
    stored, records = read_store(path)
    if stored.get("format_version") != FORMAT_VERSION:
        raise InvalidInputError(f"cannot resume {path}: format version "
                                f"{stored.get('format_version')}, not {FORMAT_VERSION}")
    if stored.get("config") != json.loads(json.dumps(config)) or stored.get("samples") != total:
        raise InvalidInputError(
            f"cannot resume {path}: it holds another run ({stored.get('samples')} samples of "
            f"another configuration); use another --out or delete the file")
    text = path.read_text()
    if text and not text.endswith("\n"):  # a line cut short: drop it before appending
        path.write_text(text[:text.rfind("\n") + 1])
    return set(records)


def stderr_progress(done, total, kept, rate, failed):
    print(f"\rsamples: {done}/{total} ({kept} kept from an earlier run, {failed} failed), "
          f"{rate * 60:.1f} samples/min", end="" if done < total else "\n", file=sys.stderr,
          flush=True)


def _evaluate(task, sample):
    """In a worker: ``task(sample)`` timed; an exception becomes {"error": its sentence}."""
    from distributed import get_worker
    start = time.perf_counter()
    try:
        result = task(sample)
    except Exception as error:  # a sample whose model cannot be planned is a result too
        result = {"error": f"{type(error).__name__}: {error}"}
    try:
        worker = get_worker().name
    except ValueError:
        worker = ""
    return {"result": result, "wall_s": time.perf_counter() - start, "worker": str(worker)}


def run_samples(path, task, samples, config, client=None, scheduler=None, workers=2,
                processes=True, progress=stderr_progress):
    """Evaluate ``task(samples[i])`` (a picklable function returning JSON-able data) for every
    index not yet in the store at ``path``, on ``client``, the scheduler at ``scheduler`` or a
    LocalCluster of ``workers`` processes; ``config`` (JSON-able) identifies the run. Returns a
    :class:`SamplingSummary`; interrupted (KeyboardInterrupt), it keeps what finished."""
    path = Path(path)
    samples = list(samples)
    done = _open_store(path, config, len(samples))
    missing = [i for i in range(len(samples)) if i not in done]
    start = time.perf_counter()
    computed = failed = 0
    used = workers
    if missing:
        own = client is None
        cluster = None
        if own:
            client, cluster = _client(scheduler, workers, processes)
        used = sum(client.nthreads().values())
        futures = []
        try:
            from distributed import as_completed
            futures = [client.submit(_evaluate, task, samples[i], pure=False) for i in missing]
            where = {future.key: i for future, i in zip(futures, missing)}
            last = 0.0
            with path.open("a") as store:
                for future in as_completed(futures):
                    record = future.result()
                    record["index"] = where[future.key]
                    store.write(json.dumps(record, sort_keys=True) + "\n")
                    store.flush()
                    os.fsync(store.fileno())
                    computed += 1
                    failed += isinstance(record["result"], dict) and "error" in record["result"]
                    now = time.perf_counter()
                    if progress and (now - last >= PROGRESS_PERIOD or computed == len(missing)):
                        progress(len(done) + computed, len(samples), len(done),
                                 computed / (now - start), failed)
                        last = now
        finally:
            for future in futures:
                future.cancel()
            if own:
                client.close()
                if cluster is not None:
                    cluster.close()
    elif progress:
        progress(len(samples), len(samples), len(done), 0.0, 0)
    return SamplingSummary(path, len(samples), len(done), computed, failed,
                           time.perf_counter() - start, used)
