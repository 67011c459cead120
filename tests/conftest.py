"""Shared fixtures: expensive simulations run once per session and are reused.

float64 is enabled by importing tether_jax; jax_numpy_rank_promotion='raise' catches
accidental broadcasting in the model code.
"""

import jax
import pytest

import tether_jax as tj

jax.config.update("jax_numpy_rank_promotion", "raise")

# Tolerances used by every full-retrieval test (see benchmarks/results/solvers_fig2.json
# for their accuracy against a tight reference).
FULL_RUN = dict(rtol=1e-6, atol=1e-8)


@pytest.fixture(scope="session")
def paper():
    return tj.paper_params()


@pytest.fixture(scope="session")
def fig2_result(paper):
    """The paper's Fig. 2 retrieval, 100 km -> 250 m (about 25 s)."""
    return tj.simulate(paper, tj.get_scenario("fig2"), **FULL_RUN)


@pytest.fixture(scope="session")
def fig2_summary(fig2_result):
    return tj.summary_to_json(fig2_result)
