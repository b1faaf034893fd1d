"""The shipped conformance suite (swarm.conformance), run over every registered algorithm."""

import pytest

from swarm import algorithms, conformance


@pytest.mark.parametrize("algorithm", algorithms.names())
def test_conformance(algorithm):
    try:
        algorithms.get(algorithm)
    except ModuleNotFoundError as exc:
        pytest.fail(f"registered algorithm {algorithm!r} cannot be imported: {exc}")
    assert conformance.run_all(algorithm) > 0
