"""The Monte Carlo over the open parameters: the resumable Dask sampling engine (a real
in-process LocalCluster) and the reading of a store into verdict robustness."""

import json

import pytest

from elbow_motor_program import InvalidInputError, ModelParameters
from elbow_motor_program.cluster.sampling import read_store, run_samples
from elbow_motor_program.reproduction import monte_carlo, survival


def _square(sample):
    if sample < 0:
        raise ValueError(f"negative sample {sample}")
    return {"square": sample * sample}


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=False, dashboard_address=None,
                      silence_logs=50) as cluster, Client(cluster) as client:
        yield client


def test_a_run_stores_every_sample_and_resumes_only_the_missing(client, tmp_path):
    path = tmp_path / "store.jsonl"
    samples = [1, 2, 3, -4]
    summary = run_samples(path, _square, samples, {"run": 1}, client=client, progress=None)
    assert (summary.total, summary.kept, summary.computed, summary.failed) == (4, 0, 4, 1)
    header, records = read_store(path)
    assert header["samples"] == 4 and header["config"] == {"run": 1}
    assert {i: r["result"].get("square") for i, r in records.items()} == {0: 1, 1: 4, 2: 9, 3: None}
    assert "negative sample -4" in records[3]["result"]["error"]
    # A run killed while writing: two records lost, the next one cut short.
    lines = path.read_text().splitlines()
    path.write_text("\n".join(lines[:3]) + "\n" + lines[3][:10])
    summary = run_samples(path, _square, samples, {"run": 1}, client=client, progress=None)
    assert (summary.kept, summary.computed) == (2, 2)
    _, records = read_store(path)
    assert sorted(records) == [0, 1, 2, 3]
    assert all(json.loads(line) for line in path.read_text().splitlines())


def test_a_store_of_another_run_is_refused(client, tmp_path):
    path = tmp_path / "store.jsonl"
    run_samples(path, _square, [1], {"run": 1}, client=client, progress=None)
    with pytest.raises(InvalidInputError, match="cannot resume .* another run"):
        run_samples(path, _square, [1], {"run": 2}, client=client, progress=None)
    with pytest.raises(InvalidInputError, match="not a sample store"):
        (tmp_path / "other.jsonl").write_text('{"format": "something else"}\n')
        read_store(tmp_path / "other.jsonl")


def test_the_draw_is_the_nominal_point_then_a_seeded_hypercube():
    draws = monte_carlo.draw(16)
    assert len(draws) == 17
    assert ModelParameters().replace(**draws[0]) == ModelParameters()
    for sample in draws[1:]:
        for name, low, high in monte_carlo.PARAMETERS:
            assert low <= sample[name] <= high
        ModelParameters().replace(**sample)  # every sample is a valid parameter set
    assert draws == monte_carlo.draw(16) and draws != monte_carlo.draw(16, seed=1)
    b = sorted(sample["b_f"] for sample in draws[1:])
    assert b[0] < -0.5 and b[-1] > 0.5, "a Latin hypercube fills each range"


def test_survival_counts_the_samples_that_agree_with_the_nominal_verdict():
    keys = [["Fig. 2", "A."], ["Fig. 5", "B."]]
    digest = survival.claims_digest(keys)

    def record(codes, **extra):
        return {"result": {"codes": codes, "claims_digest": digest, **extra}, "wall_s": 10.0}
    records = {0: record("CN", claims=keys), 1: record("CN"), 2: record("CP"), 3: record("-N"),
               4: {"result": {"error": "InvalidInputError: infeasible"}, "wall_s": 1.0}}
    tally, nominal, failed, walls = survival.summarise(records)
    assert nominal == {("Fig. 2", "A."): "confirmed", ("Fig. 5", "B."): "not confirmed"}
    assert failed == [(4, "InvalidInputError: infeasible")] and walls == [10.0] * 4
    assert survival.survival(tally, nominal) == {("Fig. 2", "A."): 0.75,
                                                    ("Fig. 5", "B."): 0.75}
