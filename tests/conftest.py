"""Shared fixtures: expensive simulations run once per session and are reused.

float64 is enabled by importing tether_jax; jax_numpy_rank_promotion='raise' catches
accidental broadcasting in the model code.

The suite runs on every core (pytest-xdist, `-n auto` in pyproject.toml) with one
compilation cache for all its processes (workers, CLI subprocesses, notebook kernels,
Dask workers), so a program compiled by one is loaded by the others.  Tests that share a
module-scoped fixture run on one worker (`XDIST_GROUPS`), so do those of the paper's
session-scoped retrievals (`PAPER_RUNS`: otherwise each worker simulates them), and the
longest files are scheduled first (`LONGEST_FIRST`) so that none of them is left running
alone at the end.
"""

import json
import os
import time
from pathlib import Path

import jax
import numpy as np
import pytest

import tether_jax as tj

jax.config.update("jax_numpy_rank_promotion", "raise")


# ---- comparisons that do not depend on pytest's or JAX's internals --------------------
# pytest.approx inspects its arguments with NumPy-protocol attributes that JAX arrays do
# not all implement, and which attributes it uses changes between pytest releases (9.2
# reads `expected.flat` and fails on a JAX array).  Every comparison goes through NumPy
# here: JAX arrays (also inside lists, tuples and dicts) become NumPy arrays, 0-d ones
# Python floats, before pytest sees them, on both sides of `==`.
_pytest_approx = pytest.approx


def _as_numpy(value):
    def conv(x):
        if isinstance(x, jax.Array):
            a = np.asarray(x)
            return a.item() if a.ndim == 0 else a
        return x

    return jax.tree.map(conv, value)


class _NumpyApprox:
    __array_ufunc__ = None  # NumPy defers `array == approx(...)` to __eq__ below
    __array_priority__ = 100

    def __init__(self, inner):
        self.inner = inner

    def __eq__(self, actual):
        return self.inner == _as_numpy(actual)

    def __ne__(self, actual):
        return not self == actual

    __hash__ = None

    def __repr__(self):
        return repr(self.inner)


def _approx(expected, *args, **kwargs):
    return _NumpyApprox(_pytest_approx(_as_numpy(expected), *args, **kwargs))


pytest.approx = _approx

# tests that must share one worker: (file, fixture or None for the whole file) -> group
XDIST_GROUPS = {
    ("test_sweep_cluster.py", None): "dask-cluster",  # one local cluster, tests in order
    ("test_tuning.py", "short_case"): "tuning-short-case",  # one gradient program
    ("test_stiff.py", "fig4_qs"): "quasi-static-fig4",
    ("test_assumed_modes.py", "short_sweep"): "assumed-modes-short-sweep",
}
# the files whose tests take longest (minutes: compiling gradients, whole notebooks):
# started first on the free workers
LONGEST_FIRST = (
    "test_tuning.py",
    "test_notebooks.py",
    "test_stiff.py",
    "test_assumed_modes.py",
    "test_sweep.py",
    "test_sweep_cluster.py",
    "test_mixed.py",
    "test_fig2.py",
)


# the session fixtures below: each is computed once per worker, so their tests (in several
# files) share one worker unless a group above already places them
PAPER_RUNS = {"fig2_result", "fig2_summary", "fig3_result", "fig4_result", "eq18_result"}


def pytest_collection_modifyitems(config, items):
    for item in items:
        name = item.path.name
        grouped = False
        for (file, fixture), group in XDIST_GROUPS.items():
            if name == file and (fixture is None or fixture in item.fixturenames):
                item.add_marker(pytest.mark.xdist_group(group))
                grouped = True
        if not grouped and PAPER_RUNS & set(item.fixturenames):
            item.add_marker(pytest.mark.xdist_group("paper-runs"))
    rank = {f: i for i, f in enumerate(LONGEST_FIRST)}
    items.sort(key=lambda it: rank.get(it.path.name, len(rank)))  # stable within a file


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


# ---- where the suite's time goes (opt-in) -----------------------------------------------
# TETHER_JAX_TEST_TIMINGS=FOLDER writes, per test process, a JSON line per test with the
# seconds of JAX's trace, lowering and compile events during it (compile includes loading
# from the persistent cache; a nested jit's trace is also counted in its enclosing one, so
# the trace seconds can exceed the wall time).  Only this process's JAX work: notebook
# kernels and CLI subprocesses show as wall time.
_TIMINGS = os.environ.get("TETHER_JAX_TEST_TIMINGS")
_compile_seconds: dict = {}


def _record_jax_event(event, duration, **_):
    _compile_seconds[event] = _compile_seconds.get(event, 0.0) + duration


if _TIMINGS:
    jax.monitoring.register_event_duration_secs_listener(_record_jax_event)

    @pytest.hookimpl(hookwrapper=True)
    def pytest_runtest_protocol(item, nextitem):
        _compile_seconds.clear()
        start = time.perf_counter()
        yield
        row = {
            "test": item.nodeid,
            "wall_s": time.perf_counter() - start,
            **{k.rsplit("/", 1)[-1]: v for k, v in _compile_seconds.items()},
        }
        worker = os.environ.get("PYTEST_XDIST_WORKER", "main")
        Path(_TIMINGS).mkdir(parents=True, exist_ok=True)
        with open(Path(_TIMINGS) / f"{worker}.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")
