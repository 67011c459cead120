"""`tether-jax reproduce`: run every paper scenario, write figures and docs/reproduction.md.

The report is generated, never hand-edited: the paper's numbers and the reasons for
each difference live here as data; our numbers come from the simulations.  Everything
here takes library objects (a `SolverConfig`, paths), never command-line arguments.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

from .. import plots
from ..io import write_bytes_atomic, write_history_csv, write_json
from ..model import ModelOptions, get_scenario, paper_params
from ..solve import HISTORY_UNITS, SolverConfig, simulate, summary_to_json

# The paper's statements, per scenario: (key, label, paper value as text, numeric or None)
PAPER = {
    "fig2": [
        ("retrieval_time_h", "retrieval time 100 km -> 250 m [h]", "approx. 4.2", 4.2),
        ("impulse_total_Ns", "total impulse [N s]", "500,000 (OCR; read 50,000)", 50_000.0),
        ("mean_tension_below_3km_N", "mean tension below 3 km [N]", "approx. 2", 2.0),
        ("min_tension_below_3km_N", "min tension below 3 km [N]", "'nonzero'", None),
        ("max_abs_alpha_minus_pi_deg", "peak |alpha - pi| [deg]", "15 (initial)", 15.0),
        ("max_abs_gamma_deg", "peak |gamma| [deg]", "1 (initial)", 1.0),
        ("slack_length_m", "slack length [m]", "none", None),
    ],
    "fig3": [
        ("slack_length_m", "slack (C1 = 0) at L [m]", "approx. 6,000", 6000.0),
        (
            "final_abs_alpha_minus_pi_deg",
            "|alpha - pi| at the stop [deg]",
            "decays (Fig. 3a)",
            None,
        ),
        ("final_abs_gamma_deg", "|gamma| at the stop [deg]", "decays (Fig. 3a)", None),
        ("impulse_total_Ns", "impulse until the stop [N s]", "not stated", None),
    ],
    "fig4": [
        ("orbits", "retrieval [orbits]", "a little less than 1.5", 1.5),
        ("retrieval_time_h", "retrieval time [h]", "about 2", 2.0),
        ("impulse_total_Ns", "total impulse [N s]", "around 10,000", 10_000.0),
        ("mean_tension_below_3km_N", "mean tension below 3 km [N]", "finite (Fig. 4e)", None),
        ("min_tension_below_3km_N", "min tension below 3 km [N]", "finite (Fig. 4e)", None),
        ("final_abs_alpha_minus_pi_deg", "final |alpha - pi| [deg]", "goes to zero", None),
        ("final_abs_gamma_deg", "final |gamma| [deg]", "goes to zero", None),
        ("max_abs_alpha_minus_pi_deg", "peak |alpha - pi| (length-rate phase) [deg]", "-", None),
        ("slack_length_m", "slack length [m]", "none", None),
    ],
    "fig2-eq18": [
        ("retrieval_time_h", "retrieval time [h]", "as Fig. 2", 4.2),
        ("impulse_total_Ns", "total impulse [N s]", "not stated", None),
        ("max_abs_alpha_minus_pi_deg", "peak |alpha - pi| [deg]", "stable (like Fig. 3a)", None),
        ("final_abs_alpha_minus_pi_deg", "final |alpha - pi| [deg]", "stable", None),
        ("min_tension_below_3km_N", "min tension below 3 km [N]", "not stated", None),
        ("slack_length_m", "slack length [m]", "'may not be a problem'", None),
    ],
}

NOTES = {
    ("fig2", "impulse_total_Ns"): (
        "The OCR prints 500,000 N s, which is impossible: three 5 N thrusters firing for "
        "the whole 4.2 h give at most 2.27e5 N s. The paper's own later text says "
        "'50,000 Ns needed when thruster control alone is used', so we read 50,000. "
        "Even that is an estimate read off Fig. 2d by the authors. Our integral of |T| is "
        "exact for the model; the quasi-static estimate of the notes (T_alpha saturated "
        "above 32 km, the floor thrust below 3 km) gives about 33,000 N s, the simplified "
        "model of Eq. 11 gives 32,000 N s, in line with ours."
    ),
    ("fig2", "mean_tension_below_3km_N"): (
        "The paper's 'approximately 2 N' is the floor 3 m_s w^2 L_T - m_s L w^2 c~^2 = "
        "1.77-1.85 N that Eq. 16 sets (notes sec. 6); ours is the mean of the two end "
        "tensions over the saved grid below 3 km."
    ),
    ("fig2", "min_tension_below_3km_N"): (
        "The undamped stiff C2 mode, excited by the initial C2 = -0.19e-3 (25 % off its "
        "equilibrium), rides on top of the floor and its relative amplitude grows as the "
        "tether shortens, so the instantaneous end tension swings around 1.85 N and dips "
        "to this minimum (over every accepted step and three dense-output points inside "
        "each) near 250 m. The paper's Fig. 2e shows the same rapid oscillation; it stays "
        "'very low but nonzero'."
    ),
}


NOTES.update(
    {
        ("fig3", "slack_length_m"): (
            "The paper stops 'when L is about 6 km, C1 becomes zero, which shows that the "
            "tether is slack somewhere along its length'; this scenario uses that criterion "
            "(`slack_criterion='c1'`). With the default end-strain criterion (either end "
            "strain, bowing included, reaching zero) the same run goes on to {fig3_end_strain} "
            "m, because the growing transverse bow adds strain at the ends; with "
            "min(C1, C1 + 3 C2) it stops at {fig3_linear} m, where the subsatellite-end linear "
            "strain vanishes first. The criterion, not the dynamics, sets the printed number."
        ),
        ("fig4", "orbits"): (
            "Phase count (notes sec. 6): ln 5/|c| + ln 2/|c| + uniform 10 km -> 250 m gives "
            "1.45 orbits; the Eq.-17 modulation above 20 km and the ramp that makes eta' "
            "continuous at L1 (docs/model.md) change it by a few per cent."
        ),
        ("fig4", "retrieval_time_h"): (
            "1.5 orbits of 95.2 min is 2.38 h; the paper's 'about 2 h' is loose. Our time is "
            "consistent with its 'a little less than 1.5 orbits'."
        ),
        ("fig4", "impulse_total_Ns"): (
            "Quasi-static estimate (notes sec. 6): 3.7 kN s (exponential 20 -> 10 km) + 3.6 kN s "
            "(constant-rate phase, T_alpha = 2 m_s w |L'|) + 0.6 kN s (floor) = 8 kN s, plus the "
            "transients at the switch-on at 20 km."
        ),
    }
)


def _ours(summary: dict) -> dict:
    imp = summary["impulse_Ns"]
    return {
        "retrieval_time_h": summary["retrieval_time_s"] / 3600.0
        if summary["retrieval_time_s"] is not None
        else None,
        "orbits": summary["orbits"],
        "impulse_total_Ns": imp["total"],
        "min_tension_below_3km_N": summary["min_tension_below_3km_N"],
        "mean_tension_below_3km_N": summary["mean_tension_below_3km_N"],
        "final_abs_alpha_minus_pi_deg": summary["final_abs_alpha_minus_pi_deg"],
        "final_abs_gamma_deg": summary["final_abs_gamma_deg"],
        "max_abs_alpha_minus_pi_deg": summary["max_abs_alpha_minus_pi_deg"],
        "max_abs_gamma_deg": summary["max_abs_gamma_deg"],
        "slack_length_m": summary["slack_length_m"],
    }


def run_preset(
    name: str,
    config: SolverConfig,
    out,
    *,
    printed_equations: bool = False,
    longitudinal: str = "full",
    on_summary=None,
) -> tuple[dict, Path]:
    """Simulate a preset scenario with the paper's parameters and write its results.

    Args:
        name: a scenario name (`tether_jax.SCENARIOS`).
        config: the solver settings.
        out: folder; the results go to out/<name>/: summary.json, history.csv, <name>.png.
        printed_equations: the paper's printed coefficients instead of the errata (the
            scenario's own slack criterion kept).
        longitudinal: "full" or "quasi_static" (`ModelOptions.longitudinal`).
        on_summary: called with the JSON summary as soon as the retrieval is done, before
            the files are written (the CLI prints it there: the history and the figure
            take about a second more).

    Returns:
        (the JSON summary with "scenario" added, the folder written).
    """
    scenario = get_scenario(name)
    if printed_equations or longitudinal != "full":  # keep the scenario's slack criterion
        options = dataclasses.replace(scenario.options, longitudinal=longitudinal)
        if printed_equations:
            options = ModelOptions.printed(
                slack_criterion=scenario.options.slack_criterion, longitudinal=longitudinal
            )
        scenario = get_scenario(name, options=options)
    result = simulate(paper_params(), scenario, config=config)
    summary = summary_to_json(result)
    summary["scenario"] = name
    if on_summary is not None:
        on_summary(summary)
    folder = Path(out) / name
    write_json(summary, folder / "summary.json")
    write_history_csv(result.history, folder / "history.csv", HISTORY_UNITS)
    plots.save_retrieval_figure(result.history, folder / f"{name}.png", title=name, summary=summary)
    return summary, folder


def format_summary(s: dict) -> str:
    """A summary as aligned text lines, as printed by `reproduce`.

    Args:
        s: a JSON summary (`summary_to_json`).

    Returns:
        The lines (status, retrieval time, orbits, impulses, minimum tensions, slack
        length, peak angles, solver steps), joined by newlines.
    """
    imp = s["impulse_Ns"]
    rows = [
        ("status", s["status"]),
        ("retrieval time", f"{s['retrieval_time_s']:.0f} s = {s['retrieval_time_s'] / 3600:.3f} h"),
        ("orbits", f"{s['orbits']:.3f}"),
        (
            "impulse alpha / gamma / c",
            f"{imp['alpha']:.0f} / {imp['gamma']:.0f} / {imp['c']:.0f} N s",
        ),
        ("impulse total", f"{imp['total']:.0f} N s"),
        ("min tension", f"{s['min_tension_N']:.3f} N at L = {s['min_tension_length_m']:.0f} m"),
        ("min tension below 3 km", _fmt_opt(s["min_tension_below_3km_N"], "N", ".3f")),
        ("slack length", _fmt_opt(s["slack_length_m"], "m", ".0f")),
        ("max |alpha - pi|", f"{s['max_abs_alpha_minus_pi_deg']:.2f} deg"),
        ("max |gamma|", f"{s['max_abs_gamma_deg']:.2f} deg"),
        ("solver steps", f"{s['steps']}"),
    ]
    w = max(len(r[0]) for r in rows)
    return "\n".join(f"  {k:<{w}}  {v}" for k, v in rows)


def _fmt_opt(v, unit, fmt):
    return "none" if v is None else f"{v:{fmt}} {unit}"


def extras(config: SolverConfig) -> dict:
    """The side runs quoted in the notes: Fig. 3 under the other slack criteria.

    Args:
        config: the solver settings.

    Returns:
        {"fig3_end_strain": slack length [m], "fig3_linear": slack length [m]} (None
        where the run does not go slack).
    """
    out = {}
    for key, crit in (("fig3_end_strain", "end_strain"), ("fig3_linear", "linear")):
        sc = get_scenario("fig3", options=ModelOptions(slack_criterion=crit))
        out[key] = summary_to_json(simulate(paper_params(), sc, config=config))["slack_length_m"]
    return out


def _cell(text: str) -> str:
    """Escape '|' inside a Markdown table cell."""
    return text.replace("|", "\\|")


def _fmt(v) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "none"
    a = abs(v)
    if a >= 1000:
        return f"{v:,.0f}"
    if a >= 10:
        return f"{v:.1f}"
    return f"{v:.3g}"


def render(summaries: dict, figures: dict, extras: dict | None = None) -> str:
    """The Markdown of the reproduction report.

    Args:
        summaries: {scenario: JSON summary}.
        figures: {scenario: the figure's path, relative to the report}.
        extras: the side runs (`extras`) filled into the notes.

    Returns:
        The Markdown text: per scenario of `PAPER` in `summaries`, the paper-vs-ours table
        and its notes.
    """
    lines = [
        "# Reproduction of the paper's retrievals",
        "",
        "Generated by `tether-jax reproduce` (do not edit by hand). Paper: thruster-augmented",
        "active control of a tethered subsatellite during retrieval (OCR copy in",
        "`shared/seed/`). Model: A1-A8 with the errata of `docs/model.md`; parameters of",
        "the `paper` preset (`tether_jax.paper_params()`); default solver settings.",
        "",
    ]
    for name, rows in PAPER.items():
        if name not in summaries:
            continue
        s = summaries[name]
        ours = _ours(s)
        lines += [
            f"## {name}",
            "",
            f"Status: `{s['status']}`.",
            "",
            f"![{name}]({figures.get(name, '')})",
            "",
            "| quantity | paper | ours | note |",
            "|---|---|---|---|",
        ]
        notes = []
        for key, label, paper_text, _ in rows:
            note = ""
            if (name, key) in NOTES:
                fill = {k: _fmt(v) for k, v in (extras or {}).items()}
                notes.append(NOTES[(name, key)].format(**fill))
                note = f"[{len(notes)}]"
            lines.append(f"| {_cell(label)} | {_cell(paper_text)} | {_fmt(ours[key])} | {note} |")
        imp = s["impulse_Ns"]
        lines.append(
            f"| impulse alpha / gamma / c [N s] | - | {_fmt(imp['alpha'])} / "
            f"{_fmt(imp['gamma'])} / {_fmt(imp['c'])} | |"
        )
        lines.append(f"| orbits | - | {_fmt(ours['orbits'])} | |")
        lines.append("")
        for i, n in enumerate(notes, 1):
            lines += [f"[{i}] {n}", ""]
    return "\n".join(lines).rstrip() + "\n"


def reproduce(
    config: SolverConfig | None = None,
    *,
    out="docs/figures",
    report="docs/reproduction.md",
    readme="README.md",
    printed_equations: bool = False,
) -> dict:
    """Run every paper scenario (`run_preset`), print each summary, write the report and
    refresh the README's generated table.

    Args:
        config: the solver settings (default `SolverConfig()`, as the committed report).
        out: the figures' folder.
        report: the Markdown report to write.
        readme: the README whose table block to refresh (None, or a missing file: none).
        printed_equations: the paper's printed coefficients instead of the errata.

    Returns:
        {scenario: JSON summary}.
    """
    config = SolverConfig() if config is None else config
    summaries, figures = {}, {}
    for name in PAPER:
        print(f"== {name}", flush=True)
        summary, folder = run_preset(name, config, out, printed_equations=printed_equations)
        summaries[name] = summary
        figures[name] = os.path.relpath(folder / f"{name}.png", Path(report).parent)
        print(format_summary(summary), flush=True)
    text = render(summaries, figures, extras(config))
    path = Path(report)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(path, text.encode())
    print(f"wrote {path}")
    if readme is not None and Path(readme).exists():
        update_readme(Path(readme), summaries)
        print(f"updated {readme}")
    return summaries


README_START, README_END = "<!-- reproduction:start -->", "<!-- reproduction:end -->"


def readme_table(summaries: dict) -> str:
    """The compact paper-vs-ours table quoted in the README (generated).

    Args:
        summaries: {scenario: JSON summary}.

    Returns:
        The Markdown table: the first three quantities of each scenario of `PAPER`.
    """
    rows = ["| scenario | quantity | paper | ours |", "|---|---|---|---|"]
    for name, items in PAPER.items():
        if name not in summaries:
            continue
        ours = _ours(summaries[name])
        for key, label, paper_text, _ in items[:3]:
            rows.append(f"| {name} | {_cell(label)} | {_cell(paper_text)} | {_fmt(ours[key])} |")
    return "\n".join(rows)


def update_readme(path: Path, summaries: dict) -> None:
    """Replace the README's table between `README_START` and `README_END` by `readme_table`.

    Nothing is written when either marker is missing.

    Args:
        path: the README.
        summaries: {scenario: JSON summary}.
    """
    text = path.read_text()
    if README_START not in text or README_END not in text:
        return
    head, rest = text.split(README_START, 1)
    _, tail = rest.split(README_END, 1)
    text = f"{head}{README_START}\n{readme_table(summaries)}\n{README_END}{tail}"
    write_bytes_atomic(path, text.encode())
