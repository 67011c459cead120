"""Monte Carlo sweeps: spec and validation (a dispersion whose whole range is invalid is
refused), reproducible sampling, vmapped chunks equal to one-by-one runs (bit for bit) for
any chunk size, one status per sample, the store's atomic commits and resume (Ctrl-C and
kill -9), its checksums (damaged parts refused by readers, moved aside and recomputed by
writers), output paths that cannot be created, the invalid-rows warning, sharding over 2
CPU devices, CLI, report.

Every simulation is a short Fig. 4 retrieval (100 km -> 15 km, ~1,300 steps) with the same
solver settings and chunk size, so this process compiles the chunk-of-4 program and one
unbatched `simulate`, and a subprocess started early (overlapping them) compiles the
2-device programs.
"""

import argparse
import copy
import json
import os
import pickle
import shutil
import signal
import subprocess
import sys
import tomllib
from pathlib import Path

import numpy as np
import pytest

import tether_jax as tj
from tether_jax import cli, sweep
from tether_jax.cli import _sweep as sweep_cli
from tether_jax.sweep import (
    Grid,
    LogNormal,
    Normal,
    SampleStatus,
    SolverSpec,
    SweepSpec,
    SweepSpecError,
    TruncNormal,
    Uniform,
)
from tether_jax.sweep import report as sweep_report
from tether_jax.sweep import store as sweep_store
from tether_jax.sweep.store import StoreError, SweepStore

ROOT = Path(__file__).resolve().parents[1]

SHORT_TOML = """
scenario = "fig4"
samples = 7          # chunks of 4: one full, one padded (3 + 1)
seed = 7
chunk = 4

[set]
"params.L_final" = 15e3

[solver]
max_steps = 5000
n_save = 11

[dispersions]
"q0.alpha" = { dist = "normal", std = 0.035, mode = "offset" }
"q0.gamma" = { dist = "uniform", low = -0.02, high = 0.02, mode = "offset" }
params.m_s = { dist = "normal", mean = 170.0, std = 10.0 }
"params.youngs_modulus" = { dist = "lognormal", median = 190e9, sigma = 0.05 }
"params.drag_coefficient" = { dist = "truncnormal", mean = 2.2, std = 0.2, low = 1.9, high = 2.5 }
"gains.K_c" = { dist = "grid", values = [4.0, 5.0, 6.0] }
"""


def short_dict(**changes):
    d = tomllib.loads(SHORT_TOML)
    d.update(changes)
    return d


def assert_columns_equal(a: dict, b: dict, rows=None):
    """Bit-for-bit equality of two column sets (NaN == NaN)."""
    assert list(a) == list(b)
    for k in a:
        x, y = np.asarray(a[k]), np.asarray(b[k])
        if rows is not None:
            x, y = x[rows], y[rows]
        if x.dtype.kind == "f":
            assert np.array_equal(x, y, equal_nan=True), k
        else:
            assert list(x) == list(y), k


def table_columns(table) -> dict:
    return {
        n: np.asarray(table.column(n).to_pylist(), dtype=object)
        if table.schema.field(n).type == "string"
        else table.column(n).to_numpy()
        for n in table.column_names
    }


def snapshot(folder: Path) -> dict:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.is_file()}


def with_dispersions(*lines: str, samples: int = 7) -> str:
    """SHORT_TOML with other dispersions (TOML lines) and sample count."""
    head = SHORT_TOML.split("[dispersions]")[0].replace("samples = 7", f"samples = {samples}")
    return head + "[dispersions]\n" + "".join(f"{line}\n" for line in lines)


def one_tether_jax_line(err: str) -> str:
    """The only line of stderr written by tether-jax (no traceback anywhere)."""
    ours = [line for line in err.splitlines() if line.startswith("tether-jax")]
    assert len(ours) == 1 and "Traceback" not in err, err
    return ours[0]


@pytest.fixture(scope="module")
def spec():
    return SweepSpec.from_dict(short_dict(), source="short")


TWO_DEVICE_SCRIPT = """
import json, os, pickle, signal, sys
from pathlib import Path
import jax
import numpy as np
from tether_jax import sweep
spec = sweep.SweepSpec.from_dict(json.loads(sys.argv[1]))
out = Path(sys.argv[2])
print("devices", len(jax.devices()), "chunk", sweep.devices_for(4)[1], flush=True)
alone = [sweep.run_chunk(spec, [i], chunk=4) for i in range(spec.samples)]
cols = {k: np.concatenate([a[k] for a in alone]) for k in alone[0]}
with open(out / "alone.pkl", "wb") as f:
    pickle.dump(cols, f)
def kill(info):
    print("committed", info["part"], flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
sweep.run_sweep(spec, out / "store", chunk=4, progress=False, on_chunk=kill)
"""


@pytest.fixture(scope="module")
def two_devices(spec, tmp_path_factory):
    """A subprocess with 2 CPU devices: runs each sample alone, then a sweep that it
    kills with SIGKILL after the first commit.  Started early (it overlaps the parent's
    compiles); calling the fixture's value waits for it: (completed process, folder)."""
    out = tmp_path_factory.mktemp("two_devices")
    env = {
        **os.environ,
        "XLA_FLAGS": "--xla_force_host_platform_device_count=2",
        "JAX_PLATFORMS": "cpu",
    }
    cmd = [sys.executable, "-c", TWO_DEVICE_SCRIPT, json.dumps(spec.to_dict()), str(out)]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    done = {}

    def wait():
        if not done:
            stdout, stderr = p.communicate(timeout=400)
            done["r"] = subprocess.CompletedProcess(cmd, p.returncode, stdout, stderr)
        return done["r"], out

    yield wait
    if p.poll() is None:
        p.kill()
        p.communicate()


@pytest.fixture(scope="module")
def reference(spec, tmp_path_factory, two_devices):
    """The uninterrupted sweep: 7 samples in chunks of 4 (the second padded)."""
    out = tmp_path_factory.mktemp("reference") / "store"
    run = sweep.run_sweep(spec, out, progress=False)
    assert (run.computed, run.chunks, run.chunk, run.devices) == (7, 2, 4, 1)
    return out, table_columns(sweep_store.read_results(out))


# ---- the spec --------------------------------------------------------------------------


def test_toml_spec_equals_python_object(spec, tmp_path):
    f = tmp_path / "short.toml"
    f.write_text(SHORT_TOML)
    py = SweepSpec(
        scenario="fig4",
        samples=7,
        seed=7,
        chunk=4,
        set={"params.L_final": 15e3},
        solver=SolverSpec(max_steps=5000, n_save=11),
        dispersions={
            "q0.alpha": Normal(std=0.035, mode="offset"),
            "q0.gamma": Uniform(low=-0.02, high=0.02, mode="offset"),
            "params.m_s": Normal(mean=170, std=10),  # ints normalize to floats
            "params.youngs_modulus": LogNormal(median=190e9, sigma=0.05),
            "params.drag_coefficient": TruncNormal(mean=2.2, std=0.2, low=1.9, high=2.5),
            "gains.K_c": Grid(values=[4, 5, 6]),
        },
    )
    loaded = sweep.load_spec(f)
    assert loaded.to_dict() == py.to_dict() == spec.to_dict()
    assert loaded.spec_hash == py.spec_hash
    # samples and chunk are not part of the sweep's identity; the seed is
    assert SweepSpec.from_dict(short_dict(samples=99, chunk=2)).spec_hash == py.spec_hash
    assert SweepSpec.from_dict(short_dict(seed=8)).spec_hash != py.spec_hash
    # the spec round-trips through its dict (as stored in the manifest)
    assert SweepSpec.from_dict(py.to_dict()).to_dict() == py.to_dict()


def test_example_specs_load_and_sample():
    for name, n_fields in (("fig4", 9), ("fig2", 10)):
        s = sweep.load_spec(ROOT / "examples" / "sweeps" / f"{name}-dispersions.toml")
        assert s.scenario == name and len(s.dispersions) == n_fields
        values = sweep.sample_values(s, range(64))
        assert all(np.all(np.isfinite(v)) for v in values.values())
        batch = sweep.make_batch(s, range(16), 16)
        assert not batch.invalid  # the example's dispersions draw valid inputs


def test_example_variants_draw_the_base_specs_samples():
    """The -qs and -fast variants of an example change the model or the tolerance, not
    the samples: sample i of a variant is sample i of the base spec (their comparison in
    docs/performance.md is sample by sample).  The fast Fig. 4 spec is the quasi-static
    model at rtol 1e-5, chunk 128."""
    folder = ROOT / "examples" / "sweeps"
    variants = {"fig4": ("qs", "fast"), "fig2": ("qs",)}
    for name, kinds in variants.items():
        base = sweep.load_spec(folder / f"{name}-dispersions.toml")
        ref = sweep.sample_values(base, range(256))
        for kind in kinds:
            v = sweep.load_spec(folder / f"{name}-dispersions-{kind}.toml")
            assert (v.scenario, v.seed, v.dispersions) == (
                base.scenario,
                base.seed,
                base.dispersions,
            )
            got = sweep.sample_values(v, range(256))
            assert got.keys() == ref.keys()
            for k in ref:
                np.testing.assert_array_equal(got[k], ref[k], err_msg=f"{name}-{kind}: {k}")
            assert v.options["longitudinal"] == "quasi_static"
    fast = sweep.load_spec(folder / "fig4-dispersions-fast.toml")
    assert (fast.solver.rtol, fast.solver.atol, fast.chunk) == (1e-5, 1e-7, 128)
    assert fast.samples == 10_000


BAD_SPECS = [
    (
        dict(dispersions={"params.mass": {"dist": "normal", "mean": 1.0, "std": 1.0}}),
        "unknown field 'params.mass'",
    ),
    (
        dict(dispersions={"q0.theta": {"dist": "normal", "std": 1.0, "mode": "offset"}}),
        "q0 entries are q0.alpha",
    ),
    (
        dict(dispersions={"gains.K_A9.const": {"dist": "normal", "mean": 1.0, "std": 1.0}}),
        "has no field 'K_A9'",
    ),
    (
        dict(dispersions={"gains.K_A1.cos2_gamma": {"dist": "grid", "values": [0.0]}}),
        "structural (static)",
    ),
    (
        dict(dispersions={"params.m_s": {"dist": "normal", "mean": 170.0, "std": -1.0}}),
        "std must be >= 0",
    ),
    (
        dict(dispersions={"params.m_s": {"dist": "uniform", "low": 190.0, "high": 150.0}}),
        "low must be < high",
    ),
    (
        dict(
            dispersions={
                "params.m_s": {
                    "dist": "truncnormal",
                    "mean": 170.0,
                    "std": 5.0,
                    "low": 180.0,
                    "high": 160.0,
                }
            }
        ),
        "low must be < high",
    ),
    (dict(dispersions={"params.m_s": {"dist": "normal", "std": 5.0}}), "missing 'mean'"),
    (
        dict(dispersions={"params.m_s": {"dist": "normal", "mean": 1.0, "stdev": 5.0}}),
        "unknown key(s) 'stdev'",
    ),
    (dict(dispersions={"params.m_s": {"dist": "poisson", "lam": 1.0}}), "dist must be one of"),
    (dict(dispersions={"params.m_s": {"dist": "grid", "values": []}}), "must not be empty"),
    (
        dict(dispersions={"params.m_s": {"dist": "lognormal", "median": -1.0, "sigma": 0.1}}),
        "median must be > 0",
    ),
    (dict(samples=0), "'samples' must be >= 1"),
    (dict(samples=-5), "'samples' must be >= 1"),
    (dict(samples=2.5), "'samples' must be an integer"),
    (dict(seed=-1), "'seed' must be >= 0"),
    (dict(chunk=0), "'chunk' must be >= 1"),
    (dict(scenario="fig9"), "unknown scenario 'fig9'"),
    (dict(sample=3), "unknown key(s) 'sample'"),
    (dict(set={"params.L_final": 200e3}), "L_final must be < L_initial"),
    (dict(solver={"name": "rk4"}), "name must be one of"),
    (dict(solver={"rtol": -1e-6}), "rtol must be > 0"),
    # a dispersion whose whole range is invalid (every sample would be invalid_input)
    (
        dict(dispersions={"params.eccentricity": {"dist": "uniform", "low": 1.0, "high": 2.0}}),
        "dispersions.'params.eccentricity': every value of its range is invalid",
    ),
    (
        dict(dispersions={"params.m_s": {"dist": "grid", "values": [-1.0, 0.0]}}),
        "dispersions.'params.m_s': every value of its range is invalid",
    ),
    (
        dict(
            dispersions={
                "params.m_s": {"dist": "normal", "mean": -1.0, "std": 0.1, "mode": "scale"}
            }
        ),
        "dispersions.'params.m_s': every value of its range is invalid",
    ),
    (
        dict(
            dispersions={
                "params.L_final": {"dist": "uniform", "low": 200e3, "high": 300e3, "mode": "offset"}
            }
        ),
        "dispersions.'params.L_final': every value of its range is invalid",
    ),
]


@pytest.mark.parametrize("changes, needle", BAD_SPECS)
def test_bad_spec_is_rejected_before_any_compute(changes, needle, tmp_path, monkeypatch):
    def no_compute(*a, **k):
        raise AssertionError("compute started")

    monkeypatch.setattr(sweep, "run_chunk", no_compute)
    with pytest.raises(SweepSpecError) as e:
        sweep.run_sweep(
            SweepSpec.from_dict(short_dict(**changes), source="bad.toml"),
            tmp_path / "out",
            progress=False,
        )
    assert needle in str(e.value) and str(e.value).startswith("bad.toml: ")
    assert not (tmp_path / "out").exists()


def test_impossible_dispersion_range_is_one_line_naming_field_range_and_reason(
    tmp_path, capsys, monkeypatch
):
    def no_compute(*a, **k):
        raise AssertionError("compute started")

    monkeypatch.setattr(sweep, "run_chunk", no_compute)
    f = tmp_path / "ecc.toml"
    ecc = '"params.eccentricity" = { dist = "uniform", low = 1, high = 2 }'
    f.write_text(with_dispersions(ecc))
    rc = cli.main(["sweep", str(f), "--out", str(tmp_path / "out"), "--no-progress"])
    line = one_tether_jax_line(capsys.readouterr().err)
    assert rc == 2
    assert line.startswith(f"tether-jax: error: {f}: dispersions.'params.eccentricity': ")
    assert "probed 9 points of the uniform law, from 1 to 2" in line
    assert "eccentricity" in line.split("):", 1)[1]  # the validation message follows
    assert not (tmp_path / "out").exists()
    # a range that is partly valid is accepted (its invalid draws are invalid_input rows)
    partly = {"params.eccentricity": Uniform(low=0.5, high=1.5)}
    assert SweepSpec(scenario="fig4", samples=1, seed=0, dispersions=partly).dispersions
    grid = {"params.L_final": Grid(values=[-5.0, -1.0, 15e3])}  # one valid grid point
    assert SweepSpec(scenario="fig4", samples=1, seed=0, dispersions=grid).dispersions


def test_bad_toml_file_and_overrides(spec, tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text('scenario = "fig4"\nsamples = \n')
    with pytest.raises(SweepSpecError, match=r"broken\.toml: malformed TOML"):
        sweep.load_spec(f)
    with pytest.raises(SweepSpecError, match="no such file"):
        sweep.load_spec(tmp_path / "missing.toml")
    with pytest.raises(SweepSpecError, match="'samples' must be >= 1"):
        sweep.run_sweep(spec, tmp_path / "out", samples=0, progress=False)
    assert not (tmp_path / "out").exists()


def test_output_path_holding_something_else_is_rejected_untouched(spec, reference, tmp_path):
    out, _ = reference
    before = snapshot(out)
    other = SweepSpec.from_dict(short_dict(seed=8))
    with pytest.raises(StoreError, match="holds a different sweep .*seed"):
        sweep.run_sweep(other, out, progress=False)
    moved = SweepSpec.from_dict(
        short_dict(dispersions={"q0.alpha": {"dist": "normal", "std": 0.01, "mode": "offset"}})
    )
    with pytest.raises(StoreError, match="dispersions"):
        sweep.run_sweep(moved, out, progress=False)
    assert snapshot(out) == before
    (tmp_path / "file").write_text("x")
    with pytest.raises(StoreError, match="not a folder"):
        sweep.run_sweep(spec, tmp_path / "file", progress=False)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(StoreError, match="not a sweep store"):
        sweep.run_sweep(spec, tmp_path / "busy", progress=False)
    assert (tmp_path / "busy" / "notes.txt").read_text() == "mine"
    assert sorted(p.name for p in (tmp_path / "busy").iterdir()) == ["notes.txt"]


# ---- sampling --------------------------------------------------------------------------

GOLDEN_SPEC = dict(scenario="fig2", samples=10, seed=12345)
GOLDEN = {  # sample indices 0, 1, 999; pinned so that a change of the stream is noticed
    "params.m_s": [179.2065495336935, 179.5309449609341, 165.02007197501365],
    "q0.gamma": [0.0014824484804187594, -0.00844587339032956, -0.003907474912320424],
    "params.youngs_modulus": [199770650843.50912, 210799064898.36722, 194299143093.90698],
    "params.drag_coefficient": [2.199791178632138, 2.1499392394469488, 2.180990058896587],
}


def golden_spec(**extra):
    d = {
        "params.m_s": Normal(mean=170.0, std=10.0),
        "q0.gamma": Uniform(low=-0.01, high=0.01, mode="offset"),
        "params.youngs_modulus": LogNormal(median=190e9, sigma=0.05),
        "params.drag_coefficient": TruncNormal(mean=2.2, std=0.2, low=2.0, high=2.3),
    }
    return SweepSpec(**GOLDEN_SPEC, dispersions={**d, **extra})


def test_samples_depend_only_on_seed_index_and_field():
    s = golden_spec()
    d = sweep.draw(s, [0, 1, 999])
    for k, v in GOLDEN.items():
        np.testing.assert_array_equal(d[k], v)  # same bits on any machine
    idx = np.arange(40)
    whole = sweep.draw(s, idx)
    for chunking in ([idx[::-1]], np.array_split(idx, 7), [idx[i : i + 1] for i in idx]):
        parts = [sweep.draw(s, c) for c in chunking]
        order = np.concatenate(chunking)
        for k in whole:
            np.testing.assert_array_equal(np.concatenate([p[k] for p in parts]), whole[k][order])
    # adding a field leaves the other fields' draws unchanged
    more = sweep.draw(golden_spec(**{"q0.alpha": Normal(std=0.1, mode="offset")}), idx)
    for k in whole:
        np.testing.assert_array_equal(more[k], whole[k])
    assert not np.array_equal(
        sweep.draw(SweepSpec(**{**GOLDEN_SPEC, "seed": 1}, dispersions=s.dispersions), idx)[
            "params.m_s"
        ],
        whole["params.m_s"],
    )


def test_distributions_have_their_laws():
    n = 4000
    s = SweepSpec(
        scenario="fig2",
        samples=n,
        seed=3,
        dispersions={
            "params.m_s": Normal(mean=170.0, std=10.0),
            "params.projected_area": Uniform(low=0.5, high=1.5),
            "params.youngs_modulus": LogNormal(median=190e9, sigma=0.1),
            "params.drag_coefficient": TruncNormal(mean=2.2, std=0.5, low=2.0, high=2.6),
            "params.thrust_limit": TruncNormal(mean=0.0, std=1.0, low=3.0, high=4.0),  # far tail
        },
    )
    d = sweep.draw(s, np.arange(n))
    m = d["params.m_s"]
    assert abs(m.mean() - 170) < 4 * 10 / np.sqrt(n) and abs(m.std() - 10) < 0.5
    a = d["params.projected_area"]
    assert a.min() >= 0.5 and a.max() <= 1.5 and abs(a.mean() - 1.0) < 0.02
    e = d["params.youngs_modulus"]
    assert e.min() > 0 and abs(np.median(e) / 190e9 - 1) < 0.01
    assert abs(np.log(e).std() - 0.1) < 0.005
    c = d["params.drag_coefficient"]
    assert c.min() >= 2.0 and c.max() <= 2.6 and abs(c.mean() - 2.28858) < 0.01  # E[X|a<X<b]
    t = d["params.thrust_limit"]
    assert t.min() >= 3.0 and t.max() <= 4.0 and abs(t.mean() - 3.26047) < 0.01


def test_grid_is_a_cartesian_product_in_spec_order():
    s = SweepSpec(
        scenario="fig4",
        samples=12,
        seed=0,
        dispersions={
            "params.m_s": Grid(values=[150.0, 170.0]),
            "gains.K_c": Grid(low=4.0, high=6.0, num=3),
            "q0.alpha": Normal(std=0.01, mode="offset"),
        },
    )
    assert sweep.grid_size(s) == 6
    d = sweep.draw(s, np.arange(12))
    assert d["params.m_s"].tolist() == [150.0] * 3 + [170.0] * 3 + [150.0] * 3 + [170.0] * 3
    assert d["gains.K_c"].tolist() == [4.0, 5.0, 6.0] * 4  # the last grid field is fastest


def test_modes_and_field_application(spec):
    i = 5
    params, scenario = sweep.sample_inputs(spec, i)
    x = sweep.draw(spec, [i])
    preset = tj.get_scenario("fig4")
    assert float(params.m_s) == x["params.m_s"][0]  # absolute
    assert float(scenario.q0[0]) == float(preset.q0[0]) + x["q0.alpha"][0]  # offset
    assert float(scenario.q0[1]) == float(preset.q0[1]) + x["q0.gamma"][0]
    assert float(scenario.control.gains.K_c) == x["gains.K_c"][0]
    assert float(params.L_final) == 15e3  # set
    np.testing.assert_array_equal(np.asarray(scenario.q0[2:]), np.asarray(preset.q0[2:]))
    # the same Params built by hand through the public API, leaf by leaf
    hand = tj.paper_params(
        L_final=15e3,
        m_s=x["params.m_s"][0],
        youngs_modulus=x["params.youngs_modulus"][0],
        drag_coefficient=x["params.drag_coefficient"][0],
    )
    for f in hand.__dataclass_fields__:
        assert float(getattr(params, f)) == float(getattr(hand, f)), f
    scaled = SweepSpec(
        scenario="fig4",
        samples=1,
        seed=0,
        dispersions={
            "gains.K_A1.per_inv_eta": Grid(values=[1.5], mode="scale"),
            "schedule.law.K_B1": Grid(values=[100.0], mode="offset"),
        },
    )
    _, sc = sweep.sample_inputs(scaled, 0)
    assert float(sc.control.gains.K_A1.per_inv_eta) == 15.0
    assert float(sc.control.gains.K_B1.per_inv_eta) == 10.0  # the same law, its own leaf
    assert float(sc.schedule.law.K_B1) == pytest.approx(5e3 / -0.36 + 100.0, rel=1e-15)


def test_traced_setter_sets_scalars_and_entries_of_one_vector_under_jit_and_grad():
    """`sweep.set_traced` (tuning's and reliability's setter): scalar fields and several
    q0 entries (one vector node) at once, equal to `Target.set`, and differentiable: the
    gradient of a sum of the set leaves with respect to the values is one per value."""
    import jax
    import jax.numpy as jnp

    base = (tj.paper_params(), tj.get_scenario("fig4"))
    names = ("params.m_s", "q0.alpha", "gains.K_c", "q0.B1")
    targets = [sweep.resolve_field(k, base) for k in names]
    vals = jnp.array([171.0, 3.3, 0.7, 2e-5])
    p, sc = jax.jit(lambda v: sweep.set_traced(targets, v, base))(vals)
    by_hand = base
    for t, v in zip(targets, np.asarray(vals), strict=True):
        by_hand = t.set(by_hand, v)
    for t in targets:
        assert float(t.get((p, sc))) == float(t.get(by_hand)), t.path
    np.testing.assert_array_equal(
        np.asarray(sc.q0)[[1, 2, 3, 5, 6, 7]], np.asarray(base[1].q0)[[1, 2, 3, 5, 6, 7]]
    )

    def total(v):
        p, sc = sweep.set_traced(targets, v, base)
        return p.m_s + sc.q0[0] + sc.control.gains.K_c + 10.0 * sc.q0[4]

    np.testing.assert_array_equal(np.asarray(jax.grad(total)(vals)), [1.0, 1.0, 1.0, 10.0])


# ---- execution: bit-for-bit invariances ------------------------------------------------


def test_reference_sweep_outcomes(reference, spec):
    out, cols = reference
    assert cols["sample"].tolist() == list(range(7))
    assert set(cols["status_name"]) == {"reached_final_length"}
    assert np.all(cols["num_steps"] > 1000) and np.all(cols["num_steps"] < 5000)
    for k, v in sweep.sample_values(spec, range(7)).items():
        np.testing.assert_array_equal(cols[k], v)  # the inputs drawn are stored as used
    for k in (
        "retrieval_time_s",
        "impulse_alpha_Ns",
        "impulse_gamma_Ns",
        "impulse_c_Ns",
        "impulse_total_Ns",
        "min_tension_N",
        "min_tension_length_m",
        "max_abs_alpha_minus_pi_rad",
        "max_abs_gamma_rad",
        "max_A_amplitude",
        "max_B_amplitude",
    ):
        assert np.all(np.isfinite(cols[k])), k
    np.testing.assert_allclose(
        cols["impulse_total_Ns"],
        cols["impulse_alpha_Ns"] + cols["impulse_gamma_Ns"] + cols["impulse_c_Ns"],
        rtol=1e-12,
    )
    assert not cols["slack"].any() and np.all(np.isnan(cols["slack_length_m"]))


def test_each_sample_alone_equals_the_batch_bit_for_bit(reference, two_devices):
    # In the 2-device subprocess each sample ran alone (its chunk of 4 = the sample and 3
    # copies of it, 2 rows per device); the reference ran chunks of 4 different samples
    # (the last one padded) on 1 device.  Members of a vmapped solve never interact, and
    # XLA:CPU computes each row the same way for any batch size >= 2, so every result
    # agrees bit for bit: alone vs batched, chunk size 2 vs 4, 2 devices vs 1.
    _, ref = reference
    _, out = two_devices()
    with open(out / "alone.pkl", "rb") as f:
        alone = pickle.load(f)
    assert_columns_equal(alone, ref)


def test_order_and_chunk_boundaries_do_not_change_bits(spec, reference):
    _, ref = reference
    shuffled = sweep.run_samples(spec, [6, 2, 0, 5, 1, 3, 4], chunk=4)
    order = np.argsort(shuffled["sample"])
    assert_columns_equal({k: v[order] for k, v in shuffled.items()}, ref)


def test_batched_matches_unbatched_simulate(spec, reference):
    # `simulate` (no vmap) is a different XLA program: rounding differs at 1e-16 and the
    # adaptive steps drift apart, so agreement is to the solver tolerance (as in
    # test_simulation.py), and to ~1 % for the sampled minimum tension.
    _, ref = reference
    for i in (0, 6):
        params, scenario = sweep.sample_inputs(spec, i)
        one = tj.simulate(params, scenario, config=spec.solver.config())
        assert int(one.status) == ref["status"][i]
        for key, rel in (
            ("impulse_total_Ns", 2e-4),
            ("retrieval_time_s", 2e-4),
            ("max_abs_gamma_rad", 2e-4),
            ("min_tension_N", 1e-2),
        ):
            assert float(one.summary[key]) == pytest.approx(ref[key][i], rel=rel), key


def test_failed_and_invalid_samples_do_not_spoil_their_chunk(spec):
    grid = {"params.L_final": {"dist": "grid", "values": [15e3, -5.0, 16e3, 1e3]}}
    mixed = SweepSpec.from_dict(short_dict(samples=4, dispersions=grid))
    cols = sweep.run_chunk(mixed, [0, 1, 2, 3])  # one chunk of 4
    assert cols["status"].tolist() == [
        SampleStatus.REACHED_FINAL_LENGTH,
        SampleStatus.INVALID_INPUT,
        SampleStatus.REACHED_FINAL_LENGTH,
        SampleStatus.SOLVER_FAILURE,
    ]
    assert "Params.L_final must be > 0" in cols["error"][1]
    assert cols["error"][0] is None and cols["num_steps"][3] == 5000  # ran out of steps
    assert np.isnan(cols["impulse_total_Ns"][1]) and cols["num_steps"][1] == 0
    clean = SweepSpec.from_dict(
        short_dict(
            samples=2, dispersions={"params.L_final": {"dist": "grid", "values": [15e3, 16e3]}}
        )
    )
    alone = sweep.run_chunk(clean, [0, 1])  # padded to 4 with copies of sample 0
    for k in alone:
        if k != "sample":
            assert_columns_equal({k: alone[k]}, {k: cols[k][[0, 2]]})


# ---- the store: atomic commits, crashes, resume ----------------------------------------


def fake_columns(samples):
    s = np.asarray(samples, dtype=np.int64)
    return {
        "sample": s,
        "q0.alpha": s * 0.5,
        "status": np.zeros(len(s), np.int32),
        "status_name": np.array(["reached_final_length"] * len(s), dtype=object),
        "slack": np.zeros(len(s), bool),
        "error": np.array([None] * len(s), dtype=object),
        "impulse_total_Ns": s * 2.0,
        "num_steps": s + 100,
    }


def test_store_crash_points_never_lose_or_duplicate(spec, tmp_path, monkeypatch):
    out = tmp_path / "store"
    with SweepStore.create_or_resume(out, spec) as st:
        st.commit(fake_columns([0, 1]), spec)
        with pytest.raises(StoreError, match="another process"):
            SweepStore.create_or_resume(out, spec)  # the lock is held
        with pytest.raises(StoreError, match="repeats samples"):
            st.commit(fake_columns([1, 2]), spec)
        # killed while writing a part: a temp file, the manifest unchanged
        real_replace = os.replace

        def die_on_part(src, dst):
            if Path(dst).suffix == ".parquet":
                raise KeyboardInterrupt
            return real_replace(src, dst)

        monkeypatch.setattr(os, "replace", die_on_part)
        with pytest.raises(KeyboardInterrupt):
            st.commit(fake_columns([2, 3]), spec)
        monkeypatch.setattr(os, "replace", real_replace)
    assert any(p.name.startswith(".tmp-part") for p in out.iterdir())
    assert SweepStore.open(out).done_samples().tolist() == [0, 1]
    # killed between the part's rename and the manifest's
    with SweepStore.create_or_resume(out, spec) as st:
        assert not any(p.name.startswith(".tmp-") for p in out.iterdir())  # cleaned
        monkeypatch.setattr(
            sweep_store, "write_bytes_atomic", lambda *a: (_ for _ in ()).throw(KeyboardInterrupt)
        )
        with pytest.raises(KeyboardInterrupt):
            st.commit(fake_columns([2, 3]), spec)
        monkeypatch.undo()
    assert SweepStore.open(out).done_samples().tolist() == [0, 1]  # readers: not complete
    with SweepStore.create_or_resume(out, spec) as st:  # the writer adopts it, once
        assert st.done_samples().tolist() == [0, 1, 2, 3]
        st.commit(fake_columns([4]), spec)
    st = SweepStore.open(out)
    st.verify()
    t = st.read()
    assert t.column("sample").to_pylist() == [0, 1, 2, 3, 4]
    assert t.column("impulse_total_Ns").to_pylist() == [0.0, 2.0, 4.0, 6.0, 8.0]
    # a part of another sweep dropped into the folder is refused, and left alone
    other = SweepSpec.from_dict(short_dict(seed=99))
    alien = sweep_store.to_table(fake_columns([7]), other)
    import pyarrow.parquet as pq

    pq.write_table(alien, out / "part-000100.parquet")
    before = snapshot(out)
    with pytest.raises(StoreError, match="belongs to another sweep"):
        SweepStore.create_or_resume(out, spec)
    (out / "part-000100.parquet").write_bytes(b"PAR1 truncated")
    with pytest.raises(StoreError, match="unreadable"):
        SweepStore.create_or_resume(out, spec)
    assert set(snapshot(out)) == set(before)


def damage(path: Path, how: str) -> bytes:
    """Damage a part file: "overwrite" 300 bytes in its middle (size unchanged),
    "truncate" it, or "delete" it.  Returns the damaged bytes (b"" when deleted)."""
    data = bytearray(path.read_bytes())
    if how == "delete":
        path.unlink()
        return b""
    if how == "truncate":
        data = data[: len(data) // 2]
    else:
        m = len(data) // 2
        data[m : m + 300] = bytes(b ^ 0xFF for b in data[m : m + 300])
    path.write_bytes(bytes(data))
    return bytes(data)


def test_damaged_parts_are_refused_by_readers_and_moved_aside_by_writers(spec, tmp_path, capsys):
    out = tmp_path / "store"
    with SweepStore.create_or_resume(out, spec) as st:
        for chunk in ([0, 1], [2, 3], [4, 5], [6]):
            st.commit(fake_columns(chunk), spec)
    good = (out / "part-000000.parquet").read_bytes()
    sizes = [p["bytes"] for p in SweepStore.open(out).parts]
    hows = {"part-000001.parquet": "overwrite", "part-000002.parquet": "truncate"}
    hows["part-000003.parquet"] = "delete"
    bad = {name: damage(out / name, how) for name, how in hows.items()}
    assert len(bad["part-000001.parquet"]) == sizes[1]
    before = snapshot(out)
    # readers: one line naming every damaged part and the repair; nothing is changed
    readers = (SweepStore.read, SweepStore.verify)
    for read in readers:
        with pytest.raises(StoreError) as e:
            read(SweepStore.open(out))
        msg = str(e.value)
        assert "\n" not in msg and msg.startswith(f"{out}: damaged store: ")
        assert "part-000001.parquet fails its SHA-256 checksum" in msg
        assert "part-000002.parquet has " in msg and "part-000003.parquet is missing" in msg
        assert "part-000000" not in msg and "re-run the same 'tether-jax sweep' command" in msg
    assert snapshot(out) == before
    # a writer moves the damaged parts aside (renamed, not deleted) and drops them
    capsys.readouterr()
    with SweepStore.create_or_resume(out, spec) as st:
        assert st.done_samples().tolist() == [0, 1]
        assert st.repaired == list(hows)
        lines = capsys.readouterr().err.splitlines()
        assert len(lines) == 3 and all(x.startswith("tether-jax: warning: ") for x in lines)
        size = f"(has {len(bad['part-000002.parquet']):,} bytes, _manifest.json says {sizes[2]:,})"
        whys = ("(fails its SHA-256 checksum) moved to _damaged/", f"{size} moved to _damaged/")
        whys += ("(is missing) dropped from _manifest.json",)
        for line, name, why in zip(lines, hows, whys, strict=True):
            assert f"damaged part {name} " in line and why in line, line
        assert "its 2 sample(s) 2..3 are to be computed again" in lines[0]
        aside = {
            p.name.split(".parquet.")[0] + ".parquet": p.read_bytes()
            for p in (out / "_damaged").iterdir()
        }
        assert aside == {k: v for k, v in bad.items() if hows[k] != "delete"}
        assert (out / "part-000000.parquet").read_bytes() == good  # untouched
        assert [p["file"] for p in st.parts] == ["part-000000.parquet"]
        for chunk in ([2, 3], [4, 5], [6]):  # their samples are to do again
            st.commit(fake_columns(chunk), spec)
    st = SweepStore.open(out)
    st.verify()
    assert st.read().column("sample").to_pylist() == list(range(7))
    assert (out / "part-000000.parquet").read_bytes() == good
    with SweepStore.create_or_resume(out, spec):  # nothing damaged any more: no message
        pass
    assert capsys.readouterr().err == ""
    # damaged again the same way: a second copy is moved aside beside the first one
    damage(out / "part-000001.parquet", "overwrite")
    with SweepStore.create_or_resume(out, spec) as st:
        assert st.done_samples().tolist() == [0, 1, 4, 5, 6]
    assert len(list((out / "_damaged").iterdir())) == 3


def test_resume_recomputes_a_damaged_part_bit_for_bit(spec, reference, tmp_path, capsys):
    ref_out, ref = reference
    out = tmp_path / "store"
    shutil.copytree(ref_out, out)
    ref_parts = {p["file"]: p["sha256"] for p in SweepStore.open(ref_out).parts}
    good = (out / "part-000000.parquet").read_bytes()
    bad = damage(out / "part-000001.parquet", "overwrite")  # the same size
    assert len(bad) == (ref_out / "part-000001.parquet").stat().st_size
    before = snapshot(out)
    # the report refuses it in one line (exit code 2), names the part, changes nothing
    assert cli.main(["report", str(out)]) == 2
    line = one_tether_jax_line(capsys.readouterr().err)
    assert line.startswith(f"tether-jax: error: {out}: damaged store: part-000001.parquet ")
    assert "part-000000" not in line and "re-run the same 'tether-jax sweep' command" in line
    assert snapshot(out) == before and not (out / "_report").exists()
    # the same sweep command moves it aside and recomputes its chunk, and only that one
    f = tmp_path / "short.toml"
    f.write_text(SHORT_TOML)
    rc = cli.main(["sweep", str(f), "--out", str(out), "--no-progress", "--json"])
    captured = capsys.readouterr()
    assert rc == 0
    res = json.loads(captured.out)
    assert (res["already_done"], res["computed"], res["chunks"]) == (4, 3, 1)
    assert res["repaired_parts"] == ["part-000001.parquet"] and res["warning"] is None
    line = one_tether_jax_line(captured.err)
    assert line.startswith(f"tether-jax: warning: {out}: damaged part part-000001.parquet ")
    assert "its 3 sample(s) 4..6 are to be computed again" in line
    assert (out / "part-000000.parquet").read_bytes() == good  # the good part untouched
    [aside] = (out / "_damaged").iterdir()
    assert aside.name.startswith("part-000001.parquet.") and aside.read_bytes() == bad
    assert_columns_equal(table_columns(sweep_store.read_results(out)), ref)
    assert {p["file"]: p["sha256"] for p in SweepStore.open(out).parts} == ref_parts
    assert cli.main(["report", str(out), "--out", str(tmp_path / "report")]) == 0


def test_resume_after_ctrl_c_equals_uninterrupted(spec, reference, tmp_path):
    ref_out, ref = reference
    out = tmp_path / "store"

    def ctrl_c(info):  # SIGINT while chunk 0 is committed: stop before chunk 1
        os.kill(os.getpid(), signal.SIGINT)

    with pytest.raises(KeyboardInterrupt):
        sweep.run_sweep(spec, out, progress=False, on_chunk=ctrl_c)
    assert SweepStore.open(out).done_samples().tolist() == [0, 1, 2, 3]
    run = sweep.run_sweep(spec, out, progress=False)  # the same call resumes
    assert (run.done_before, run.computed, run.chunks) == (4, 3, 1)
    again = sweep.run_sweep(spec, out, progress=False)  # nothing left to do
    assert (again.computed, again.chunks) == (0, 0)
    resumed = sweep_store.read_results(out)
    assert_columns_equal(table_columns(resumed), ref)
    assert resumed.schema.metadata == sweep_store.read_results(ref_out).schema.metadata
    # the same bytes, part by part (same chunks, deterministic writer)
    for a, b in zip(SweepStore.open(out).parts, SweepStore.open(ref_out).parts, strict=True):
        assert a["sha256"] == b["sha256"] and a["samples"] == b["samples"]


def test_kill_9_on_two_devices_then_resume(spec, reference, two_devices):
    # the subprocess's sweep over 2 CPU devices was killed with SIGKILL right after its
    # first commit; resuming (here on 1 device) completes it without redoing or losing a
    # chunk, and the store equals the uninterrupted one-device store bit for bit
    _, ref = reference
    proc, out = two_devices()
    assert proc.returncode == -9, proc.stderr[-3000:]
    assert "devices 2 chunk 4" in proc.stdout, proc.stdout
    assert "committed part-000000.parquet" in proc.stdout
    store = out / "store"
    assert SweepStore.open(store).done_samples().tolist() == [0, 1, 2, 3]
    run = sweep.run_sweep(spec, store, progress=False)
    assert (run.done_before, run.computed, run.chunks) == (4, 3, 1)
    assert_columns_equal(table_columns(sweep_store.read_results(store)), ref)


def test_store_is_a_standard_parquet_dataset(spec, reference):
    import pyarrow.parquet as pq

    out, ref = reference
    t = pq.read_table(out)  # skips _manifest.json, _lock and _report/
    assert sorted(t.column("sample").to_pylist()) == list(range(7))
    part = pq.read_table(out / "part-000000.parquet")
    meta = sweep_store.table_metadata(part)
    assert meta["spec"] == spec.to_dict() and meta["spec_hash"] == spec.spec_hash
    # every outcome column has its unit (the summary's keys, the step counters)
    outcomes = set(part.column_names) - {"sample", "status", "status_name", "slack", "error"}
    outcomes -= set(spec.dispersions)
    assert outcomes == set(meta["units"]), outcomes ^ set(meta["units"])
    assert meta["units"]["max_tension_below_3km_N"] == "N"
    assert meta["versions"]["tether_jax"] == tj.__version__
    manifest = json.loads((out / "_manifest.json").read_text())
    assert manifest["spec_hash"] == spec.spec_hash and manifest["samples"] == 7
    assert [p["samples"] for p in manifest["parts"]] == [[[0, 4]], [[4, 7]]]


# ---- CLI and report --------------------------------------------------------------------


def parser():
    p = argparse.ArgumentParser(prog="tether-jax")
    sub = p.add_subparsers(dest="command", required=True)
    sweep_cli.add_commands(sub)
    return p


def test_cli_sweep_then_report(tmp_path, capsys):
    spec_file = tmp_path / "tiny.toml"
    spec_file.write_text(SHORT_TOML.replace("samples = 7", "samples = 9"))
    out = tmp_path / "tiny"
    args = parser().parse_args(
        [
            "sweep",
            str(spec_file),
            "--samples",
            "3",
            "--out",
            str(out),
            "--chunk",
            "4",
            "--no-progress",
            "--json",
        ]
    )
    assert args.func(args) == 0
    res = json.loads(capsys.readouterr().out)
    assert (res["samples"], res["computed"], res["chunk"]) == (3, 3, 4)
    assert res["status_counts"]["reached_final_length"] == 3
    assert (res["invalid"], res["invalid_fraction"], res["warning"]) == (0, 0.0, None)
    assert res["repaired_parts"] == []
    args = parser().parse_args(["report", str(out), "--worst", "2"])
    assert args.func(args) == 0
    assert "P(slack) = 0" in capsys.readouterr().out
    rep = out / "_report"
    md = (rep / "report.md").read_text()
    for needle in (
        "P(slack)",
        "Quantiles",
        "total impulse",
        "Highest total impulse",
        "params.m_s",
        "![",
        "map.png",
    ):
        assert needle in md
    assert "Warning" not in md
    for png in ("histograms.png", "impulse_vs_min_tension.png", "map.png"):
        assert (rep / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    summary = json.loads((rep / "summary.json").read_text())
    assert summary["samples"] == 3 and summary["p_slack"] == 0.0
    with pytest.raises(SystemExit):
        parser().parse_args(["sweep", str(spec_file), "--samples", "0"])
    args = parser().parse_args(["sweep", str(tmp_path / "nope.toml")])
    with pytest.raises(SweepSpecError, match="no such file"):
        args.func(args)
    args = parser().parse_args(["report", str(out), "--color", "nonsense"])
    with pytest.raises(sweep_report.ReportError, match="unknown column 'nonsense'"):
        args.func(args)


def test_output_paths_that_cannot_be_created_are_one_line(reference, tmp_path, capsys, monkeypatch):
    def no_compute(*a, **k):
        raise AssertionError("compute started")

    monkeypatch.setattr(sweep, "run_chunk", no_compute)
    monkeypatch.setattr(sweep_report, "statistics", no_compute)
    f = tmp_path / "short.toml"
    f.write_text(SHORT_TOML)
    (tmp_path / "file").write_text("x")
    for out, why in (
        ("/proc/x", "/proc/x: cannot create the output folder ("),
        (f"{tmp_path}/file/sub", f"{tmp_path}/file is not a folder"),
    ):
        rc = cli.main(["sweep", str(f), "--out", out, "--no-progress"])
        line = one_tether_jax_line(capsys.readouterr().err)
        assert rc == 2 and line.startswith(f"tether-jax: error: {out}: ") and why in line, line
    assert (tmp_path / "file").read_text() == "x"
    rc = cli.main(["report", str(reference[0]), "--out", "/proc/x"])
    line = one_tether_jax_line(capsys.readouterr().err)
    assert rc == 2 and line.startswith("tether-jax: error: /proc/x: cannot write the report")


def test_mostly_invalid_sweep_says_so(tmp_path, capsys):
    # 2 of 3 samples draw a negative final length: more than INVALID_WARN_FRACTION
    f = tmp_path / "mostly-invalid.toml"
    f.write_text(
        with_dispersions(
            '"params.L_final" = { dist = "grid", values = [15e3, -5.0, -6.0] }', samples=3
        )
    )
    out = tmp_path / "store"
    run = sweep.run_sweep(sweep.load_spec(f), out, progress=False)
    assert (run.samples, run.invalid, run.status_counts["invalid_input"]) == (3, 2, 2)
    assert run.invalid_fraction == pytest.approx(2 / 3) and "2 of 3 samples (66.7%)" in run.warning
    # the CLI says so even when it has nothing left to compute (the store's fraction)
    assert cli.main(["sweep", str(f), "--out", str(out), "--no-progress", "--json"]) == 0
    captured = capsys.readouterr()
    res = json.loads(captured.out)
    assert (res["computed"], res["invalid"], res["invalid_fraction"]) == (0, 2, 0.666667)
    line = one_tether_jax_line(captured.err)
    assert line == f"tether-jax: warning: {res['warning']}" and "invalid_input" in line
    assert cli.main(["report", str(out)]) == 0
    line = one_tether_jax_line(capsys.readouterr().err)
    assert line.startswith(f"tether-jax: warning: {out}: 2 of 3 samples (66.7%) are invalid_input")
    md = (out / "_report" / "report.md").read_text().split("## Outcomes")[0]
    assert "> **Warning:** 2 of 3 samples (66.7%) are invalid_input (more than 10%)" in md
    summary = json.loads((out / "_report" / "summary.json").read_text())
    assert summary["invalid_fraction"] == pytest.approx(2 / 3)


def test_report_statistics_on_known_outcomes():
    status = np.array([0, 0, 1, 0, 2, 4, 1, 0])
    names = np.array([SampleStatus(s).name.lower() for s in status], dtype=object)
    nan = np.nan
    cols = {
        "sample": np.arange(8),
        "x": np.linspace(0, 1, 8),
        "status": status,
        "status_name": names,
        "error": np.array([None] * 5 + ["bad"] + [None] * 2),
        "impulse_total_Ns": np.array([10.0, 40.0, 5.0, 20.0, nan, nan, 6.0, 30.0]),
        "min_tension_N": np.array([1.0, 0.5, -0.1, 2.0, nan, nan, -0.2, 0.7]),
        "slack_length_m": np.array([nan, nan, 6000.0, nan, nan, nan, 9000.0, nan]),
        "retrieval_time_s": np.full(8, 3600.0),
        "min_tension_length_m": np.ones(8),
    }
    s = sweep_report.statistics(copy.deepcopy(cols), ["x"], worst=2)
    assert s["simulated"] == 7 and s["status_counts"]["slack"] == 2
    assert s["p_slack"] == pytest.approx(2 / 7)
    lo, hi = s["p_slack_ci95"]
    assert 0.08 < lo < 2 / 7 < hi < 0.65
    assert s["quantiles_reached"]["impulse_total_Ns"]["q50"] == 25.0
    assert s["quantiles_reached"]["retrieval_time_s"]["q50"] == 1.0  # hours
    w = s["worst"]
    assert [r["sample"] for r in w["highest_impulse"]] == [1, 7]
    assert [r["sample"] for r in w["lowest_min_tension"]] == [6, 2]
    assert [r["sample"] for r in w["earliest_slack"]] == [6, 2]
    assert [r["sample"] for r in w["failed"]] == [4, 5] and w["failed"][1]["error"] == "bad"
    assert w["highest_impulse"][0]["x"] == pytest.approx(1 / 7)
