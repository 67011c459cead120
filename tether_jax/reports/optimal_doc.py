"""docs/optimal.md, generated from optimal-thrust studies (`tether-jax optimal-report`).

Each study's study.json (`optimal.run_study`) is copied to
docs/figures/optimal/<label>/study.json with two plots: the optimal thrust histories
over the feedback law's (thrust against time, the axes of Figs. 2d/4d), and the impulse
and worst constraint violation along each run.  The page is rendered from those files,
so it can be regenerated without the runs.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

from ..io import write_bytes_atomic
from ..model import THRUST_ROWS
from ..optimal import END_NAMES, END_UNITS
from ..plots import figure_for_file
from ._markdown import table


def study_label(study: dict) -> str:
    """<scenario>-<L_final in m>[-time], e.g. 'fig2-50000m' ('-time': knots uniform in time)."""
    grid = study["settings"].get("grid", "s")
    suffix = "" if grid == "s" else f"-{grid}"
    return f"{study['settings']['scenario']}-{study['L_final_m']:.0f}m{suffix}"


def _fmt(v, spec=".4g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:{spec}}"


def plot_thrusts(study: dict, path: Path) -> Path:
    """The best run's thrusts (or the first run's, if none meets every requirement) over
    the feedback reference's, against time [h].

    Args:
        study: the study dict.
        path: the image file.

    Returns:
        `path`.
    """
    runs = {r["label"]: r for r in study["runs"]}
    best = runs.get(study["best"]) or study["runs"][0]
    ref = study["reference"]["thrust_history"]
    opt = best["thrust_history"]
    fig = figure_for_file(figsize=(8, 6), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for ax, key in zip(axes, THRUST_ROWS, strict=True):
        ax.plot(
            [t / 3600 for t in ref["t_s"]],
            ref[key],
            lw=0.7,
            color="0.5",
            label="feedback (paper's gains)",
        )
        ax.plot(
            [t / 3600 for t in opt["t_s"]],
            opt[key],
            lw=1.2,
            label=f"optimal open loop ({best['label']})",
        )
        ax.set_ylabel(f"{key} [N]")
    axes[0].legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("time [h]")
    fig.suptitle(study_label(study), fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def plot_runs(study: dict, path: Path) -> Path:
    """Impulse and worst violation at each iteration, per run.

    Args:
        study: the study dict.
        path: the image file.

    Returns:
        `path`.
    """
    fig = figure_for_file(figsize=(8, 3.2), layout="constrained")
    a, b = fig.subplots(1, 2)
    for r in study["runs"]:
        h = r["history"]
        a.plot([e["impulse_Ns"] for e in h], lw=1, label=r["label"])
        b.semilogy([max(e["max_violation"], 1e-6) for e in h], lw=1)
    a.axhline(study["reference"]["summary"]["impulse_total_Ns"], color="k", lw=0.8, ls="--")
    a.set(xlabel="iteration", ylabel="impulse (smooth |T|) [N s]", title="objective")
    b.set(xlabel="iteration", ylabel="max(0, max c)", title="worst violation (1e-6: none)")
    a.legend(fontsize=7)
    fig.savefig(path, dpi=100)
    return path


_IMPULSES = ("impulse_alpha_Ns", "impulse_gamma_Ns", "impulse_c_Ns", "impulse_total_Ns")


def _failed(met: dict) -> list[str]:
    return [k for k, v in met.items() if k != "all" and not v]


def _rating_rows(study: dict) -> list[list[str]]:
    ref = study["reference"]
    rows = [
        [
            "paper's gains (feedback)",
            *[
                _fmt(ref["summary"][k], ".1f")
                for k in (
                    "impulse_alpha_Ns",
                    "impulse_gamma_Ns",
                    "impulse_c_Ns",
                    "impulse_total_Ns",
                )
            ],
            "1",
            _fmt(ref["summary"]["min_tension_N"], ".3g"),
            _fmt(ref["summary"]["retrieval_time_s"], ".0f"),
            "yes" if ref["met"]["all"] else "no",
        ]
    ]
    ref_I = ref["summary"]["impulse_total_Ns"]
    for name, c in study.get("compared", {}).items():
        rows.append(
            [
                f"{name} gains (feedback)",
                *[_fmt(c["summary"][k], ".1f") for k in _IMPULSES],
                _fmt(c["summary"]["impulse_total_Ns"] / ref_I, ".3f"),
                _fmt(c["summary"]["min_tension_N"], ".3g"),
                _fmt(c["summary"]["retrieval_time_s"], ".0f"),
                "yes" if c["met"]["all"] else "no: " + ", ".join(_failed(c["met"])),
            ]
        )
    for r in study["runs"]:
        s = r["summary"]
        failed = _failed(r["met"])
        rows.append(
            [
                f"open loop, {r['label']}",
                *[
                    _fmt(s[k], ".1f")
                    for k in (
                        "impulse_alpha_Ns",
                        "impulse_gamma_Ns",
                        "impulse_c_Ns",
                        "impulse_total_Ns",
                    )
                ],
                _fmt(r["impulse_ratio_to_reference"], ".3f"),
                _fmt(s["min_tension_N"], ".3g"),
                _fmt(s["retrieval_time_s"], ".0f"),
                "yes" if r["met"]["all"] else "no: " + ", ".join(failed),
            ]
        )
    return rows


def _end_rows(study: dict) -> list[list[str]]:
    rows = [["bound", *[_fmt(study["bounds"][n], ".3g") for n in END_NAMES]]]
    rows.append(["paper's gains", *[_fmt(study["reference"]["end"][n], ".3g") for n in END_NAMES]])
    for name, c in study.get("compared", {}).items():
        rows.append([f"{name} gains", *[_fmt(c["end"][n], ".3g") for n in END_NAMES]])
    for r in study["runs"]:
        rows.append([r["label"], *[_fmt(r["end"][n], ".3g") for n in END_NAMES]])
    return rows


def render_study(study: dict, figures_rel: str) -> str:
    """The section of one study.

    Args:
        study: the study dict.
        figures_rel: the study's figure folder relative to the page.

    Returns:
        Markdown.
    """
    s = study["settings"]
    o = s["optimal"]
    label = study_label(study)
    ok = [r for r in study["runs"] if r["met"]["all"]]
    out = [f"## {label}\n"]
    out.append(
        f"Scenario `{s['scenario']}` from 100 km to {study['L_final_m']:.0f} m, the "
        f"`{s['longitudinal']}` longitudinal model, knots uniform in "
        f"{'time' if s.get('grid', 's') == 'time' else 's = ln(L_i/L)'}; "
        f"{len(study['runs'])} runs of "
        f"{o['outer']} x {o['inner']} iterations (Adam, learning rate {o['learning_rate']} in "
        f"T / T_max, first penalty {o['penalty']}, |T| smoothing {o['smoothing'][0]} -> "
        f"{o['smoothing'][1]} N). Every row below is the exact re-simulation (`simulate`: "
        "|T| integrated exactly, the hard clip) of the run's least-impulse feasible iterate "
        "(its last iterate where none was feasible).\n"
    )
    if ok:
        lo, hi = study["impulse_spread_Ns"]
        ref_I = study["reference"]["summary"]["impulse_total_Ns"]
        best = next(r for r in ok if r["label"] == study["best"])
        out.append(
            f"**Best open-loop solution found: {best['summary']['impulse_total_Ns']:.1f} N s "
            f"({best['label']}), {100 * (1 - best['impulse_ratio_to_reference']):.1f} % below "
            f"the paper's feedback ({ref_I:.1f} N s).** Over the {len(ok)} of "
            f"{len(study['runs'])} runs that meet every requirement the impulse spans "
            f"{lo:.1f}-{hi:.1f} N s ({100 * (hi - lo) / lo:.1f} % of the least). This is the "
            "best solution these starts and grids found, not a proven minimum: the problem "
            "is non-convex.\n"
        )
    else:
        out.append("**No run met every requirement** (table: which ones failed).\n")
    out.append(
        table(
            [
                "thrust",
                "I_alpha [N s]",
                "I_gamma [N s]",
                "I_c [N s]",
                "total [N s]",
                "/ paper",
                "min tension [N]",
                "time [s]",
                "requirements met",
            ],
            _rating_rows(study),
        )
    )
    units = [f"{n} [{END_UNITS[n]}]" for n in END_NAMES]
    out.append("\nThe end state at L_final against its bounds:\n\n")
    out.append(table(["", *units], _end_rows(study)))
    out.append("\nCost of each run (its iterations, wall time on the 2-core machine):\n\n")
    out.append(
        table(
            ["run", "parameters", "iterations", "best iteration", "wall [s]", "s / iteration"],
            [
                [
                    r["label"],
                    str(3 * r["n_knots"]),
                    str(r["iterations"]),
                    str(r["best_iteration"]),
                    _fmt(r["seconds"], ".0f"),
                    _fmt(r["seconds"] / max(r["iterations"], 1), ".2f"),
                ]
                for r in study["runs"]
            ],
        )
    )
    out.append(
        f"\n![thrust histories]({figures_rel}/thrusts.png)\n\n"
        f"![impulse and violation per iteration]({figures_rel}/runs.png)\n"
    )
    return "\n".join(out)


HEADER = """# The best a thrust history can do: optimal open-loop thrust

*Generated by `tether-jax optimal-report` from the studies under docs/figures/optimal/
(each made by `tether-jax optimal SCENARIO --out DIR`); do not edit by hand.*

The question: how much of the thrusters' impulse could any controller save? The
simulator is differentiable, so the thrust histories themselves are optimized, not the
gains of a fixed law.

**Parameterization.** T_alpha, T_gamma and T_c are each a continuous piecewise-linear
function of s = ln(L_i / L) on n knots from 100 km to L_final (`model.ThrustHistory`,
added to the feedback thrusts before saturation; here with every gain zero, so the
history is the whole thrust, firing over the whole retrieval, not only below the paper's
L_on). The knots are uniform in s, or uniform in the time of the paper's run
(`--grid time`): where the schedule reels in fast (Fig. 4's Eq. 17 phase) an s grid is
coarse in time. The length schedule is the scenario's.

**Problem** (`optimal.problem`): minimize the impulse sum_i int |T_i| dt subject to

- |T_i| <= T_max = 5 N: met exactly by projecting the knots (a piecewise-linear history
  of knots inside the box stays inside it), so the saturation never acts;
- both end tensions above the floor: log1p(int (e^{z0} + e^{z1}) dtheta / W) <= 0.05 with
  z = (0.25 N - tension) / 0.02 N (the tuning objective's integral with a 0.05 N margin
  over the 0.2 N floor);
- the retrieval completes (no slack event);
- at L_final, |alpha - pi|, |gamma|, |alpha'|, |gamma'| and the two transverse
  amplitudes (per plane sqrt(sum_i q_i^2 + (q_i'/omega_i)^2), omega_i = i pi Omega
  sqrt(C1): phase-free) each no larger than the paper's gains leave them, with a floor
  per quantity (`optimal.END_FLOORS`: 0.05 deg, 1e-3, 1e-5). The loss aims 1 % inside
  these bounds; the requirement checked on the re-simulation is the bound itself.

**Method** (`optimal.optimize`): the augmented Lagrangian (Rockafellar's form for
inequalities) minimized by Adam on T / T_max with gradients through the diffrax solve
(checkpointed adjoint; the acceleration solve by the implicit function theorem); after
each round the multipliers are updated and the penalty grows when the worst violation did
not fall to a quarter. The |T| smoothing sqrt(T^2 + delta^2) - delta steps down from
0.05 N to 1e-3 N. A run's result is its least-impulse iterate with every constraint <= 0;
every number below is that iterate re-simulated with `simulate` (|T| integrated exactly,
the hard clip, the default solver in theta). Gradient checked against central
differences (tests/test_optimal.py).

**Reading the tables.** "requirements met" is checked on the re-simulation: L_final
reached, minimum tension above 0.2 N, each end quantity within its bound. A feedback row
that misses an end bound (the tuned gains) is cheaper because it ends the window with a
larger attitude or vibration, not because it is a better controller for these
requirements.
"""


def render(studies: list[dict], report: Path, figures: Path, benchmark: Path | None = None) -> str:
    """The whole page.

    Args:
        studies: the study dicts.
        report: the Markdown file (for relative figure links).
        figures: the folder holding <label>/ per study.
        benchmark: benchmarks/results/optimal.json, rendered if it exists (None: not).

    Returns:
        Markdown.
    """
    rel = Path(_relpath(figures, report.parent))
    parts = [HEADER]
    for st in studies:
        parts.append(render_study(st, (rel / study_label(st)).as_posix()))
    if benchmark is not None and Path(benchmark).is_file():
        parts.append(render_benchmark(json.loads(Path(benchmark).read_text())))
    parts.append(STATUS)
    return "\n".join(parts)


def render_benchmark(bench: dict) -> str:
    """The cost section from benchmarks/results/optimal.json (`benchmarks/optimal.py`).

    Args:
        bench: the benchmark's result dict.

    Returns:
        Markdown.
    """
    m = bench.get("machine", {})
    v = m.get("versions", {})
    rows = [
        [
            f"{r['scenario']} to {r['L_final_m'] / 1e3:g} km",
            str(r["parameters"]),
            str(r["steps"]),
            _fmt(r["forward_s"], ".3f"),
            _fmt(r["gradient_s"], ".3f"),
            _fmt(r["ratio"], ".1f"),
        ]
        for r in bench["rows"]
    ]
    return (
        "## Cost of an iteration (`benchmarks/optimal.py`)\n\n"
        f"One forward solve against one gradient of the augmented Lagrangian (what an "
        f"iteration costs), best of 3 after compilation; {m.get('cpu_model', '?')}, "
        f"{m.get('cpu_count', '?')} cores, jax {v.get('jax', '?')}, {m.get('date_utc', '?')[:10]}"
        " (measured while one study ran on the other core).\n\n"
        + table(
            ["window", "parameters", "steps", "forward [s]", "gradient [s]", "gradient / forward"],
            rows,
        )
    )


STATUS = """## What is not done yet (issue 15)

- **Full retrievals** (100 km to 250 m) of Figs. 2 and 4: the studies above are windows.
  A first full Fig. 4 run (2026-12-24: the paper's start, 96 knots in time, 200
  iterations in 417 s; not kept as a study) shows why: the paper's feedback thrust
  history replayed open loop goes slack at ~11.5 km (without feedback the retrieval is
  unstable at short lengths), and no iterate reached 250 m (the last went slack at
  9.7 km). A bound over the whole retrieval needs a continuation in L_final or the
  histories on top of feedback (`problem(..., feedback=True)`); Fig. 2 would need the
  quasi-static model (the full model takes 174 k steps).
- **Convergence**: the spread between runs and between grids is the optimizer's, not the
  problem's: a finer grid represents a coarser grid's history to within its interpolation
  error, so at convergence it should not do worse, and here it does (Fig. 2: 12 knots
  8,213 N s, 48 knots 8,727 N s). The numbers are upper bounds on the least impulse
  after 200 iterations per run, not converged values.
- **Feedforward plus feedback** on the 1,000 held-out dispersed cases of docs/tuning.md
  (`problem(..., feedback=True)` keeps the gains, but a law on the deviations from the
  optimal trajectory and its held-out evaluation are not written).
"""


def _relpath(target: Path, start: Path) -> str:
    return os.path.relpath(target, start)


def write_report(
    studies: list[Path], report: Path, figures: Path, benchmark: Path | None = None
) -> Path:
    """Copy the studies (if any) into `figures` with their plots, then render `report`
    from every study there.

    Args:
        studies: study.json files (may be empty: re-render from the copies).
        report: the Markdown file.
        figures: the folder of the per-study copies and plots.
        benchmark: the cost benchmark's result file (None or missing: no cost section).

    Returns:
        `report`.
    """
    for path in studies:
        st = json.loads(Path(path).read_text())
        d = figures / study_label(st)
        d.mkdir(parents=True, exist_ok=True)
        plot_thrusts(st, d / "thrusts.png")
        plot_runs(st, d / "runs.png")
        write_bytes_atomic(d / "study.json", json.dumps(st, indent=1).encode())
    found = [json.loads(p.read_text()) for p in sorted(figures.glob("*/study.json"))]
    text = render(found, report, figures, benchmark)
    report.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(report, text.encode())
    return report
