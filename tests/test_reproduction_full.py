"""The full reproduction (``make reproduce``): recomputed and compared with the committed report.

Behind the ``full`` marker (about 2-4 min on 2 cores); ``make reproduce`` runs it after
regenerating docs/reproduction.md.
"""

from pathlib import Path

import pytest

from elbow_motor_program.cluster.sampling import read_store
from elbow_motor_program.reproduction import report, reproduce

COMMITTED = Path(__file__).resolve().parent.parent / "docs" / "reproduction.md"


def _without_timing(text):
    """The report without its run line (wall times differ from run to run)."""
    return [line for line in text.splitlines() if not line.startswith("**")]


#: The stored Monte Carlo the committed report quotes (make montecarlo).
MONTE_CARLO = COMMITTED.parent / "monte_carlo.jsonl"


@pytest.mark.full
def test_the_committed_report_is_what_the_full_set_computes(tmp_path):
    store = read_store(MONTE_CARLO) if MONTE_CARLO.exists() else None
    results, found, _ = reproduce.reproduce(tmp_path, reproduce.Settings(), monte_carlo=store)
    fresh = (tmp_path / "reproduction.md").read_text()
    committed = COMMITTED.read_text()
    assert report.read_verdicts(committed) == {c.key: c.verdict for c in found}
    assert _without_timing(fresh) == _without_timing(committed), "run make reproduce"
    assert reproduce.verification_summary(results).ok
    assert len(results.study) == len(reproduce.Settings().variants)
