"""docs/modes.md: is two modes enough?  The paper's retrievals with the assumed-modes
tether of several mode counts (`solve.simulate_assumed_modes`), A1-A8's `simulate`
beside them (`tether-jax mode-study`, `tether-jax mode-study-report`; issue 17).

`run_study` runs one scenario at each mode count into a JSON file, one case at a time
(a finished case is kept, so an interrupted study resumes); `write_report` copies the
studies to docs/figures/modes/<scenario>.json with a plot and renders the page from every
study there, so it can be regenerated without the runs.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path

from ..io import write_bytes_atomic
from ..model import assumed_modes as am
from ..model import get_scenario, paper_params
from ..plots import figure_for_file
from ..solve import (
    ASSUMED_MODES_SUMMARY_NAMES,
    SolverConfig,
    Status,
    simulate,
    simulate_assumed_modes,
)
from ._markdown import table

STUDY_FORMAT = "tether_jax.modes/1"
DEFAULT_COUNTS = ((2, 2), (3, 3), (4, 4), (6, 4))

# what a user reads, with its unit and format, in the order of the tables
QUANTITIES = (
    ("impulse_total_Ns", "total impulse [N s]", ".1f"),
    ("impulse_alpha_Ns", "impulse T_alpha [N s]", ".1f"),
    ("impulse_gamma_Ns", "impulse T_gamma [N s]", ".1f"),
    ("impulse_c_Ns", "impulse T_c [N s]", ".1f"),
    ("min_tension_below_3km_N", "min end tension below 3 km [N]", ".4f"),
    ("mean_tension_below_3km_N", "mean end tension below 3 km [N]", ".4f"),
    ("min_tension_N", "min end tension [N]", ".4f"),
    ("final_length_m", "final length [m]", ".1f"),
    ("slack_length_m", "slack length [m]", ".1f"),
    ("retrieval_time_s", "retrieval time [s]", ".1f"),
    ("max_abs_alpha_minus_pi_rad", "peak \\|alpha - pi\\| [deg]", ".3f"),
    ("max_abs_gamma_rad", "peak \\|gamma\\| [deg]", ".3f"),
    ("final_abs_alpha_minus_pi_rad", "final \\|alpha - pi\\| [deg]", ".4f"),
)
_DEGREES = {k for k, _, _ in QUANTITIES if k.endswith("_rad")}


def _label(counts) -> str:
    return f"({counts[0]}, {counts[1]})"


def _jsonable(v):
    v = float(v)
    return v if math.isfinite(v) else None


def study_name(scenario: str, slack_criterion: str | None = None) -> str:
    """The study's name: the scenario, with "-<criterion>" when the slack criterion is
    not the scenario's own (e.g. "fig3-end_strain")."""
    return scenario if slack_criterion is None else f"{scenario}-{slack_criterion}"


def run_study(
    scenario: str,
    path,
    counts=DEFAULT_COUNTS,
    *,
    slack_criterion: str | None = None,
    progress: bool = True,
) -> dict:
    """Run `scenario` (paper parameters, default solver) with A1-A8 and with the
    assumed-modes tether at each (n, p) of `counts`, into the JSON file `path`.

    A case already in the file (same study) is not run again.

    Args:
        scenario: a scenario name ("fig2", "fig3", "fig4").
        path: the study's JSON file.
        counts: (n, p) pairs.
        slack_criterion: None (the scenario's), or a `ModelOptions.slack_criterion`
            replacing it (Fig. 3 stops at "c1" by default, the paper's literal criterion).
        progress: one line per case.

    Returns:
        The study dict: {"format", "scenario" (the study's name, `study_name`), "cases":
        {label: {"status", "steps", "seconds", "summary", "size"}}} with label "A1-A8" or
        "(n, p)".

    Raises:
        ValueError: an unknown scenario, slack criterion or invalid mode counts.
    """
    path = Path(path)
    sc = get_scenario(scenario)
    if slack_criterion is not None:
        sc = get_scenario(
            scenario, options=dataclasses.replace(sc.options, slack_criterion=slack_criterion)
        )
    name = study_name(scenario, slack_criterion)
    params = paper_params()
    modes = [am.ModeCounts(int(n), int(p)) for n, p in counts]
    study = json.loads(path.read_text()) if path.exists() else None
    if study is None or study.get("scenario") != name:
        study = {"format": STUDY_FORMAT, "scenario": name, "cases": {}}
    study["slack_criterion"] = sc.options.slack_criterion
    cfg = SolverConfig()
    study["solver"] = {"rtol": float(cfg.rtol), "atol": float(cfg.atol)}
    todo = [("A1-A8", None)] + [(_label((m.n, m.p)), m) for m in modes]
    for label, m in todo:
        if label in study["cases"]:
            continue
        t = time.perf_counter()
        if m is None:
            r = simulate(params, sc, config=cfg)
            status, steps = int(r.status), int(r.stats["num_steps"])
            summary = {k: _jsonable(r.summary[k]) for k in ASSUMED_MODES_SUMMARY_NAMES}
            bands = None
        else:
            r = simulate_assumed_modes(params, sc, m, cfg)
            status, steps = r.status, r.steps
            summary = {k: _jsonable(v) for k, v in r.summary.items()}
            bands = amplitude_bands(r.history, am.coordinate_names(m)[2:])
        sec = time.perf_counter() - t
        study["cases"][label] = {
            "status": Status(status).key,
            "steps": steps,
            "seconds": round(sec, 1),
            "summary": summary,
            "size": None if m is None else m.size,
            "amplitude_bands": bands,
        }
        write_bytes_atomic(path, json.dumps(study, indent=1).encode())
        if progress:
            print(
                f"  {name} {label}: {Status(status).key}, {steps} steps, {sec:.0f} s, "
                f"impulse {summary['impulse_total_Ns']:.1f} N s",
                flush=True,
            )
    return study


# length bands [m] of the amplitude table: (upper, lower)
BANDS = (
    (100e3, 50e3),
    (50e3, 20e3),
    (20e3, 10e3),
    (10e3, 5e3),
    (5e3, 2e3),
    (2e3, 1e3),
    (1e3, 250.0),
)


def amplitude_bands(history: dict, names) -> dict:
    """The largest |value| of each elastic coordinate (per unit length) in each length
    band of `BANDS` (None where the run did not reach the band).

    Args:
        history: an `AssumedModesRun.history`.
        names: the elastic coordinates' names.

    Returns:
        {name: [max per band]}.
    """
    L = history["L"]
    out = {}
    for k in names:
        x = abs(history[k])
        row = []
        for hi, lo in BANDS:
            sel = (L <= hi) & (L >= lo)
            row.append(float(x[sel].max()) if sel.any() else None)
        out[k] = row
    return out


def amplitude_table(study: dict) -> str:
    """The largest elastic amplitudes per length band at the largest mode count run.

    Args:
        study: a study dict.

    Returns:
        Markdown ('' without amplitude bands).
    """
    modal = _mode_labels(study)
    case = study["cases"][modal[-1]] if modal else None
    if not case or not case.get("amplitude_bands"):
        return ""
    head = ["coordinate", *(f"{hi / 1e3:g}-{lo / 1e3:g} km" for hi, lo in BANDS)]
    rows = [
        [k, *("-" if v is None else f"{v:.1e}" for v in vals)]
        for k, vals in case["amplitude_bands"].items()
    ]
    return (
        f"Largest |amplitude| (per unit length) in each length band at {modal[-1]}: the "
        f"laws see the first two modes per plane only.\n\n" + table(head, rows)
    )


def _comparable(a: dict, b: dict, key: str) -> bool:
    """The minimum tension of a run that ended slack is 0 by definition: no change."""
    return not (key == "min_tension_N" and "slack" in (a["status"], b["status"]))


def _change(a: dict, b: dict, key: str) -> str:
    va, vb = _value(a, key), _value(b, key)
    if not _comparable(a, b, key):
        return "n/a (slack)"
    if va is None or vb is None or va == 0:
        return "n/a"
    return f"{100 * (vb - va) / abs(va):+.2f} %"


def _value(case: dict, key: str):
    v = case["summary"].get(key)
    if v is None:
        return None
    return math.degrees(v) if key in _DEGREES else v


def _fmt(v, spec) -> str:
    return "n/a" if v is None else f"{v:{spec}}"


def _mode_labels(study: dict) -> list[str]:
    keys = [k for k in study["cases"] if k != "A1-A8"]
    return sorted(keys, key=lambda k: tuple(int(x) for x in k.strip("()").split(",")))


def study_table(study: dict) -> str:
    """The quantities at each mode count, A1-A8 first, and the change from (2, 2) to the
    largest count run.

    Args:
        study: a study dict (`run_study`).

    Returns:
        Markdown.
    """
    labels = ["A1-A8", *_mode_labels(study)]
    labels = [k for k in labels if k in study["cases"]]
    modal = [k for k in labels if k != "A1-A8"]
    head = ["quantity", *labels]
    if len(modal) >= 2:
        head.append(f"{modal[-1]} vs {modal[0]}")
    rows = []
    for key, name, spec in QUANTITIES:
        vals = [_value(study["cases"][k], key) for k in labels]
        if all(v is None for v in vals):
            continue
        row = [name, *(_fmt(v, spec) for v in vals)]
        if len(modal) >= 2:
            row.append(_change(study["cases"][modal[0]], study["cases"][modal[-1]], key))
        rows.append(row)
    rows.append(
        ["status", *(study["cases"][k]["status"] for k in labels)] + [""] * (len(modal) >= 2)
    )
    rows.append(
        ["solver steps", *(str(study["cases"][k]["steps"]) for k in labels)]
        + [""] * (len(modal) >= 2)
    )
    rows.append(
        ["wall time [s]", *(_fmt(study["cases"][k]["seconds"], ".0f") for k in labels)]
        + [""] * (len(modal) >= 2)
    )
    return table(head, rows)


def plot_study(study: dict, path: Path) -> Path:
    """The relative change of each quantity from (2, 2) against the number of
    coordinates, and A1-A8's offset from (2, 2).

    Args:
        study: a study dict.
        path: the image file.

    Returns:
        `path`.
    """
    modal = _mode_labels(study)
    sizes = [study["cases"][k]["size"] for k in modal]
    fig = figure_for_file(figsize=(7, 4), layout="constrained")
    ax = fig.subplots()
    for key, name, _ in QUANTITIES[:7]:
        base = _value(study["cases"][modal[0]], key)
        vals = [_value(study["cases"][k], key) for k in modal]
        if base in (None, 0) or any(v is None for v in vals):
            continue
        rel = [100 * (v - base) / abs(base) for v in vals]
        (line,) = ax.plot(sizes, rel, "o-", ms=4, label=name.replace("\\|", "|"))
        a = _value(study["cases"].get("A1-A8", {"summary": {}}), key)
        if a is not None:
            ax.plot([sizes[0]], [100 * (a - base) / abs(base)], "x", color=line.get_color())
    ax.axhline(0.0, color="k", lw=0.6)
    ax.set_xticks(sizes, [f"{k}\n{s}" for k, s in zip(modal, sizes, strict=True)])
    ax.set(
        xlabel="(n, p) and number of coordinates",
        ylabel="change from (2, 2) [%]",
        title=f"{study['scenario']}: assumed modes (o) and A1-A8 (x)",
    )
    ax.legend(fontsize=6)
    fig.savefig(path, dpi=100)
    return path


_INTRO = """\
# Is two modes enough? The retrievals with more modes

<!-- generated by `tether-jax mode-study-report` (tether_jax/reports/modes_doc.py); do not edit -->

The paper keeps two transverse modes per plane and two longitudinal modes and truncates
the rigid-elastic coupling at first order. The assumed-modes tether
(`tether_jax/model/assumed_modes.py`, docs/model.md "Assumed-modes model with any number
of modes") has n transverse modes per plane and p longitudinal ones, with its equations
from the energies by autodiff, exact in the coordinates, and the reel-in derived (not
taken from A1-A8). In a retrieval (`tether_jax/model/assumed_modes_system.py`,
`tether_jax.solve.simulate_assumed_modes`) it gets the paper's length laws, thrusters
and subsatellite drag: the laws see the paper's coordinates (the first two modes per
plane, C1, and C2 = the sum of the higher longitudinal modes, so that C1 + C2 is the
subsatellite's stretch), and the thrusts and the drag act on the subsatellite by virtual
work. At (2, 2) and zero elastic amplitude its field equals A1-A8's with thrusters, drag
and the closed-loop laws to round-off (`tests/test_assumed_modes.py`).

The columns: A1-A8 (`simulate`, its monitors sample extrema inside each step), then the
assumed-modes tether at each (n, p) (one diffrax solve, Dopri8, rtol 1e-6, atol 1e-8,
extrema over the accepted steps, means the theta-average over the steps below 3 km).
The scenario's eight initial coordinates start the first two modes of each plane and
C1, C2; the higher modes start at rest. The last column is the change from (2, 2) to
the largest count run: how far the numbers move with more modes. The difference
between A1-A8 and (2, 2) is the terms the paper drops (tests/test_lagrangian.py,
`documented_omissions`, and docs/model.md, the reel-in terms).

What the study can and cannot say. The laws are the paper's, designed on two modes
per plane: Eqs. 13 and 15 damp A1, A2 and B1, B2 and see nothing of the higher modes,
which the pitch and roll motion and the reel-in coupling force like the first two. The
numbers below are therefore those of the paper's controller on a tether with more
modes, not of a controller designed for it. The retrieval code at n, p >= 3 is the same
autodiff derivation as at (2, 2) (checked there against A1-A8 term by term, and at fixed
length against the bead chain for every count); no independent variable-length
reference exists yet for more modes. The Fig. 3 study is run with its own criterion
("c1": the paper's literal "C1 becomes zero", the shuttle end's linear strain) and with
the end-strain criterion (bowing included), because with more transverse modes the two
part: the bowing strain at the shuttle end grows with the higher modes' slopes.

A controller for more modes can be tuned on this tether: a sweep spec with
`modes = "3x3"` (any NxP) runs every sample on it (`tether-jax sweep`, the batched
`tether_jax.solve.simulate_assumed_modes_batch`, the same summary as a single run to the
solver's tolerance), and `tether-jax tune` on that spec tunes the gains on it (the
differentiable solve `tuning.solve_case(..., modes)`; gradients checked against central
differences in tests/test_assumed_modes.py).

Studies on this page (2-core development machine, paper parameters):

```
tether-jax mode-study fig2 fig4 fig3 --counts 2x2,3x3,4x4,6x4
tether-jax mode-study fig3 --slack-criterion end_strain --counts 2x2,3x3,4x4,6x4
tether-jax mode-study-report out/modes/*.json      # this page
```

"""


def render(studies: list[dict], report: Path, figures: Path) -> str:
    """The text of docs/modes.md.

    Args:
        studies: the study dicts.
        report: the Markdown file (image links are relative to it).
        figures: the folder of the studies and plots.

    Returns:
        The Markdown text.
    """
    parts = [_INTRO]
    for s in studies:
        parts.append(f"## {s['scenario']}\n\n")
        parts.append(study_table(s))
        amp = amplitude_table(s)
        if amp:
            parts.append("\n" + amp)
        img = figures / f"{s['scenario']}.png"
        if img.exists():
            parts.append(f"\n![{s['scenario']}]({os.path.relpath(img, report.parent)})\n")
        parts.append("\n")
    parts.append(_findings(studies))
    parts.append(_conclusions(studies))
    return "".join(parts)


# the paper's conclusion each study tests: (its words, "reach" = retrieves to the final
# length without slack, or "slack" = the tether goes slack; docs/reproduction.md)
_CLAIMS = {
    "fig2": ("the thrusters alone (Eqs. 13, 15, 18) retrieve 100 km -> 250 m taut", "reach"),
    "fig3": (
        "the length-rate law alone (Eq. 17) cannot finish: the tether goes slack (C1 = 0; "
        "at about 6 km in the paper)",
        "slack",
    ),
    "fig3-end_strain": (
        "the length-rate law alone (Eq. 17) cannot finish, slack read as an end strain "
        "reaching 0 (bowing included)",
        "slack",
    ),
    "fig4": ("the mixed strategy (Eq. 17, then thrusters) retrieves to 250 m taut", "reach"),
}


def _outcome(case: dict) -> str:
    s = case["summary"]
    if case["status"] == "slack" and s.get("slack_length_m") is not None:
        return f"slack at {s['slack_length_m'] / 1e3:.2f} km"
    if case["status"] == "reached_final_length":
        return f"reaches {s['final_length_m']:.0f} m"
    return case["status"]


def _holds(case: dict, kind: str) -> bool:
    return case["status"] == ("reached_final_length" if kind == "reach" else "slack")


def _conclusions(studies: list[dict]) -> str:
    """The paper's conclusion per study, and whether it holds at each mode count."""
    rows, held, broke = [], [], []
    labels = sorted(
        {k for s in studies for k in _mode_labels(s)},
        key=lambda k: tuple(int(x) for x in k.strip("()").split(",")),
    )
    for s in studies:
        claim = _CLAIMS.get(s["scenario"])
        if claim is None or len(_mode_labels(s)) < 2:
            continue
        text, kind = claim
        c = s["cases"]
        cells = []
        for k in ["A1-A8", *labels]:
            if k not in c:
                cells.append("-")
                continue
            cells.append(f"{'yes' if _holds(c[k], kind) else '**no**'}: {_outcome(c[k])}")
        rows.append(f"| {s['scenario']} | {text} | " + " | ".join(cells) + " |")
        more = [k for k in _mode_labels(s)[1:]]
        (held if all(_holds(c[k], kind) for k in more) else broke).append(s["scenario"])
    if not rows:
        return ""
    head = "| study | the paper's conclusion | A1-A8 | " + " | ".join(labels) + " |"
    sep = "|---" * (3 + len(labels)) + "|"
    out = [
        "## The paper's conclusions with more modes\n\n",
        "Whether each retrieval ends as the paper says (yes / **no**), and how it ends,"
        " with the paper's laws unchanged:\n\n",
        "\n".join([head, sep, *rows]) + "\n\n",
    ]
    if held:
        out.append(
            f"Holds at every larger count: {', '.join(held)} (for the slack studies: "
            "the tether still goes slack, but at the lengths in the row, a larger, not a "
            "smaller, failure than two modes show).\n\n"
        )
    if broke:
        out.append(
            f"Does not hold at every larger count: {', '.join(broke)}. The paper's "
            "controller sees two modes per plane; with more, the modes it does not see grow "
            "(the amplitude tables) until the tether goes slack, so its success in these "
            "retrievals rests on the two-mode truncation. A controller for the tether with "
            "more modes can be tuned on it (a spec's `modes`, above).\n"
        )
    return "".join(out) + "\n"


def _status_line(study: dict, modal: list[str]) -> str:
    c = study["cases"]
    base = c[modal[0]]
    changed = [k for k in modal[1:] if c[k]["status"] != base["status"]]
    if not changed:
        return ""
    parts = []
    for k in changed:
        s = c[k]["summary"]
        where = ""
        if c[k]["status"] == "slack" and s.get("slack_length_m") is not None:
            where = f" at L = {s['slack_length_m'] / 1e3:.2f} km"
        parts.append(f"{k} ends {c[k]['status']}{where}")
    return f" Where {modal[0]} ends {base['status']}, " + "; ".join(parts) + "."


def _growth_line(study: dict, modal: list[str]) -> str:
    """How the elastic coordinates the laws do not see grow (from the amplitude bands)."""
    case = study["cases"][modal[-1]]
    bands = case.get("amplitude_bands") or {}
    n = int(modal[-1].strip("()").split(",")[0])
    unseen = [f"{x}{m}" for x in "AB" for m in range(3, n + 1)]
    out = []
    for k in unseen:
        vals = [v for v in bands.get(k, []) if v is not None]
        if len(vals) >= 2 and vals[0] > 0:
            out.append(f"{k} {vals[0]:.1e} -> {vals[-1]:.1e}")
    if not out:
        return ""
    seen = [v for k in ("A1", "A2", "B1", "B2") for v in [bands.get(k, [None])[-1]] if v]
    tail = f" (the controlled A1..B2 end at <= {max(seen):.1e})" if seen else ""
    return (
        f" The transverse modes the laws do not see grow from the first length band to the "
        f"last: {', '.join(out)}{tail}."
    )


def _findings(studies: list[dict]) -> str:
    lines = ["## What the numbers say\n\n"]
    for s in studies:
        modal = _mode_labels(s)
        if len(modal) < 2:
            continue
        c = s["cases"]
        moves = []
        for key, name, _ in QUANTITIES[:8]:
            a, b = _value(c[modal[0]], key), _value(c[modal[-1]], key)
            if a not in (None, 0) and b is not None and _comparable(c[modal[0]], c[modal[-1]], key):
                moves.append((abs(b - a) / abs(a), name, a, b))
        moves.sort(reverse=True)
        text = f"- **{s['scenario']}**:"
        if moves:
            top = moves[0]
            small = [m for m in moves if m[0] < 0.01]
            text += (
                f" from {modal[0]} to {modal[-1]} the largest move is "
                f"{top[1].replace(chr(92), '')} ({_fmt(top[2], '.4g')} -> {_fmt(top[3], '.4g')}, "
                f"{100 * top[0]:.1f} %); {len(small)} of {len(moves)} of the impulses, "
                f"tensions and lengths compared move by less than 1 %."
            )
        text += _status_line(s, modal)
        a18 = c.get("A1-A8")
        if a18 is not None:
            va, v2 = _value(a18, "impulse_total_Ns"), _value(c[modal[0]], "impulse_total_Ns")
            if va and v2:
                d = 100 * (va - v2) / v2
                text += f" A1-A8's total impulse differs from (2, 2)'s by {d:+.2f} %."
        text += _growth_line(s, modal)
        if moves:
            worst = moves[0][0]
            status_changed = any(c[k]["status"] != c[modal[0]]["status"] for k in modal[1:])
            if worst < 0.05 and not status_changed:
                text += (
                    f" Verdict: the two-mode result survives (every move < {100 * worst:.1f} %)."
                )
            else:
                text += (
                    f" Verdict: with the paper's laws the two-mode result does not survive more "
                    f"modes (a {100 * worst:.0f} % move"
                    f"{', and the run ends differently' if status_changed else ''})."
                )
        lines.append(text + "\n")
    return "".join(lines) + "\n"


def write_report(studies: list[Path], report: Path, figures: Path) -> Path:
    """Copy the studies (if any) into `figures` with their plots, then render `report`
    from every study there.

    Args:
        studies: study JSON files (may be empty: re-render from `figures`).
        report: the Markdown file.
        figures: the folder of the studies and plots.

    Returns:
        `report`.
    """
    figures.mkdir(parents=True, exist_ok=True)
    for path in studies:
        s = json.loads(Path(path).read_text())
        write_bytes_atomic(figures / f"{s['scenario']}.json", json.dumps(s, indent=1).encode())
    loaded = [json.loads(p.read_text()) for p in sorted(figures.glob("*.json"))]
    for s in loaded:
        if len(_mode_labels(s)) >= 1:
            plot_study(s, figures / f"{s['scenario']}.png")
    text = render(loaded, report, figures)
    report.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(report, text.encode())
    return report


__all__ = ["DEFAULT_COUNTS", "QUANTITIES", "STUDY_FORMAT", "render", "run_study", "write_report"]
