"""The shipped conformance suite (swarm.conformance), run over every registered algorithm."""

import pytest

from swarm import algorithms, conformance, generate, generate_mt


@pytest.mark.parametrize("algorithm", algorithms.names())
def test_conformance(algorithm):
    try:
        algorithms.get(algorithm)
    except ModuleNotFoundError as exc:
        pytest.fail(f"registered algorithm {algorithm!r} cannot be imported: {exc}")
    assert conformance.run_all(algorithm) > 0


def _more_worlds(variant: str) -> list:
    """Seeds 3-14 of the default worlds (the default run uses 0-2), and bigger worlds."""
    worlds = conformance.conformance_worlds(variant, seeds=range(3, 15))
    for seed in range(3):
        for graph in ("complete", "ring", "disk"):
            worlds.append(generate(15, 15, seed=seed, graph=graph) if variant == "st"
                          else generate_mt(8, seed=seed, graph=graph))
    return worlds


@pytest.mark.heavy
@pytest.mark.parametrize("algorithm", algorithms.names())
def test_conformance_over_more_and_bigger_worlds(algorithm):
    alg = algorithms.get(algorithm)
    worlds = [w for v in alg.variants for w in _more_worlds(v)
              if alg.heterogeneous or not w.is_heterogeneous]
    assert any(w.is_heterogeneous for w in worlds) == alg.heterogeneous
    assert conformance.run_all(algorithm, worlds) == len(worlds) * len(conformance.ALL_CHECKS)
