"""Process-wide settings (tether_jax/_runtime.py): the persistent compilation cache and
programs free of host callbacks (which JAX never writes to that cache)."""

import os
import re
from pathlib import Path

import equinox as eqx
import pytest

import tether_jax as tj
from tether_jax import _runtime
from tether_jax.solve import SolverConfig, float_leaves_as_arrays, solve

CALLBACK = re.compile(r"callback", re.IGNORECASE)


def test_cache_folder_from_the_environment(tmp_path):
    assert _runtime.cache_dir_from_env({"HOME": "/home/u"}) == Path("/home/u/.cache/tether_jax/jax")
    assert _runtime.cache_dir_from_env({"XDG_CACHE_HOME": "/c"}) == Path("/c/tether_jax/jax")
    env = {_runtime.CACHE_ENV: str(tmp_path / "x")}
    assert _runtime.cache_dir_from_env(env) == tmp_path / "x"
    for off in ("off", "OFF", "0", "false", "none", ""):
        assert _runtime.cache_dir_from_env({_runtime.CACHE_ENV: off}) is None


def test_equinox_error_mode_defaults_to_nan_and_respects_the_user():
    import types

    errors = types.SimpleNamespace(EQX_ON_ERROR="raise")  # equinox imported first
    env = {}
    _runtime.set_equinox_error_mode(env, {"equinox._errors": errors})
    assert env["EQX_ON_ERROR"] == "nan" and errors.EQX_ON_ERROR == "nan"
    env, errors.EQX_ON_ERROR = {"EQX_ON_ERROR": "raise"}, "raise"  # the user's choice
    _runtime.set_equinox_error_mode(env, {"equinox._errors": errors})
    assert env["EQX_ON_ERROR"] == "raise" and errors.EQX_ON_ERROR == "raise"


def test_import_order_does_not_matter_for_the_error_mode():
    """A script sorted by isort imports equinox before tether_jax: the programs must still
    be free of host callbacks (equinox's mode is set after its import too)."""
    import subprocess
    import sys

    code = "import equinox, equinox._errors as e, tether_jax; print(e.EQX_ON_ERROR)"
    env = {k: v for k, v in os.environ.items() if k != "EQX_ON_ERROR"}
    env["TETHER_JAX_CACHE_DIR"] = "off"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "nan" and "Warning" not in r.stderr


def test_every_program_is_cached_unless_the_user_set_jax_s_threshold(tmp_path):
    """The cache keeps programs however quickly they compiled (`MIN_COMPILE_TIME_S` = 0:
    eager code compiles thousands of one-primitive programs in milliseconds each); a
    threshold the user gave JAX in the environment is left alone."""
    import subprocess
    import sys

    code = "import jax, tether_jax; print(jax.config.jax_persistent_cache_min_compile_time_secs)"
    env = {k: v for k, v in os.environ.items() if k != _runtime.MIN_COMPILE_ENV}
    env["TETHER_JAX_CACHE_DIR"] = str(tmp_path / "cache")
    seen = []
    for user in (None, "2.5"):
        if user is not None:
            env[_runtime.MIN_COMPILE_ENV] = user
        r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
        assert r.returncode == 0, r.stderr
        seen.append(float(r.stdout.strip()))
    assert seen == [_runtime.MIN_COMPILE_TIME_S, 2.5] and _runtime.MIN_COMPILE_TIME_S == 0.0


@pytest.mark.parametrize("name, longitudinal", [("fig4", "full"), ("fig2", "quasi_static")])
def test_compiled_solves_carry_no_host_callbacks(name, longitudinal):
    """A program with a host callback is never written to JAX's persistent cache (any
    JAX version, jax/_src/compiler.py `_cache_write`); the package's programs must
    have none, batched or not.  (Lowering only: nothing is compiled or run.)"""
    if os.environ.get("EQX_ON_ERROR", "nan") != "nan":
        pytest.skip("EQX_ON_ERROR set by the user: equinox's checks are callbacks then")
    options = tj.ModelOptions(longitudinal=longitudinal)
    args = float_leaves_as_arrays(
        tj.paper_params(), tj.get_scenario(name, options=options), SolverConfig()
    )
    single = eqx.filter_jit(solve).lower(*args).as_text()
    assert not CALLBACK.findall(single)
    batch = tj.stack([args[0], args[0]])
    vmapped = eqx.filter_jit(eqx.filter_vmap(solve, in_axes=(0, None, None)))
    assert not CALLBACK.findall(vmapped.lower(batch, *args[1:]).as_text())


def test_the_solves_of_this_session_are_in_the_persistent_cache(fig4_result):
    """The cache folder in use holds the segment program `simulate` ran (written at its
    first compile in this or an earlier session)."""
    folder = tj.compilation_cache_dir()
    if folder is None:
        pytest.skip("compilation cache turned off (TETHER_JAX_CACHE_DIR=off)")
    assert int(fig4_result.status) == tj.Status.REACHED_FINAL_LENGTH
    names = [p.name for p in folder.iterdir()]
    assert any(n.startswith("jit__run_segment") for n in names), sorted(names)[:20]


@pytest.mark.parametrize(
    "name, longitudinal, module, inner",
    [
        ("fig4", "full", "_full", "_solve_qdd"),
        ("fig2", "quasi_static", "_quasi_static", "_solve_slow"),
    ],
)
def test_the_model_is_traced_once_per_program(monkeypatch, name, longitudinal, module, inner):
    """The solver's stages, error estimate, monitors, events and output grid evaluate the
    model 9 to 18 times per program; `model._traced.traced_once` traces it once and
    inlines the jaxpr (tracing took most of a warm `simulate`: docs/performance.md,
    "Tracing").  Counted by the acceleration solve's Python calls while one solve is
    traced (the quasi-static Fig. 2 solve has two phases: the full model, then the
    reduced one: 9 and 21 traces without `traced_once`)."""
    import importlib

    import jax

    from tether_jax.model import _full

    counts = {}

    def counting(mod, fn_name):
        real = getattr(mod, fn_name)

        def f(*a, **k):
            counts[fn_name] = counts.get(fn_name, 0) + 1
            return real(*a, **k)

        monkeypatch.setattr(mod, fn_name, f)

    counting(importlib.import_module(f"tether_jax.model.{module}"), inner)
    if module != "_full":
        counting(_full, "_solve_qdd")
    jax.clear_caches()  # no trace of an earlier test reused
    options = tj.ModelOptions(longitudinal=longitudinal)
    args = float_leaves_as_arrays(
        tj.paper_params(), tj.get_scenario(name, options=options), SolverConfig()
    )
    eqx.filter_make_jaxpr(solve)(*args)
    # quasi-static: one more slow solve in the hand-over's initial-state reduction (21
    # without traced_once)
    expected = {inner: 1} if module == "_full" else {inner: 2, "_solve_qdd": 1}
    assert counts == expected
