"""docs/modes.md (issue 17): the mode-count study's table and page, and its command's
bad input.  The studies themselves (whole retrievals at several mode counts) are run by
`tether-jax mode-study`; here the committed page must be what the committed studies
render, and the table's arithmetic is checked on a hand-made study."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from tether_jax.reports import modes_doc

ROOT = Path(__file__).resolve().parents[1]


def _case(impulse, tmin, size, status="reached_final_length"):
    keys = [k for k, _, _ in modes_doc.QUANTITIES]
    summary = dict.fromkeys(keys)
    summary.update(impulse_total_Ns=impulse, min_tension_below_3km_N=tmin, max_abs_gamma_rad=0.01)
    return {"status": status, "steps": 100, "seconds": 1.0, "summary": summary, "size": size}


def test_table_lists_every_count_and_the_change_from_2_2():
    """Columns A1-A8, then the counts in order whatever the file's order; the last column
    is (largest - (2, 2)) / (2, 2); quantities that no case has are left out; angles in
    degrees."""
    study = {
        "scenario": "fig4",
        "cases": {
            "(4, 4)": _case(95.0, 1.5, 14),
            "A1-A8": _case(101.0, 2.0, None),
            "(2, 2)": _case(100.0, 2.0, 8),
            "(3, 3)": _case(98.0, 1.8, 11),
        },
    }
    text = modes_doc.study_table(study)
    head = text.splitlines()[0]
    assert head.index("A1-A8") < head.index("(2, 2)") < head.index("(3, 3)") < head.index("(4, 4)")
    assert "(4, 4) vs (2, 2)" in head
    rows = {r.split("|")[1].strip(): r for r in text.splitlines()[2:]}
    assert rows["total impulse [N s]"].rstrip(" |").endswith("-5.00 %")
    assert rows["min end tension below 3 km [N]"].rstrip(" |").endswith("-25.00 %")
    gamma = next(r for r in text.splitlines() if "gamma" in r)
    assert "0.573" in gamma  # 0.01 rad
    assert "slack length [m]" not in rows


def test_conclusions_table_marks_each_count():
    """The paper's conclusion per study, held (yes) or not (**no**) at each count: a
    retrieval that should reach 250 m and goes slack at (4, 4) breaks it; a slack study
    holds while every count goes slack, its slack length printed."""
    reach = {
        "scenario": "fig4",
        "cases": {
            "A1-A8": _case(101.0, 2.0, None),
            "(2, 2)": _case(100.0, 2.0, 8),
            "(4, 4)": _case(95.0, None, 14, status="slack"),
        },
    }
    reach["cases"]["(2, 2)"]["summary"]["final_length_m"] = 250.0
    reach["cases"]["A1-A8"]["summary"]["final_length_m"] = 250.0
    reach["cases"]["(4, 4)"]["summary"]["slack_length_m"] = 5490.0
    slack = {
        "scenario": "fig3",
        "cases": {
            k: _case(9.0, None, n, status="slack") for k, n in (("(2, 2)", 8), ("(3, 3)", 11))
        },
    }
    for k, L in (("(2, 2)", 6100.0), ("(3, 3)", 16900.0)):
        slack["cases"][k]["summary"]["slack_length_m"] = L
    text = modes_doc._conclusions([reach, slack])
    rows = {r.split("|")[1].strip(): r for r in text.splitlines() if r.startswith("| fig")}
    # the columns are every count of any study: fig4 has no (3, 3)
    assert (
        "| yes: reaches 250 m | yes: reaches 250 m | - | **no**: slack at 5.49 km |" in rows["fig4"]
    )
    assert "| - | yes: slack at 6.10 km | yes: slack at 16.90 km | - |" in rows["fig3"]
    assert "Holds at every larger count: fig3 " in text
    assert "Does not hold at every larger count: fig4." in text


def test_committed_page_is_what_the_committed_studies_render():
    """docs/modes.md equals the rendering of docs/figures/modes/*.json (no stale page)."""
    figures = ROOT / "docs" / "figures" / "modes"
    studies = [json.loads(p.read_text()) for p in sorted(figures.glob("*.json"))]
    assert studies, "no committed mode study"
    report = ROOT / "docs" / "modes.md"
    assert report.read_text() == modes_doc.render(studies, report, figures), (
        "run `tether-jax mode-study-report` and commit"
    )
    for s in studies:  # every study ran A1-A8 and at least (2, 2) and one more count
        assert "A1-A8" in s["cases"] and "(2, 2)" in s["cases"] and len(s["cases"]) >= 3


@pytest.mark.parametrize(
    "args, needle",
    [
        (["mode-study", "fig9"], "unknown scenario"),
        (["mode-study", "fig4", "--counts", "2y2"], "NxP"),
        (["mode-study", "fig4", "--counts", "0x2"], ">= 1"),
        (["mode-study-report", "no-such-study.json"], "no such mode study file"),
        (["mode-study-report", "README.md"], "not JSON"),
        (["reliability-report", "docs/figures/modes/fig4.json"], "not a tether-jax reliability"),
    ],
)
def test_mode_study_and_report_commands_refuse_bad_input_in_one_line(args, needle):
    """An unknown scenario, malformed mode counts, and a report input that is missing,
    not JSON or of another kind: one line on stderr, exit code 2, no traceback."""
    r = subprocess.run(
        [sys.executable, "-m", "tether_jax.cli", *args],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and needle in lines[0], r.stderr
