"""docs/reliability.md, generated from reliability analyses (`tether-jax reliability-report`).

Each analysis's out/.../result.json is condensed into
docs/figures/reliability/<label>/summary.json (no per-sample lists) with two plots: the
margin along the FORM search, the design point against the importance samples, and the
subset-simulation levels.  The
page is rendered from those summaries, so it can be regenerated without the runs.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from ..io import write_bytes_atomic
from ..plots import figure_for_file
from ..reliability import std_normal_sf
from ._markdown import table


def _fmt(v, spec=".3g") -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "n/a"
    return f"{v:{spec}}"


def unconverged_note(d: dict) -> str:
    """What to say of a FORM end point that did not converge (a design point's or a
    start's dict): its margin (the exact one where it was taken there) and why it
    stopped; used by this page and by `tether-jax reliability`."""
    g = d["g_exact_N"] if d.get("g_exact_N") is not None else d["g_N"]
    why = f", stopped: {d['stop']}" if d.get("stop") else ""
    return f"not converged, g = {_fmt(g, '+.3f')} N{why}"


def condense(result: dict) -> dict:
    """The summary of a result.json kept in the repository (no per-sample lists).

    Args:
        result: an analysis's result dict (`reliability.analyze`).

    Returns:
        The condensed dict.
    """
    out = {k: result[k] for k in ("format", "label", "scenario", "settings")}
    out["set"] = result["spec"].get("set", {})
    out["options"] = result["spec"].get("options", {})
    out["dispersions"] = result["spec"]["dispersions"]
    f = dict(result["form"])
    out["form"] = f
    for k in ("importance", "monte_carlo"):
        if k in result and "skipped" in result[k]:
            out[k] = dict(result[k])
        elif k in result:
            r = result[k]
            out[k] = {
                "estimate": r["estimate"],
                "undetermined": r["undetermined"],
                "rows": r["rows"],
                "seconds": r.get("seconds"),
                "min_tension_N_quantiles": _quantiles(r["min_tension_N"]),
            }
            if "spec" in r:
                out[k]["mixture"] = r["spec"]
    if "subset" in result:
        sub = {k: v for k, v in result["subset"].items() if k != "samples"}
        sub["lowest_margin_per_level_N"] = [
            min((v for v in lv["g"] if v is not None), default=None)
            for lv in result["subset"]["samples"]
        ]
        out["subset"] = sub
    return out


def _quantiles(v) -> dict:
    a = np.asarray(v, dtype=np.float64)
    a = a[np.isfinite(a)]
    if a.size == 0:
        return {}
    return {f"p{q:g}": float(np.percentile(a, q)) for q in (0, 1, 50, 99, 100)}


def plot_search(result: dict, path: Path) -> Path:
    """The margin and |u| at each accepted FORM point, per start.

    Args:
        result: an analysis's result dict.
        path: the image file.

    Returns:
        `path`.
    """
    fig = figure_for_file(figsize=(8, 3.2), layout="constrained")
    a, b = fig.subplots(1, 2)
    for i, s in enumerate(result["form"]["starts"]):
        h = s["history"]
        (line,) = a.plot([p["g"] for p in h], "o-", ms=3, label=f"start {i}")
        b.plot([p["beta"] for p in h], "o-", ms=3)
        ex = [(k, p["g_exact"]) for k, p in enumerate(h) if p.get("g_exact") is not None]
        if ex:  # where the exact margin was taken (and the offset renewed)
            a.plot(*zip(*ex, strict=True), "s", ms=7, mfc="none", color=line.get_color())
    a.axhline(0.0, color="k", lw=0.8)
    a.set(
        xlabel="accepted FORM point",
        ylabel="g [N] (smooth + offset; squares: exact)",
        title="margin",
    )
    b.set(xlabel="accepted FORM point", ylabel="|u|", title="distance from the median")
    a.legend(fontsize=7)
    fig.suptitle(result["label"], fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def plot_cloud(result: dict, path: Path) -> Path | None:
    """The importance samples on the two most important inputs, failures marked, with the
    design points (standard-normal units).

    Args:
        result: an analysis's result dict (with "importance").
        path: the image file.

    Returns:
        `path`, or None without importance samples or a design point.
    """
    imp = result.get("importance")
    designs = result["form"]["design_points"]
    if not imp or "skipped" in imp or not designs:
        return None
    names = result["form"]["fields"]
    alpha = np.array([designs[0]["alpha"][k] for k in names])
    i, j = np.argsort(-np.abs(alpha))[:2]
    u = np.asarray(imp["u"])
    f = np.asarray(imp["failed"], dtype=bool)
    fig = figure_for_file(figsize=(5, 4.2), layout="constrained")
    ax = fig.subplots()
    ax.scatter(u[~f, i], u[~f, j], s=5, c="tab:blue", alpha=0.5, label="safe")
    ax.scatter(u[f, i], u[f, j], s=5, c="tab:red", alpha=0.7, label="failed")
    mc = result.get("monte_carlo")
    if mc:
        um = np.asarray(mc["u"])
        ax.scatter(um[:, i], um[:, j], s=3, c="0.6", alpha=0.4, label="plain Monte Carlo")
    for d in designs:
        ud = np.asarray(d["u"])
        ax.plot(ud[i], ud[j], "k*", ms=12)
    ax.plot(0, 0, "k+", ms=10)
    ax.set(
        xlabel=f"u[{names[i]}]",
        ylabel=f"u[{names[j]}]",
        title=f"{result['label']}: design point (*) and samples",
    )
    ax.legend(fontsize=7)
    fig.savefig(path, dpi=100)
    return path


def plot_subset(result: dict, path: Path) -> Path | None:
    """Subset simulation: each level's samples on the two inputs its lowest level leans
    on most (standard-normal units, darker = deeper level), and the threshold b_k
    against P(g <= b_k) = p0^k.

    Args:
        result: an analysis's result dict (with "subset").
        path: the image file.

    Returns:
        `path`, or None without a subset simulation.
    """
    sub = result.get("subset")
    if not sub:
        return None
    names = result["form"]["fields"]
    direction = np.array([sub["last_level"]["direction"][k] for k in names])
    i, j = np.argsort(-np.abs(direction))[:2]
    fig = figure_for_file(figsize=(9, 3.8), layout="constrained")
    a, b = fig.subplots(1, 2)
    levels = result["subset"]["samples"]
    for k, lv in enumerate(levels):
        u = np.asarray(lv["u"])
        shade = 0.15 + 0.85 * k / max(len(levels) - 1, 1)
        a.scatter(u[:, i], u[:, j], s=4, color=(0.1, 0.2, 0.6, shade), label=f"level {k}")
    last = levels[-1]
    g = np.array([np.inf if v is None else v for v in last["g"]])
    ul = np.asarray(last["u"])
    if np.any(g <= 0):
        a.scatter(ul[g <= 0, i], ul[g <= 0, j], s=8, c="tab:red", label="failed")
    a.plot(0, 0, "k+", ms=10)
    a.set(xlabel=f"u[{names[i]}]", ylabel=f"u[{names[j]}]", title="samples per level")
    a.legend(fontsize=6, markerscale=2)
    p0 = sub["settings"]["p0"]
    pk = [p0 ** (k + 1) for k in range(len(sub["thresholds"]))]
    b.semilogx(pk, sub["thresholds"], "o-", label="level threshold b_k")
    lows = [min((v for v in lv["g"] if v is not None), default=np.nan) for lv in levels]
    b.semilogx([1.0] + pk, lows[: len(pk) + 1], "s--", ms=3, label="lowest margin")
    b.axhline(0.0, color="k", lw=0.8)
    b.invert_xaxis()
    b.set(xlabel="P(g <= b_k)", ylabel="margin g [N]", title="thresholds")
    b.legend(fontsize=7)
    fig.suptitle(f"{result['label']}: subset simulation", fontsize=10)
    fig.savefig(path, dpi=100)
    return path


def _subset_cell(sub: dict | None) -> str:
    if not sub:
        return "not run"
    rng = f"[{_fmt(sub['low'])}, {_fmt(sub['high'])}]"
    k = len(sub["levels"])
    n = f"({k} level{'' if k == 1 else 's'}, {sub['evaluations']} runs)"
    if sub["bound"]:
        return f"<= {_fmt(sub['p'])} (upper 95 %: {_fmt(sub['high'])}) {n}"
    return f"{_fmt(sub['p'])} {rng} {n}"


def _row(s: dict) -> list[str]:
    f = s["form"]
    d = f["design_points"][0] if f["design_points"] else {}
    imp = s.get("importance", {}).get("estimate")
    mc = s.get("monte_carlo", {}).get("estimate")
    skipped = s.get("importance", {}).get("skipped")
    if not d:
        beta_cell, p_form = "n/a", None
    elif d["converged"] and d.get("on_exact", True):
        beta_cell, p_form = _fmt(d["beta"], ".3f"), d["p_form"]
    elif d["converged"]:  # on the smooth margin with a frozen offset: say how far off
        beta_cell = (
            f"{_fmt(d['beta'], '.3f')} (smooth limit state; exact g there "
            f"{_fmt(d['g_exact_N'], '+.3f')} N)"
        )
        p_form = d["p_form"]
    else:  # an end point off the limit state: its |u| is not a reliability index
        beta_cell, p_form = f"{_fmt(d['beta'], '.3f')} ({unconverged_note(d)})", None

    def p(e, kind="monte_carlo"):
        if not e:
            if skipped and kind == "importance":
                r = s["importance"]["searched_radius"]
                bound = f"Phi(-{r:g}) = {std_normal_sf(r):.1e}"
                return f"no failure found out to \\|u\\| = {r:g} ({bound})"
            return "not run"
        return (
            f"{_fmt(e['p'])} [{_fmt(e['low'])}, {_fmt(e['high'])}] ({e['failures']}/{e['samples']})"
        )

    return [
        s["label"],
        _fmt(f["g_median_N"], ".3f"),
        beta_cell,
        _fmt(d.get("beta_exact"), ".3f"),
        _fmt(d.get("p_form_exact") if d.get("p_form_exact") is not None else p_form),
        p(imp, "importance"),
        _fmt(imp["cov"], ".2f") if imp else "n/a",
        p(mc),
        _subset_cell(s.get("subset")),
        f"{f['gradient_evaluations']} + {_forward_runs(f)}",
        _fmt(imp.get("monte_carlo_samples_for_same_cov"), ".3g") if imp else "n/a",
    ]


def _agreement(imp: dict, mc: dict) -> str:
    """One line: do the importance and plain Monte Carlo estimates agree?"""

    def se(e):
        if e["method"] == "monte_carlo":
            return math.sqrt(max(e["p"] * (1 - e["p"]), 1e-300) / e["samples"])
        return e["cov"] * e["p"] if math.isfinite(e["cov"]) else math.inf

    s = math.hypot(se(imp), se(mc))
    z = abs(imp["p"] - mc["p"]) / s if s > 0 else math.inf
    overlap = imp["low"] <= mc["high"] and mc["low"] <= imp["high"]
    verdict = "agree" if z < 2 else "DISAGREE"
    return (
        f"- importance sampling against plain Monte Carlo: difference {_fmt(imp['p'] - mc['p'])}"
        f" = {_fmt(z, '.2f')} combined standard errors; 95 % intervals "
        f"{'overlap' if overlap else 'do not overlap'}: the estimates {verdict}.\n"
    )


def _finding(s: dict) -> str:
    """One sentence per analysis, from its numbers."""
    f = s["form"]
    d = f["design_points"][0] if f["design_points"] else None
    top = ""
    if d:
        k = max(d["alpha"], key=lambda n: abs(d["alpha"][n]))
        lead = "the failure is driven by" if d["converged"] else "the margin falls fastest along"
        top = f"; {lead} {k} (alpha^2 = {d['alpha'][k] ** 2:.2f})"
    imp = s.get("importance", {})
    if "skipped" in imp:
        note = (
            " (subset simulation, next line, searches every direction)" if s.get("subset") else ""
        )
        lows = [min(m for m in x["ray"]["margin"] if m is not None) for x in f["design_points"]]
        return (
            f"- **{s['label']}**: no failure found. The exact margin stays between "
            f"{min(lows):.3f} N and {f['g_median_N']:.3f} N (median) along every ray out to "
            f"|u| = {imp['searched_radius']:g}{top}. FORM and importance sampling claim no "
            f"probability: a failure region, if any, lies beyond |u| = "
            f"{imp['searched_radius']:g} along the {len(f['design_points'])} rays searched, "
            f"or in a direction not searched{note}.\n"
        )
    e = imp.get("estimate")
    if not e:
        return f"- **{s['label']}**: FORM only.\n"
    mc = e.get("monte_carlo_samples_for_same_cov")
    return (
        f"- **{s['label']}**: P = {_fmt(e['p'])} [{_fmt(e['low'])}, {_fmt(e['high'])}] from "
        f"{e['samples']} importance samples and {f['gradient_evaluations']} FORM gradients "
        f"(plain Monte Carlo would need ~{_fmt(mc, '.2g')} samples for the same CoV "
        f"{_fmt(e['cov'], '.2f')}){top}.\n"
    )


def _subset_finding(s: dict) -> str:
    sub = s.get("subset")
    if not sub:
        return ""
    last = sub["last_level"]
    k = max(last["direction"], key=lambda n: abs(last["direction"][n]))
    mc = sub.get("monte_carlo_samples_for_same_cov")
    if sub["bound"]:
        return (
            f"  Subset simulation ({sub['evaluations']} retrievals, {len(sub['levels'])} "
            f"levels) reached no failure: its deepest level, P(g <= {sub['thresholds'][-1]:.3f}"
            f" N) = {_fmt(sub['p'])} (upper 95 % {_fmt(sub['high'])}), bounds P(failure) from "
            f"above; the lowest margin seen is {last['lowest_margin_N']:.3f} N at |u| = "
            f"{last['lowest_radius']:.2f}, the deepest level leaning on {k} "
            f"(direction cosine {last['direction'][k]:+.2f}).\n"
        )
    return (
        f"  Subset simulation: P = {_fmt(sub['p'])} [{_fmt(sub['low'])}, {_fmt(sub['high'])}] "
        f"from {sub['evaluations']} retrievals (CoV {_fmt(sub['cov'], '.2f')} to "
        f"{_fmt(sub['cov_conservative'], '.2f')}; plain Monte Carlo would need ~"
        f"{_fmt(mc, '.2g')} for the conservative one); its failures lean on {k} "
        f"(direction cosine {last['direction'][k]:+.2f}).\n"
    )


def _subset_lines(sub: dict) -> str:
    st = sub["settings"]
    what = "upper estimate (no failure reached)" if sub["bound"] else "estimate"
    levels = "; ".join(
        f"b{k + 1} = {lv['threshold']:+.3f} N (acceptance {lv['acceptance']:.2f}, "
        f"gamma {lv['gamma']:.1f})"
        for k, lv in enumerate(sub["levels"])
    )
    return (
        f"- subset simulation: N = {st['samples']} per level, p0 = {st['p0']}, "
        f"{sub['evaluations']} retrievals ({sub['undetermined']} undetermined), "
        f"{_fmt(sub.get('seconds'), '.0f')} s; {what} P = {_fmt(sub['p'])} "
        f"[{_fmt(sub['low'])}, {_fmt(sub['high'])}], CoV {_fmt(sub['cov'], '.2f')} "
        f"(uncorrelated levels) to {_fmt(sub['cov_conservative'], '.2f')} (fully correlated); "
        f"levels: {levels or 'none'}.\n"
    )


def _agreement_subset(sub: dict, other: dict, name: str) -> str:
    overlap = sub["low"] <= other["high"] and other["low"] <= sub["high"]
    ratio = sub["p"] / other["p"] if other["p"] > 0 else math.inf
    return (
        f"- subset simulation against {name}: ratio {_fmt(ratio, '.2f')}; 95 % intervals "
        f"{'overlap' if overlap else 'do not overlap'}: the estimates "
        f"{'agree' if overlap else 'DISAGREE'}.\n"
    )


def _starts_line(starts: list[dict]) -> str:
    """Where each FORM start ended: |u|, on which limit state, the exact margin there."""

    def one(i, st):
        g = st["history"][-1].get("g_exact") if st["history"] else None
        where = (
            "on the exact limit state"
            if st["on_exact"]
            else f"on the smooth one after {st['renewals']} renewals"
            if st["converged"]
            else f"not converged ({st['stop']})"
        )
        ex = f", exact g there {_fmt(g, '+.3f')} N" if g is not None else ""
        return f"start {i}: |u| = {st['beta']:.3f}, {where}{ex}"

    return "FORM starts: " + "; ".join(one(i, st) for i, st in enumerate(starts)) + ".\n\n"


def _forward_runs(f: dict) -> int:
    """FORM's forward runs: the exact margin at the starts and wherever a start converged
    (one per gradient evaluation in the summaries of the earlier scheme), and the rays."""
    if "forward_runs" in f:
        return f["forward_runs"]
    return f["gradient_evaluations"] + sum(len(d["ray"]["radii"]) for d in f["design_points"])


def _importance_rows(s: dict) -> list[list[str]]:
    f = s["form"]
    if not f["design_points"]:
        return []
    d = f["design_points"][0]
    rows = []
    for k in sorted(f["fields"], key=lambda k: -abs(d["alpha"][k])):
        rows.append(
            [
                k,
                _fmt(d["alpha"][k], "+.3f"),
                _fmt(d["alpha"][k] ** 2, ".3f"),
                _fmt(f["median_SI"][k], ".6g"),
                _fmt(d["point_SI"][k], ".6g"),
            ]
        )
    return rows


_INTRO = """\
# Rare failures: P(slack or tension below the floor)

<!-- generated by `tether-jax reliability-report`
     (tether_jax/reports/reliability_doc.py); do not edit -->

Code: `tether_jax/reliability/` (standard-normal space, margin, FORM, estimators, the
analysis), `tether_jax/cli/_reliability.py` (`tether-jax reliability`,
`tether-jax reliability-report`), the importance table of a sweep spec
(`tether_jax/sweep/_spec.py`, `ImportanceSampling`), tests in `tests/test_reliability.py`.

The analyses on this page (2-core development machine; each line resumes if
interrupted, and a finished FORM stage is reused):

```
S2=examples/sweeps/fig2-dispersions-qs.toml; S4=examples/sweeps/fig4-dispersions.toml
T2=docs/figures/tuning/fig2/summary.json; T4=docs/figures/tuning/fig4/summary.json
SUB="--subset 200 --subset-p0 0.2 --subset-levels 8"
TIGHT="--rtol 1e-7 --atol 1e-9"   # Fig. 4's gradient solve (why: FORM, below)
tether-jax reliability $S4 --label fig4-paper --iterations 20 --samples 500 --chunk 64 $SUB $TIGHT
tether-jax reliability $S4 --label fig4-tuned --values $T4 --iterations 20 --samples 500 \\
    --chunk 64 $SUB $TIGHT
tether-jax reliability $S2 --label fig2-paper --iterations 20 --samples 500 --monte-carlo 500 \\
    --subset 500 --subset-p0 0.1
tether-jax reliability $S2 --label fig2-tuned --values $T2 --iterations 20 --samples 500 \\
    --subset 500 --subset-p0 0.1
tether-jax reliability $S2 --label fig2-tuned-floor0.77 --values $T2 --tension-floor 0.77 \\
    --iterations 20 --samples 500 --monte-carlo 1200 --subset 500 --subset-p0 0.1
tether-jax reliability-report out/reliability/*/result.json       # this page
```

The tuned gains are those of docs/tuning.md (`--values` reads the "tuned" table). Two
analyses check importance sampling against independent plain Monte Carlo: the paper's
Fig. 2 gains, where failures are common (P ~ 0.4), and the tuned Fig. 2 gains against a
0.77 N floor instead of 0.2 N, a case with P ~ 1e-2 (the floor, rather than a milder
dispersion, moves P there: the inputs' laws stay those of the spec). Every Fig. 2
analysis is also estimated by subset simulation (an estimator independent of FORM and
of the importance density), the method run on Fig. 4, where FORM finds no failure
region.

## Method

**Failure and margin.** A retrieval fails when it goes slack or when either end
tension drops below the floor T_floor = 0.2 N at any time. Its margin is
g = min over the run of both end tensions - T_floor [N] (g = -T_floor after slack):
g < 0 is a failure. Every probability below counts failures with this hard minimum,
from the forward simulation the sweeps run (the paper's hard saturation, the spec's
solver). The gradient needs a smooth g: the log-sum-exp soft minimum of the tuning's
differentiable solve (`tuning.soft_min_tension`, tau = 0.02 N, W = 1e-3 rad, with the
smooth saturation of sharpness 20; without the slack event, whose root find multiplies
the gradient's compile time: an iterate that goes slack keeps g < 0 either way). The soft
minimum differs from the hard one by about tau ln(duration near the minimum / W) (a few
tau) and, in the quasi-static model, by the tuning's treatment of the fast-mode swing;
the offsets measured at the FORM starts are listed per analysis.

**Inputs.** The random dispersions of the sweep spec, mapped one by one to independent
standard-normal coordinates u by each law's exact transform x = F^-1(Phi(u)) (normal:
mean + std u; lognormal: median e^{sigma u}; uniform and truncated normal through Phi,
computed on the accurate side of the mean). The spec has no correlated inputs, so no
Nataf step is needed. u = 0 is the median case.

**FORM.** The design point u* = argmin |u| subject to g(u) = 0 by the improved
Hasofer-Lind-Rackwitz-Fiessler iteration (Zhang and Der Kiureghian 1997: the HL-RF step
with a merit-function line search), from the median and random starts at |u| = 2, all
starts in one batch. The iteration works on one smooth function: the soft margin (its
value and its gradient by reverse mode through the diffrax solve, checkpointed adjoint,
the implicit-function derivative of the acceleration solve) plus an offset that makes it
equal to the exact, hard margin of a forward run where that was last evaluated. When a
start converges on it (|g| <= tol_g and 1 - cos(u, grad g) <= 1e-3; tol_g = 5e-3 N,
`--form-tol`, listed per analysis below), the exact margin is evaluated there; within
tol_g of zero, the start has converged on the hard limit state (the one the
probabilities count); otherwise the offset is renewed from it and the iteration goes on,
at most twice: then the start converges on the smooth margin with its last offset, and
the exact margin at that u* is reported beside beta ("smooth limit state"). Where the
exact margin is rough (the hard minimum of a tension that comes close to slack jumps by
tenths of a newton between neighbouring inputs, as in the paper's Fig. 2), more renewals
only move the point from one side of the limit state to the other (seen on fig2-paper
without the cap, tol_g = 1e-3 N, in a run of 2026-12-24 whose output was not kept: 16
iterations, 6 to 11 renewals per start, no start converged). An earlier version took
g from forward runs at every step with the soft margin's gradient: its line search
compared two different functions, and it converged in none of the five analyses. A
start stops unconverged after the iteration budget, a failed line search, or when it
leaves |u| <= 8 while still safe (a margin that
levels off above zero). Each analysis below lists how far the soft margin sits from the
hard one at the starts, and where each start ended. The gradient solve runs at rtol 1e-5,
atol 1e-7 for Fig. 2 (the default) and at 1e-7, 1e-9 for Fig. 4 (`$TIGHT`): on the longer
Fig. 4 retrieval the default leaves the smooth margin noisy and its gradient unconfirmed.
Measured at an end point of fig4-tuned's FORM at the default (`benchmarks/form_line.py`,
benchmarks/results/form_line_fig4-tuned*.json): the values at u +- 7e-5 along the step
both lie ~3e-4 N above the one at u, central differences give +0.23, -0.10 and -0.38 N
per step at h = 1e-4, 1e-3, 4e-3 against -0.50 by reverse mode, and every start stopped
on the line search after 3 to 8 points; at 1e-7, 1e-9 the differences give -0.470, -0.466,
-0.467 against -0.463, and the margin there is 0.036 N lower (the default's own error).
Even so, FORM finds no failure on Fig. 4: with the tuned gains every start ends near the
median (|u| = 0.19 to 0.85) at g ~ 0.48 N, where the margin along the HL-RF step follows
its gradient for |du| ~ 0.01 and then turns up (start 1: 0.466, 0.460, 0.455, 0.449,
0.449, 0.469, 0.643 N at 0, 1/64, ..., 1/4, 1/2 of a step that its linearization says
ends at g = 0): a local floor of the margin, not a way to failure; with the paper's gains
the margin levels off at ~1.42 N out to |u| = 5 to 7. beta = |u*| (negative when the
median itself fails), P_FORM = Phi(-beta), and the direction cosines alpha = -grad g /
|grad g| at u*: alpha_i^2 is input i's share of the failure. Starts whose u* point the
same way (cos >= 0.98) are one design point; several distinct converged points mean
several failure regions. Then the exact margin is evaluated along a ray from the median:
through a converged u* (at 0 ... 2 |u*|), or, where FORM did not converge, along its
failure direction alpha at |u| = 0 ... 8; "beta (exact margin)" is the first root on
that ray, by linear interpolation, and the importance sampling is centred there.

**Importance sampling.** u is drawn from a mixture of unit normals centred at the design
points (the exact-margin root where found; weights proportional to their P_FORM): a
sweep spec with an `importance` table and the spec's seed + 1 (independent of the spec's
own samples, so plain Monte Carlo of the spec is an independent check), run by the sweep
machinery (chunks, Parquet store, resume, every core). Each failure is weighted by the
likelihood ratio phi(u) / h(u), which makes the mean unbiased whatever the accuracy of
FORM; the 95 % interval is the normal one of the weighted mean. With no failure at all,
the upper end is the rule of three on the sampling density (a heuristic). "MC samples
for the same CoV" is (1 - P) / (P CoV^2), what plain Monte Carlo would need for the same
relative error.

**Subset simulation** (Au and Beck 2001; the adaptive conditional sampler of Papaioannou,
Betz, Zwirglmaier and Straub 2015), for margins where FORM finds no failure region:
P(g <= 0) = P(g <= b_1) prod_k P(g <= b_k+1 | g <= b_k). Level 0 draws N points of the
spec's laws (as u); each level keeps the N p0 lowest exact margins (b = the p0 quantile)
and runs one Markov chain of 1 / p0 states from each: the proposal v = rho u + sigma xi
(rho = sqrt(1 - sigma^2), per input) leaves the standard normal invariant, so a
candidate is accepted exactly when g(v) <= b, and sigma adapts to 44 % acceptance. All
chains advance together, one batch of N p0 forward runs per step, over every core. It
stops at the level where N p0 or more samples fail (P = p0^k N_F / N), or after the last
level: then no sample failed, and P(failure) <= P(g <= b_K) = p0^K, an upper estimate
with its interval, not a zero. The coefficient of variation is Au and Beck's: per level
delta_k^2 = (1 - p_k) / (N p_k) (1 + gamma_k), gamma_k from the chains' correlation;
levels taken as uncorrelated give sqrt(sum delta_k^2) (a lower bound of the true CoV),
fully correlated sum delta_k (an upper bound), and the 95 % interval is log-normal from
the latter. It uses the exact margin only (no gradient, no design point); the estimator's
bias is O(1/N). Checked in `tests/test_reliability.py` against exact probabilities
(linear limit states at P = 6e-3 to 2e-8, two failure regions, a margin that never
fails) and here against importance sampling and plain Monte Carlo. "Which inputs drive
failure" comes from the deepest level's samples: the direction of their mean.

"""


def render(summaries: list[dict], report: Path, figures: Path) -> str:
    """The text of docs/reliability.md.

    Args:
        summaries: the condensed summaries (`condense`).
        report: the Markdown file the text is for (image links are relative to it).
        figures: the folder of the per-analysis summaries and plots.

    Returns:
        The Markdown text.
    """
    parts = [_INTRO, "## Results\n\n"]
    header = (
        "analysis",
        "g(median) [N]",
        "beta (FORM)",
        "beta (exact margin)",
        "P_FORM",
        "P importance [95 %] (failures/samples)",
        "CoV",
        "P plain MC [95 %]",
        "P subset simulation [95 %]",
        "FORM cost: gradient + forward runs",
        "MC samples for the same CoV",
    )
    parts.append(table(header, [_row(s) for s in summaries]))
    parts.append("\n")
    parts.extend(_finding(s) + _subset_finding(s) for s in summaries)
    parts.append("\n")
    for s in summaries:
        lab = s["label"]
        f = s["form"]
        parts.append(f"### {lab}\n\n")
        sets = {k: v for k, v in s["set"].items() if k.startswith("gains.")}
        gains = f"tuned gains ({len(sets)} gain fields set)" if sets else "the paper's gains"
        parts.append(
            f"Scenario {s['scenario']}, options {s['options'] or 'default'}; {gains}; "
            f"{len(f['fields'])} random inputs; FORM {len(f['starts'])} starts "
            f"(tol_g {s['settings']['form']['tol_g']:g} N, at most "
            f"{s['settings']['form']['max_iterations']} iterations, gradient solve rtol "
            f"{s['settings']['grad_rtol']:g}, atol {s['settings']['grad_atol']:g}), "
            f"{f['gradient_evaluations']} gradient evaluations in {f['form_seconds']} s; "
            f"{len(f['design_points'])} distinct end point(s), converged: "
            f"{[d['converged'] for d in f['design_points']]}"
            f"{' (several failure regions)' if f['several_failure_regions'] else ''}.\n\n"
        )
        if f["starts"] and "on_exact" in f["starts"][0]:
            parts.append(_starts_line(f["starts"]))
        if f.get("g_soft_at_starts_N"):
            hard = [st["history"][0].get("g_exact", st["history"][0]["g"]) for st in f["starts"]]
            pairs = ", ".join(
                f"{_fmt(h, '+.3f')} / {_fmt(g, '+.3f')}"
                for h, g in zip(hard, f["g_soft_at_starts_N"], strict=True)
            )
            parts.append(f"Margin at the starts, exact / soft [N]: {pairs}.\n\n")
        for k in ("importance", "monte_carlo"):
            if k in s and "skipped" in s[k]:
                parts.append(f"- {k.replace('_', ' ')}: skipped: {s[k]['skipped']}.\n")
            elif k in s:
                r = s[k]
                e = r["estimate"]
                q = {k: round(v, 4) for k, v in r["min_tension_N_quantiles"].items()}
                parts.append(
                    f"- {k.replace('_', ' ')}: {e['samples']} samples ({r['undetermined']} "
                    f"undetermined), {e['failures']} failures, P = {_fmt(e['p'])} "
                    f"[{_fmt(e['low'])}, {_fmt(e['high'])}], effective samples "
                    f"{_fmt(e['effective_samples'], '.1f')}, {_fmt(r['seconds'], '.0f')} s; "
                    f"minimum tension quantiles [N] {json.dumps(q)}\n"
                )
        if "subset" in s:
            parts.append(_subset_lines(s["subset"]))
        if "estimate" in s.get("importance", {}) and "monte_carlo" in s:
            parts.append(_agreement(s["importance"]["estimate"], s["monte_carlo"]["estimate"]))
        if "subset" in s and not s["subset"]["bound"]:
            for k, name in (("monte_carlo", "plain Monte Carlo"), ("importance", "importance")):
                if "estimate" in s.get(k, {}):
                    parts.append(_agreement_subset(s["subset"], s[k]["estimate"], name))
        rows = _importance_rows(s)
        if rows:
            what = (
                "The design point"
                if f["design_points"][0]["converged"]
                else "FORM's end point (not converged: alpha is the direction of steepest "
                "descent of the margin there)"
            )
            parts.append(f"\n{what}, largest share first:\n\n")
            parts.append(
                table(("input", "alpha", "alpha^2", "median (SI)", "design point (SI)"), rows)
            )
        for name in ("search.png", "cloud.png", "subset.png"):
            p = figures / lab / name
            if p.exists():
                parts.append(f"\n![{lab} {name[:-4]}]({os.path.relpath(p, report.parent)})\n")
        parts.append("\n")
    return "".join(parts)


def write_report(results: list[Path], report: Path, figures: Path) -> Path:
    """Condense the results (if any) into `figures`, then render `report` from every
    summary there.

    Args:
        results: result.json files (may be empty: re-render from the summaries).
        report: the Markdown file.
        figures: the folder of the per-analysis summaries and plots.

    Returns:
        `report`.
    """
    for path in results:
        r = json.loads(Path(path).read_text())
        d = figures / r["label"]
        d.mkdir(parents=True, exist_ok=True)
        plot_search(r, d / "search.png")
        plot_cloud(r, d / "cloud.png")
        plot_subset(r, d / "subset.png")
        write_bytes_atomic(d / "summary.json", json.dumps(condense(r), indent=1).encode())
    summaries = [json.loads(p.read_text()) for p in sorted(figures.glob("*/summary.json"))]
    text = render(summaries, report, figures)
    report.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(report, text.encode())
    return report
