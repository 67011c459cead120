"""CLI: JSON output keys, bad input -> one-line error and exit code 2 (no traceback)."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from tether_jax.cli import main


def _run(args):
    return subprocess.run(
        [sys.executable, "-m", "tether_jax.cli", *args], capture_output=True, text=True, timeout=300
    )


@pytest.mark.parametrize(
    "args, needle",
    [
        (["simulate", "fig9"], "unknown scenario 'fig9'"),
        (["simulate", "fig2", "--rtol", "abc"], "not a number"),
        (["simulate", "fig2", "--rtol", "-1"], "must be > 0"),
        (["simulate", "fig2", "--max-steps", "1.5"], "not an integer"),
        (["modes", "--length", "0"], "--length must lie in (0, 100000]"),
        (["modes", "--length", "2e5"], "--length must lie in (0, 100000]"),
        (["modes", "--length", "nan"], "not a finite number"),
        (["modes"], "required"),
        (["frobnicate"], "invalid choice"),
        (["sweep", "missing.toml"], "missing.toml: no such file"),
    ],
)
def test_bad_input_is_one_line_exit_2(args, needle):
    r = _run(args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0]


def test_simulate_json_keys(tmp_path, capsys):
    # a deliberately truncated run (max-steps) exercises the whole output path quickly
    rc = main(["simulate", "fig2", "--json", "--max-steps", "300", "--out", str(tmp_path)])
    assert rc == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "status",
        "retrieval_time_s",
        "impulse_Ns",
        "min_tension_N",
        "min_tension_below_3km_N",
        "slack_length_m",
        "max_abs_alpha_minus_pi_deg",
        "max_abs_gamma_deg",
    ):
        assert key in out
    assert set(out["impulse_Ns"]) >= {"alpha", "gamma", "c", "total"}
    assert out["status"] == "solver_failure"  # 300 steps cannot reach 250 m
    assert (tmp_path / "fig2" / "summary.json").exists()
    from tether_jax.io import read_history_csv

    hist = read_history_csv(tmp_path / "fig2" / "history.csv")
    from tether_jax.solve import HISTORY_NAMES

    assert list(hist) == list(HISTORY_NAMES)  # every row, the swing envelope included
    assert hist["L"][0] == pytest.approx(100e3) and hist["t"][0] == 0.0
    assert np.all(np.diff(hist["t"]) > 0) and np.all(np.diff(hist["L"]) < 0)
    assert hist["alpha_minus_pi"][0] == pytest.approx(np.radians(15.0))
    assert (tmp_path / "fig2" / "fig2.png").stat().st_size > 10_000


def test_simulate_prints_the_summary_before_writing_the_files(tmp_path):
    """`run_preset` hands the summary over as soon as the retrieval is done (the CLI
    prints it there: what "time to the summary" counts), then writes the files."""
    from tether_jax.reports import run_preset
    from tether_jax.solve import SolverConfig

    seen = []

    def on_summary(summary):
        seen.append((summary["status"], (tmp_path / "fig2" / "history.csv").exists()))

    summary, folder = run_preset(
        "fig2", SolverConfig(max_steps=300, progress=False), tmp_path, on_summary=on_summary
    )
    assert seen == [(summary["status"], False)]
    assert (folder / "history.csv").exists() and (folder / "fig2.png").exists()


def test_modes_json(capsys):
    # independent references: fixed-length frequencies (notes sec. 4 table, 250 m) and
    # the exact static tensions 3 m_s w^2 L (subsatellite), + 1.5 rho_t w^2 L^2 (shuttle)
    assert main(["modes", "--length", "250", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["length_m"] == 250.0
    f = out["frequencies"]
    assert set(f) == {
        "pitch",
        "roll",
        "inplane_1",
        "inplane_2",
        "outofplane_1",
        "outofplane_2",
        "longitudinal_1",
        "longitudinal_2",
    }
    assert f["pitch"] == pytest.approx(3**0.5, rel=1e-4)
    assert f["roll"] == pytest.approx(2.0, rel=1e-4)
    assert f["inplane_1"] == pytest.approx(175.3, rel=2e-3)
    assert f["longitudinal_2"] == pytest.approx(57793, rel=1e-3)
    w2, L, rho_t = 1.1e-3**2, 250.0, 6.554e-4
    assert out["tension_N"]["subsatellite"] == pytest.approx(3 * 170 * w2 * L, rel=1e-3)
    assert out["tension_N"]["shuttle"] == pytest.approx(
        3 * 170 * w2 * L + 1.5 * rho_t * w2 * L**2, rel=1e-3
    )


def test_importing_the_package_does_not_start_jax():
    """`--cpu-devices N` (sweep, tune) sets jax_num_cpu_devices, which JAX accepts only
    before its backend starts: no module may create a JAX array at import time."""
    code = (
        "import importlib, pkgutil, tether_jax\n"
        "for m in pkgutil.iter_modules(tether_jax.__path__):\n"
        "    importlib.import_module('tether_jax.' + m.name)\n"
        "from jax._src import xla_bridge\n"
        "assert not xla_bridge._backends, 'a JAX backend started at import'\n"
        "import jax\n"
        "jax.config.update('jax_num_cpu_devices', 2)\n"
        "assert len(jax.devices()) == 2\n"
    )
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]


def test_sweep_uses_every_usable_core_by_default(monkeypatch):
    """Without --cpu-devices, `sweep` splits the CPU into one JAX device per
    core the process may use, at most one per 4 samples of a chunk; a count forced by
    XLA_FLAGS, or an accelerator platform, is left alone; and JAX accepts the count."""
    from tether_jax.cli import _args

    monkeypatch.delenv("XLA_FLAGS", raising=False)
    monkeypatch.delenv("JAX_PLATFORMS", raising=False)
    monkeypatch.setattr(_args.os, "sched_getaffinity", lambda pid: {0, 1, 2, 3}, raising=False)
    assert _args.usable_cpus() == 4
    assert _args.default_cpu_devices(None) == 4
    assert _args.default_cpu_devices(256) == 4
    assert _args.default_cpu_devices(16) == 4
    assert _args.default_cpu_devices(8) == 2  # 4 rows per device at least
    assert _args.default_cpu_devices(4) == 1
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=3")
    assert _args.default_cpu_devices(256) is None
    monkeypatch.delenv("XLA_FLAGS")
    monkeypatch.setenv("JAX_PLATFORMS", "cuda")
    assert _args.default_cpu_devices(256) is None
    code = (
        "import os, jax\n"
        "from tether_jax.cli import _args\n"
        "n = _args.default_cpu_devices(10_000)\n"
        "_args.set_cpu_devices(n, default=True)\n"
        "assert len(jax.devices()) == len(os.sched_getaffinity(0)), jax.devices()\n"
        "_args.set_cpu_devices(n + 1, default=True)  # JAX started: the default is kept\n"
        "assert len(jax.devices()) == n\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]


def test_sweep_command_splits_the_cpu_before_jax_starts(tmp_path):
    """`tether-jax sweep SPEC` picks its devices before anything starts JAX (loading a
    spec does): with the default flags the run has one device per usable core (at most
    one per 4 samples of the spec's chunk), and `--cpu-devices 1` gives one."""
    code = (
        "import os, sys, jax\n"
        "from tether_jax import sweep\n"
        "from tether_jax.cli import build_parser\n"
        "from tether_jax.cli._sweep import choose_devices, spec_chunk\n"
        "args = build_parser().parse_args(['sweep', sys.argv[1], *sys.argv[2:]])\n"
        "choose_devices(args)\n"
        "spec = sweep.load_spec(args.spec)\n"
        "assert spec_chunk(args.spec) == spec.chunk == 16\n"
        "print(len(jax.devices()))\n"
    )
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "JAX_PLATFORMS")}
    spec = "examples/sweeps/fig4-dispersions.toml"
    for extra, expect in (([], min(len(os.sched_getaffinity(0)), 4)), (["--cpu-devices", "1"], 1)):
        r = subprocess.run(
            [sys.executable, "-c", code, spec, *extra], capture_output=True, text=True, env=env
        )
        assert r.returncode == 0, r.stderr[-2000:]
        assert int(r.stdout.split()[-1]) == expect


@pytest.mark.parametrize(
    "argv, message",
    [
        (["optimal", "fig9"], "unknown scenario 'fig9'"),
        (["optimal", "fig2", "--starts", "paper,best"], "takes some of paper,zero,random"),
        (["optimal", "fig2", "--grids", "12,1"], "at least 2 knots"),
        (["optimal", "fig2", "--knots", "0"], "--knots"),
        (["optimal-report", "no-such-study.json"], "no such optimal-thrust study file"),
    ],
)
def test_optimal_bad_input_is_one_line_and_exit_2_before_any_compute(capsys, argv, message):
    from tether_jax.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
