"""Shared fixtures: expensive simulations run once per session and are reused.

float64 is enabled by importing tether_jax; jax_numpy_rank_promotion='raise' catches
accidental broadcasting in the model code.
"""

import jax
import pytest

import tether_jax as tj

jax.config.update("jax_numpy_rank_promotion", "raise")

# Full-retrieval tests use the package defaults (SolverConfig()), the same settings as
# `tether-jax reproduce`, so the committed report can be checked against them; their
# accuracy against a tight reference is in benchmarks/results/solvers_fig2.json.
FULL_RUN = {}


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


@pytest.fixture(scope="session")
def fig3_result(paper):
    """Fig. 3: mixed strategy without transverse feedback; stops at C1 = 0 (~7 s)."""
    return tj.simulate(paper, tj.get_scenario("fig3"), **FULL_RUN)


@pytest.fixture(scope="session")
def fig4_result(paper):
    """Fig. 4: mixed strategy with transverse feedback (~12 s)."""
    return tj.simulate(paper, tj.get_scenario("fig4"), **FULL_RUN)


@pytest.fixture(scope="session")
def eq18_result(paper):
    """Thrusters alone with Eq. 18 from the start (~20 s)."""
    return tj.simulate(paper, tj.get_scenario("fig2-eq18"), **FULL_RUN)
