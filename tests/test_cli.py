"""CLI: JSON output keys, bad input -> one-line error and exit code 2 (no traceback)."""

import json
import subprocess
import sys

import pytest

from tether_jax.cli import main


def _run(args):
    return subprocess.run([sys.executable, "-m", "tether_jax.cli", *args], capture_output=True,
                          text=True, timeout=300)  # fmt: skip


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
    for key in ("status", "retrieval_time_s", "impulse_Ns", "min_tension_N",
                "min_tension_below_3km_N", "slack_length_m", "max_abs_alpha_minus_pi_deg",
                "max_abs_gamma_deg"):  # fmt: skip
        assert key in out
    assert set(out["impulse_Ns"]) >= {"alpha", "gamma", "c", "total"}
    assert out["status"] == "solver_failure"  # 300 steps cannot reach 250 m
    assert (tmp_path / "fig2" / "summary.json").exists()
    assert (tmp_path / "fig2" / "history.csv").exists()
    assert (tmp_path / "fig2" / "fig2.png").stat().st_size > 10_000
