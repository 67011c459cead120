"""The committed docs/reproduction.md (and the README's table) is what the code produces.

Rendered from this session's simulations (the shared fixtures, package-default solver
settings, as `tether-jax reproduce` uses) and compared with the committed files: the
text must match with every number within 0.5 % (different CPUs may round the last
printed digit differently; anything larger is a stale report).
"""

import re
from pathlib import Path

import pytest

import tether_jax as tj
from tether_jax.reports import reproduction as report

ROOT = Path(__file__).resolve().parents[1]
NUM = re.compile(r"-?\d[\d,]*\.?\d*(?:e[-+]?\d+)?")


def _same(expected: str, actual: str, rel=5e-3):
    skel_e, skel_a = NUM.sub("#", expected), NUM.sub("#", actual)
    assert skel_e == skel_a, "report text differs: run `tether-jax reproduce` and commit"
    for a, b in zip(NUM.findall(expected), NUM.findall(actual), strict=True):
        x, y = float(a.replace(",", "")), float(b.replace(",", ""))
        assert x == pytest.approx(y, rel=rel, abs=1e-12), (a, b)


@pytest.fixture(scope="module")
def summaries(fig2_result, fig3_result, fig4_result, eq18_result):
    out = {}
    for name, r in (
        ("fig2", fig2_result),
        ("fig3", fig3_result),
        ("fig4", fig4_result),
        ("fig2-eq18", eq18_result),
    ):
        out[name] = tj.summary_to_json(r) | {"scenario": name}
    return out


def test_committed_report_matches_code(summaries, paper):
    extras = {}
    for key, crit in (("fig3_end_strain", "end_strain"), ("fig3_linear", "linear")):
        sc = tj.get_scenario("fig3", options=tj.ModelOptions(slack_criterion=crit))
        extras[key] = tj.summary_to_json(tj.simulate(paper, sc))["slack_length_m"]
    figures = {n: f"figures/{n}/{n}.png" for n in summaries}
    text = report.render(summaries, figures, extras)
    _same((ROOT / "docs" / "reproduction.md").read_text(), text)


def test_readme_table_matches_code(summaries):
    readme = (ROOT / "README.md").read_text()
    block = readme.split(report.README_START, 1)[1].split(report.README_END, 1)[0].strip()
    _same(block, report.readme_table(summaries))


def test_committed_tuning_report_is_what_its_generator_writes(monkeypatch):
    """docs/tuning.md is rendered from the committed per-scenario summary.json files
    (`tether-jax tune-report`); re-rendering them gives the committed text."""
    from tether_jax.reports.tuning_doc import render_report

    monkeypatch.chdir(ROOT)  # the report's paths are relative to the repository
    text = render_report(Path("docs/tuning.md"), Path("docs/figures/tuning"))
    assert text == (ROOT / "docs" / "tuning.md").read_text()


def test_plots_leave_the_backend_alone_and_save_without_pyplot(tmp_path):
    """Importing tether_jax.plots does not choose matplotlib's backend (a notebook keeps
    its inline one); saving a figure needs no display and changes no backend."""
    import os
    import subprocess
    import sys

    code = (
        "import matplotlib; matplotlib.use('svg'); import numpy as np\n"
        "from tether_jax import plots\n"
        "assert matplotlib.get_backend() == 'svg', matplotlib.get_backend()\n"
        "h = {k: np.linspace(0, 1, 5) for k in ('t', 'L', 'alpha_minus_pi', 'gamma', 'C1',"
        " 'C2', 'A1', 'A2', 'B1', 'B2', 'T_alpha', 'T_gamma', 'T_c', 'tension_shuttle',"
        " 'tension_subsatellite')}\n"
        f"plots.save_retrieval_figure(h, {str(tmp_path / 'f.png')!r}, title='x')\n"
        "assert matplotlib.get_backend() == 'svg'\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "MPLBACKEND"}
    env["TETHER_JAX_CACHE_DIR"] = "off"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
