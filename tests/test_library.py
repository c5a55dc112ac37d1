"""Program libraries: the Dask build (tiny grids, real LocalClusters), resume after an
interruption, the symmetries against direct solves, refusal of bad files."""

import math
import os
from pathlib import Path
import shutil
import signal
import subprocess
import sys

import h5py
import numpy as np
import pytest

from elbow_motor_program import InvalidInputError, ModelParameters, MovementRequest
from elbow_motor_program.core.planning.library import MODEL_VERSION, ProgramLibrary, mirror_symmetric
from elbow_motor_program.cluster.library_build import build_library

D = math.radians
REPO = Path(__file__).resolve().parents[1]
AMPLITUDES = (D(20), D(36))
PULSE_HEIGHTS = (1.0,)
DURATIONS = (0.25, 0.3)
#: A shifted or mirrored entry against a direct cold solve of the same movement: both are the
#: same IPOPT iterations up to round-off (the guess shifts with P0), converged to tol 1e-8 on
#: the scaled objective; measured differences 3e-6 relative in J and 2e-9 rad in theta.
J_RTOL = 1e-5
THETA_ATOL = 1e-6  # rad
#: A solve warm-started from the nearest entry takes fewer iterations than a cold one (measured
#: 8 against 19 for a neighbour 6 deg and 10 ms away).
NEIGHBOUR = MovementRequest(D(100), D(70), 1.0, 0.26)


@pytest.fixture(scope="module")
def library_file(tmp_path_factory):
    """A 2 x 1 x 2 library built on an in-process LocalCluster of 2 workers."""
    from distributed import Client, LocalCluster
    path = tmp_path_factory.mktemp("library") / "tiny.h5"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        summary = build_library(path, AMPLITUDES, PULSE_HEIGHTS, DURATIONS, client=client,
                                progress=None)
    assert (summary.computed, summary.succeeded, summary.kept) == (4, 4, 0)
    return path


def test_file_holds_inputs_parameters_and_versions(library_file):
    with h5py.File(library_file, "r") as f:
        np.testing.assert_allclose(f["amplitudes"][()], AMPLITUDES)
        np.testing.assert_allclose(f["durations"][()], DURATIONS)
        assert f["done"][()].all() and f["success"][()].all()
        assert f.attrs["model_version"] == MODEL_VERSION
        assert '"casadi"' in f.attrs["versions"] and '"dask"' in f.attrs["versions"]
        assert f.attrs["parameters_digest"] == ModelParameters().digest()
        assert f.attrs["intervals"] == 100


def test_resumed_build_recomputes_nothing(library_file):
    lines = []
    summary = build_library(library_file, AMPLITUDES, PULSE_HEIGHTS, DURATIONS,
                            progress=lambda *values: lines.append(values))
    assert (summary.computed, summary.kept, summary.total) == (0, 4, 4)


@pytest.mark.parametrize("p0, pf", [(D(30), D(66)), (D(120), D(84))], ids=["shifted", "mirrored"])
def test_library_answer_reproduces_a_direct_solve(library_file, planner, p0, pf):
    library = ProgramLibrary(library_file)
    request = MovementRequest(p0, pf, 1.0, 0.25)
    answer = library.answer(request.validated(library.params))
    assert answer.kind == "library" and answer.mirrored == (pf < p0)
    direct = planner.plan(request)
    assert answer.program.success and direct.success
    assert answer.program.cost == pytest.approx(direct.cost, rel=J_RTOL)
    np.testing.assert_allclose(answer.program.theta, direct.theta, atol=THETA_ATOL)
    assert answer.program.theta[0] == p0 and answer.program.theta[-1] == pf
    assert "from the program library" in answer.program.message


def test_nearest_entry_is_a_better_warm_start(library_file, planner):
    library = ProgramLibrary(library_file)
    answer = library.answer(NEIGHBOUR.validated(library.params))
    assert answer.kind == "library_warm_start" and answer.mirrored
    warm = planner.plan(NEIGHBOUR, warm_start=answer.warm_start)
    cold = planner.plan(NEIGHBOUR)
    assert warm.success and warm.solver.iterations < cold.solver.iterations
    assert warm.cost == pytest.approx(cold.cost, rel=J_RTOL)


def test_no_mirror_without_symmetric_muscles(tmp_path):
    params = ModelParameters(r_f=1.2)
    assert not mirror_symmetric(params) and mirror_symmetric(ModelParameters())
    path = tmp_path / "asymmetric.h5"
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        build_library(path, [D(36)], [1.0], [0.25], params, client=client, progress=None)
    library = ProgramLibrary(path, params)
    assert library.answer(MovementRequest(D(116), D(80), 1.0, 0.25).validated(params)) is None
    assert library.answer(MovementRequest(D(40), D(76), 1.0, 0.25).validated(params)).kind == "library"


def test_a_library_of_a_boundary_preset_answers_only_its_own_requests(tmp_path, planner):
    path = tmp_path / "relaxed.h5"
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        build_library(path, [D(36)], [1.0], [0.25], client=client, progress=None,
                      coactivation_ends="relaxed_start")
        with pytest.raises(InvalidInputError, match="built with coactivation_ends = 'relaxed_start'"):
            build_library(path, [D(36)], [1.0], [0.25], client=client, progress=None)
        with pytest.raises(InvalidInputError, match="a pulse height below it cannot reach"):
            build_library(tmp_path / "low.h5", [D(36)], [0.1], [0.25], client=client,
                          progress=None, coactivation_ends="relaxed_start")
    library = ProgramLibrary(path)
    assert library.coactivation_ends == "relaxed_start"
    request = MovementRequest(D(30), D(66), 1.0, 0.25, "relaxed_start").validated(ModelParameters())
    answer = library.answer(request)
    direct = planner.plan(request)
    assert answer.kind == "library" and answer.program.success
    assert answer.program.c[0] == 0.0 and answer.program.c[-1] == pytest.approx(0.15)
    assert answer.program.cost == pytest.approx(direct.cost, rel=J_RTOL)
    np.testing.assert_allclose(answer.program.theta, direct.theta, atol=THETA_ATOL)
    assert library.answer(MovementRequest(D(30), D(66), 1.0, 0.25).validated(ModelParameters())) is None


def _copy_with(library_file, tmp_path, name, change):
    path = tmp_path / name
    shutil.copy(library_file, path)
    with h5py.File(path, "r+") as f:
        change(f)
    return path


def test_bad_files_are_refused_with_a_sentence(library_file, tmp_path):
    with pytest.raises(InvalidInputError, match="does not exist"):
        ProgramLibrary(tmp_path / "missing.h5")
    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(library_file.read_bytes()[:len(library_file.read_bytes()) // 2])
    with pytest.raises(InvalidInputError, match="not a complete library file"):
        ProgramLibrary(truncated)
    other_model = _copy_with(library_file, tmp_path, "model.h5",
                             lambda f: f.attrs.modify("model_version", "0123456789abcdef"))
    with pytest.raises(InvalidInputError, match="model version 0123456789abcdef"):
        ProgramLibrary(other_model)
    with pytest.raises(InvalidInputError, match=r"other model parameters: c_rest = 0.1 \(in force: 0.2\)"):
        ProgramLibrary(library_file, ModelParameters(c_rest=0.2))
    with pytest.raises(InvalidInputError, match="built on 100 intervals, the planner uses 50"):
        ProgramLibrary(library_file, intervals=50)
    nothing = _copy_with(library_file, tmp_path, "empty.h5", lambda f: f["done"].write_direct(
        np.zeros(f["done"].shape, dtype=bool)))
    with pytest.raises(InvalidInputError, match="none of its 4 entries"):
        ProgramLibrary(nothing)


def _cli(*arguments):
    environment = dict(os.environ, PYTHONPATH=f"{REPO}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return subprocess.Popen([sys.executable, "-m", "elbow_motor_program.apps.cli", *arguments],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=environment,
                            cwd=REPO)


def _read_until(stream, marker, limit=100_000):
    """Read ``stream`` (blocking) until ``marker`` appears; the text read."""
    text = b""
    while marker not in text and len(text) < limit:
        byte = stream.read(1)
        if not byte:
            break
        text += byte
    return text.decode()


def test_interrupted_build_resumes_without_recomputing(tmp_path):
    path = tmp_path / "interrupted.h5"
    # 12 programs (about 10 s at 1.2 programs/s): the signal still comes during the build when
    # the test's own process is slow to read the first progress line (with 6, a CI run's build
    # had finished before it)
    grid = ["--amplitudes", "20", "30", "36", "--pulse-heights", "1", "--durations", "0.25",
            "0.3", "0.35", "0.4", "--out", str(path), "--workers", "1"]
    process = _cli("library", "build", *grid)
    try:
        seen = _read_until(process.stderr, b" programs (0 kept")  # the first finished entry
        assert "library: " in seen, seen
        process.send_signal(signal.SIGINT)
        _, error = process.communicate(timeout=60)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, error.decode()
    assert "run the same command to compute the rest" in error.decode()
    with h5py.File(path, "r") as f:
        kept = int(f["done"][()].sum())
    assert 1 <= kept < 12
    resumed = _cli("library", "build", *grid)
    output, error = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, error.decode()
    assert f"{12 - kept} programs computed" in output.decode()
    assert f"{kept} kept from an earlier run" in output.decode()
    library = ProgramLibrary(path)
    assert library.size == (12, 12)


def test_reproduction_runner_on_a_dask_client(planner):
    """The reproduction's ParallelRunner on the library's engine: same interface, same results."""
    from distributed import Client, LocalCluster
    from elbow_motor_program.core.planning.scaling import REFERENCE
    from elbow_motor_program.reproduction import analysis
    durations = [0.22, 0.25, 0.3, 0.35]
    serial = analysis.sweep(planner, REFERENCE, "duration", durations, verify=False)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        with analysis.ParallelRunner(client=client) as runner:
            assert runner.workers == 2
            parallel = runner.sweep(REFERENCE, "duration", durations, verify=False)
            assert runner.solves == len(durations)
    assert [p.request.duration for p in parallel] == durations
    assert [p.solver.warm_started for p in parallel] == [False, True, False, True]
    np.testing.assert_allclose([p.cost for p in parallel], [p.cost for p in serial], rtol=1e-6)


def test_build_on_an_existing_scheduler(tmp_path):
    """--scheduler ADDRESS: the build connects to a running cluster instead of starting one."""
    from distributed import LocalCluster
    path = tmp_path / "scheduler.h5"
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp",
                      dashboard_address=None, silence_logs=50) as cluster:
        summary = build_library(path, [D(30)], [1.0], [0.3], scheduler=cluster.scheduler_address,
                                progress=None)
    assert (summary.computed, summary.succeeded) == (1, 1)
    assert ProgramLibrary(path).size == (1, 1)


def test_killed_build_resumes_without_recomputing(tmp_path):
    """SIGKILL, no clean-up at all: the SWMR file keeps every flushed entry; the node refuses
    the half-written file with a sentence, and the same command completes it."""
    path = tmp_path / "killed.h5"
    grid = ["--amplitudes", "20", "36", "--pulse-heights", "1", "--durations", "0.25", "0.3",
            "--out", str(path), "--workers", "1"]
    process = _cli("library", "build", *grid)
    try:
        seen = _read_until(process.stderr, b" programs (0 kept")
        assert "library: " in seen, seen
        process.kill()
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    with pytest.raises(InvalidInputError, match="its build was interrupted while writing"):
        ProgramLibrary(path)  # killed while the file was open for writing
    resumed = _cli("library", "build", *grid)
    output, error = resumed.communicate(timeout=120)
    assert resumed.returncode == 0, error.decode()
    kept = int(output.decode().split(" kept from an earlier run")[0].rsplit(", ", 1)[-1])
    assert 1 <= kept < 4
    assert f"{4 - kept} programs computed" in output.decode()
    assert ProgramLibrary(path).size == (4, 4)
