"""Programs kept as exported StableHLO across processes (`tether_jax.solve._exported`):
a second process loads the program without tracing it and gets the same bits; anything
that cannot be exported or loaded falls back to the traced program; the switch turns it
off.  (The real solves: `test_simulation.py`'s segment test compares the exported
segment program with the traced one bit for bit.)"""

import json
import os
import pickle
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from tether_jax.solve import _exported
from tether_jax.solve._exported import exported_jit

SCRIPT = textwrap.dedent(
    """
    import json, sys
    import jax.numpy as jnp
    from tether_jax.solve._exported import exported_jit

    traces = []

    def program(x, n, flag):
        traces.append(1)
        y = jnp.linalg.solve(x + n * jnp.eye(3), jnp.arange(3.0))  # LAPACK on CPU
        return {"y": y, "n": n, "flag": flag, "z": (jnp.sum(x), None)}

    f = exported_jit(program)
    out = f(jnp.arange(9.0).reshape(3, 3), 4, "a")
    again = f(jnp.ones((3, 3)), 4, "a")  # same signature: no new trace
    other = f(jnp.ones((3, 3)), 5, "a")  # another static value: its own program
    print(json.dumps({
        "traces": len(traces),
        "y": [repr(v) for v in out["y"].tolist()],
        "again": [repr(v) for v in again["y"].tolist()],
        "other": [repr(v) for v in other["y"].tolist()],
        "n": out["n"], "flag": out["flag"], "z": repr(float(out["z"][0])),
        "none": out["z"][1] is None,
    }))
    """
)


def _run(tmp_path, **env):
    script = tmp_path / "script.py"
    script.write_text(SCRIPT)
    full = {k: v for k, v in os.environ.items() if k != _exported.EXPORTS_ENV}
    full.update({"TETHER_JAX_CACHE_DIR": str(tmp_path / "cache"), **env})
    r = subprocess.run(
        [sys.executable, str(script)], capture_output=True, text=True, env=full, timeout=300
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_the_program_without_tracing_it(tmp_path):
    first = _run(tmp_path)
    files = sorted(p.name for p in (tmp_path / "cache" / _exported.FOLDER).iterdir())
    assert len(files) == 2 and all(f.startswith("program-") for f in files), files
    second = _run(tmp_path)
    assert first["traces"] == 2  # one per static value of n
    assert second["traces"] == 0  # loaded: nothing traced
    assert second == {**first, "traces": 0}  # the same bits (reprs of the floats)
    assert first["n"] == 4 and first["flag"] == "a" and first["none"]
    # and the traced program's numbers
    x = np.arange(9.0).reshape(3, 3) + 4 * np.eye(3)
    np.testing.assert_allclose([float(v) for v in first["y"]], np.linalg.solve(x, np.arange(3.0)))


def test_the_switch_turns_it_off(tmp_path):
    out = _run(tmp_path, **{_exported.EXPORTS_ENV: "off"})
    assert out["traces"] == 2
    assert not (tmp_path / "cache" / _exported.FOLDER).exists()
    out = _run(tmp_path, TETHER_JAX_CACHE_DIR="off")  # with the compilation cache
    assert out["traces"] == 2


@pytest.fixture
def folder(tmp_path, monkeypatch):
    monkeypatch.setattr(_exported, "exports_folder", lambda: tmp_path)
    return tmp_path


def test_a_static_value_that_cannot_be_pickled_falls_back_to_the_traced_program(folder):
    def program(x, fn):
        return fn(x)

    f = exported_jit(program)
    y = f(jnp.arange(3.0), lambda v: 2 * v)  # a local lambda: no key
    np.testing.assert_array_equal(np.asarray(y), [0.0, 2.0, 4.0])
    assert list(f.exported_programs.values()) == [False]
    assert not list(folder.iterdir())


def test_a_corrupt_file_is_exported_again(folder):
    def program(x):
        return jnp.cos(x)

    exported_jit(program)(jnp.zeros(2))
    (path,) = folder.iterdir()
    path.write_bytes(b"not a pickle")
    f = exported_jit(program)  # a new wrapper: nothing in its memory
    np.testing.assert_array_equal(np.asarray(f(jnp.zeros(2))), [1.0, 1.0])
    body = pickle.loads(path.read_bytes())
    assert body["format"] == _exported.FORMAT


def test_the_key_does_not_depend_on_object_identity():
    """Equal values pickle to equal key bytes whether or not they are one object (a
    string loaded from a file against the same literal): seen as a second export of
    `simulate`'s segment program in the second process."""
    a = "".join(["fu", "ll"])
    assert a == "full" and id(a) != id("full")  # equal, not one object
    assert _exported._canonical_bytes((a, "full")) == _exported._canonical_bytes(("full", "full"))


def test_a_closure_is_refused():
    """Its captured values would not be in the key: two closures over different values
    would share one program."""
    scale = 2.0

    def program(x):
        return scale * x

    with pytest.raises(TypeError, match="closes over"):
        exported_jit(program)


def test_the_folder_keeps_the_most_recently_used_programs(tmp_path):
    for i, age in enumerate((300, 100, 200)):  # seconds ago
        p = tmp_path / f"p{i}.pkl"
        p.write_bytes(b"x" * 1000)
        t = p.stat().st_mtime - age
        os.utime(p, (t, t))
    _exported._prune(tmp_path, limit=2500)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p1.pkl", "p2.pkl"]  # p0 oldest


def test_a_program_with_a_host_callback_runs_traced_without_a_warning(folder, recwarn):
    """jax.export refuses host callbacks (equinox's checks under EQX_ON_ERROR=raise): the
    program is traced in every process, as the persistent cache would not keep it
    either; the user chose that mode, so no warning."""

    def program(x):
        return jax.pure_callback(lambda v: v * 2, jax.ShapeDtypeStruct(x.shape, x.dtype), x)

    f = exported_jit(program)
    np.testing.assert_array_equal(np.asarray(f(jnp.arange(2.0))), [0.0, 2.0])
    assert list(f.exported_programs.values()) == [False]
    assert not list(folder.iterdir()) and not recwarn.list


def test_an_edited_script_exports_its_program_again(tmp_path):
    """A function from outside the package is keyed on the file that defines it too: an
    edit gives a new program, not the stale one."""
    first = _run(tmp_path)
    script = tmp_path / "script.py"
    edited = SCRIPT.replace("jnp.arange(3.0))  # LAPACK", "2 * jnp.arange(3.0))  # LAPACK")
    assert edited != SCRIPT
    script.write_text(edited)
    full = {k: v for k, v in os.environ.items() if k != _exported.EXPORTS_ENV}
    full["TETHER_JAX_CACHE_DIR"] = str(tmp_path / "cache")
    r = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, env=full)
    assert r.returncode == 0, r.stderr
    second = json.loads(r.stdout.strip().splitlines()[-1])
    assert second["traces"] == 2  # exported again, not loaded
    np.testing.assert_allclose(
        [float(v) for v in second["y"]], [2 * float(v) for v in first["y"]], rtol=1e-14
    )


def test_the_source_fingerprint_follows_the_code_and_the_versions():
    """The key's code part (`version.source_fingerprint`, shared with the reliability
    checkpoints): the same code gives the same digest, other files or other installed
    versions another."""
    from tether_jax.reliability import code_fingerprint
    from tether_jax.version import source_fingerprint

    a = source_fingerprint(("solve",), ("jax",))
    assert a == source_fingerprint(("solve",), ("jax",)) and len(a) == 64
    assert a != source_fingerprint(("model",), ("jax",))
    assert a != source_fingerprint(("solve",), ("jax", "no-such-distribution"))
    assert source_fingerprint() != source_fingerprint(("solve",))
    assert (
        code_fingerprint()
        == source_fingerprint(
            ("model", "solve", "sweep", "tuning", "reliability"), ("jax", "diffrax")
        )[:16]
    )


def test_a_failed_export_warns_and_runs_the_traced_program(folder, monkeypatch):
    """Any other failure of the export (here a NotImplementedError not about host
    callbacks) is a warning and the traced program, never an error of the call."""

    def refuse(fn, signature):
        raise NotImplementedError("something jax.export cannot do yet")

    monkeypatch.setattr(_exported, "_export", refuse)

    def program(x):
        return x + 1.0

    f = exported_jit(program)
    with pytest.warns(UserWarning, match="could not be exported"):
        y = f(jnp.zeros(2))
    np.testing.assert_array_equal(np.asarray(y), [1.0, 1.0])
    assert list(f.exported_programs.values()) == [False]
