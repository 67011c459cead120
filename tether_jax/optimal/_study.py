"""One optimal-thrust study of a scenario: the feedback reference, several starts, the grid
halved and doubled, each optimum re-simulated with the exact model and rated against the
reference (what `tether-jax optimal` runs)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from ..io import write_json
from ..model import THRUST_ROWS, ModelOptions, get_scenario, paper_params
from ..solve import Status
from ..sweep import resolve_field
from ._loop import OptimalSettings, optimize
from ._problem import (
    END_NAMES,
    end_bounds,
    history_on_knots,
    knots_uniform_in_time,
    problem,
    reference_run,
    resimulate,
)

STARTS = ("paper", "zero", "random")


GRIDS = ("s", "time")


FLOOR_N = 0.2  # the tension floor of docs/tuning.md's requirements [N]


STUDY_FORMAT = "tether-jax-optimal-study/1"


@dataclasses.dataclass(frozen=True)
class StudySettings:
    """What one study runs.

    Attributes:
        scenario: the scenario name (its gains are the feedback reference).
        L_final_m: the last length [m] (None: the paper's 250 m).
        longitudinal: "full" or "quasi_static" (`ModelOptions.longitudinal`).
        n_knots: knots per thruster of the main grid (>= 2).
        grid: "s" (knots uniform in s = ln(L_i / L)) or "time" (uniform in the
            reference run's time: `knots_uniform_in_time`).
        starts: the starts on the main grid, each of `STARTS`: the reference's own thrust
            (its cell means on the knots), zero thrust, and the reference's plus Gaussian
            noise of `random_scale_N` (clipped to the box).
        grids: further knot counts, each started from the reference's thrust (the
            issue's halving and doubling: e.g. (12, 48) around 24).
        random_scale_N: the noise of the "random" start [N] (> 0).
        seed: its seed.
        optimal: the `OptimalSettings` of every run.
        compare: further feedback laws rated beside the optimum: {name: {field path:
            value}} set on the scenario (e.g. {"tuned": the "tuned" table of
            docs/figures/tuning/fig2/summary.json}).

    Raises:
        ValueError: a setting out of range.
    """

    scenario: str = "fig2"
    L_final_m: float | None = None
    longitudinal: str = "full"
    n_knots: int = 24
    grid: str = "s"
    starts: tuple[str, ...] = STARTS
    grids: tuple[int, ...] = (12, 48)
    random_scale_N: float = 0.5
    seed: int = 0
    optimal: OptimalSettings = OptimalSettings(
        outer=6, inner=10, learning_rate=0.002, penalty=100.0
    )
    compare: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        bad = [s for s in self.starts if s not in STARTS]
        if bad or not self.starts:
            raise ValueError(f"starts must be some of {', '.join(STARTS)}, got {self.starts!r}")
        if self.grid not in GRIDS:
            raise ValueError(f"grid must be one of {', '.join(GRIDS)}, got {self.grid!r}")
        if self.n_knots < 2 or any(g < 2 for g in self.grids):
            raise ValueError("every grid needs at least 2 knots")
        if not self.random_scale_N > 0:
            raise ValueError(f"random_scale_N must be > 0, got {self.random_scale_N!r}")
        if self.L_final_m is not None and not self.L_final_m > 0:
            raise ValueError(f"L_final_m must be > 0, got {self.L_final_m!r}")

    def plan(self) -> list[tuple[str, int, str]]:
        """(label, knots, start) of each run: the starts on the main grid, then the grids."""
        runs = [(f"{s}-{self.n_knots}", self.n_knots, s) for s in self.starts]
        runs += [(f"paper-{g}", g, "paper") for g in self.grids if g != self.n_knots]
        return runs


def start_values(kind: str, ref_result, params, knots, T_max: float, rng, scale_N: float):
    """The first knot thrusts of a start (`STARTS`), inside the box |T| <= T_max.

    Args:
        kind: "paper" (the reference's thrust, cell means on the knots), "zero", or
            "random" (the reference's plus N(0, scale_N^2) per knot).
        ref_result: the reference's `Result`.
        params: the physical parameters.
        knots: (n,) knots in s.
        T_max: the thrust limit [N].
        rng: a `numpy.random.Generator` ("random" only).
        scale_N: the noise [N].

    Returns:
        (3, n) [N].
    """
    if kind == "zero":
        return np.zeros((3, len(knots)))
    v = history_on_knots(ref_result, params, knots)
    if kind == "random":
        v = v + scale_N * rng.normal(0.0, 1.0, v.shape)
    return np.clip(v, -T_max, T_max)


def requirements_met(summary: dict, end: dict, bounds: dict, status: int) -> dict:
    """Which requirement the exact re-simulation meets.

    Args:
        summary: its summary (floats).
        end: its `end_values` (floats).
        bounds: {name: bound}.
        status: its `Status` code.

    Returns:
        {requirement: bool}: reached L_final (no slack), the minimum tension above
        `FLOOR_N`, each end quantity within its bound, and "all".
    """
    met = {
        "reached_final_length": status == int(Status.REACHED_FINAL_LENGTH),
        "min_tension_above_floor": summary["min_tension_N"] > FLOOR_N,
    }
    met.update({n: end[n] <= bounds[n] for n in END_NAMES})
    met["all"] = all(met.values())
    return met


_KEYS = (
    "impulse_alpha_Ns",
    "impulse_gamma_Ns",
    "impulse_c_Ns",
    "impulse_total_Ns",
    "min_tension_N",
    "retrieval_time_s",
    "final_length_m",
)


def run_study(
    settings: StudySettings = StudySettings(),
    *,
    out: str | Path | None = None,
    resume: bool = False,
    progress: bool | Callable[[dict], None] = True,
) -> dict:
    """Run a study: the reference, each run of `StudySettings.plan`, the exact re-runs.

    Args:
        settings: the `StudySettings`.
        out: a folder for the checkpoints (one per run) and `study.json` (None: none).
        resume: continue each run from its checkpoint.
        progress: as in `optimize`.

    Returns:
        The study's dict (also written to out/study.json): settings, the reference's
        summary and end state, the bounds, and per run its knots, values, iterations,
        seconds, the re-simulation's summary, end state and `requirements_met`, and its
        impulse over the reference's; "best": the label of the least impulse among the
        runs that meet every requirement (None if none does).
    """
    p = paper_params()
    if settings.L_final_m is not None:
        p = dataclasses.replace(p, L_final=float(settings.L_final_m))
    sc = get_scenario(settings.scenario, options=ModelOptions(longitudinal=settings.longitudinal))
    ref_summary, ref_end, ref = reference_run(p, sc)
    q_end = np.asarray(ref.final_state)[:8]
    rng = np.random.default_rng(settings.seed)
    folder = Path(out) if out is not None else None
    runs = []
    bounds = None
    for label, n_knots, start in settings.plan():
        prob = problem(
            p,
            sc,
            n_knots=n_knots,
            reference_end=ref_end,
            reference_q_end=q_end,
            reference_impulse_Ns=max(ref_summary["impulse_total_Ns"], 1.0),
            s_knots=knots_uniform_in_time(ref, p, n_knots) if settings.grid == "time" else None,
        )
        bounds = end_bounds(ref_end)  # the required ones (the loss aims inside them)
        knots = np.asarray(prob.scenario.control.feedforward.s_knots)
        v0 = start_values(start, ref, p, knots, prob.thrust_limit, rng, settings.random_scale_N)
        t0 = time.perf_counter()
        ck = folder / f"{label}.checkpoint.json" if folder is not None else None
        res = optimize(
            prob,
            v0,
            settings.optimal,
            checkpoint=ck,
            resume=resume and ck is not None and ck.exists(),
            identity={
                "label": label,
                "scenario": settings.scenario,
                "L_final": float(p.L_final),
                "grid": settings.grid,
            },
            progress=progress,
        )
        seconds = time.perf_counter() - t0
        summary, end, r = resimulate(prob, res.values)
        runs.append(
            {
                "label": label,
                "start": start,
                "n_knots": n_knots,
                "s_knots": knots.tolist(),
                "values_N": np.asarray(res.values).tolist(),
                "start_values_N": np.asarray(v0).tolist(),
                "iterations": len(res.history),
                "best_iteration": res.best_iteration,
                "feasible_in_loop": res.feasible,
                "seconds": round(seconds, 1),
                "num_steps_last": res.history[-1]["num_steps"],
                "summary": {k: summary[k] for k in _KEYS},
                "end": end,
                "met": requirements_met(summary, end, bounds, int(r.status)),
                "impulse_ratio_to_reference": summary["impulse_total_Ns"]
                / ref_summary["impulse_total_Ns"],
                "history": [
                    {
                        k: e[k]
                        for k in (
                            "iteration",
                            "impulse_Ns",
                            "max_violation",
                            "penalty",
                            "smoothing_N",
                        )
                    }
                    for e in res.history
                ],
                "thrust_history": thrust_history(r),
            }
        )
    compared = {}
    for name, values in settings.compare.items():
        inputs = (p, sc)
        for path, v in values.items():
            inputs = resolve_field(path, inputs).set(inputs, float(v))
        c_summary, c_end, c_r = reference_run(*inputs)
        compared[name] = {
            "values": dict(values),
            "summary": {k: c_summary[k] for k in _KEYS},
            "end": c_end,
            "met": requirements_met(c_summary, c_end, bounds, int(c_r.status)),
            "thrust_history": thrust_history(c_r),
        }
    ok = [r for r in runs if r["met"]["all"]]
    best = min(ok, key=lambda r: r["summary"]["impulse_total_Ns"]) if ok else None
    study = {
        "format": STUDY_FORMAT,
        "settings": _settings_dict(settings),
        "L_final_m": float(p.L_final),
        "reference": {
            "summary": {k: ref_summary[k] for k in _KEYS},
            "end": ref_end,
            "met": requirements_met(ref_summary, ref_end, bounds, int(ref.status)),
            "thrust_history": thrust_history(ref),
        },
        "bounds": bounds,
        "compared": compared,
        "runs": runs,
        "best": None if best is None else best["label"],
        "impulse_spread_Ns": None
        if not ok
        else [
            min(r["summary"]["impulse_total_Ns"] for r in ok),
            max(r["summary"]["impulse_total_Ns"] for r in ok),
        ],
    }
    if folder is not None:
        write_json(study, folder / "study.json")
    return study


def thrust_history(result, n: int = 400) -> dict:
    """A run's time, length and applied thrusts on at most n saved points (for plots).

    Args:
        result: a `Result`.
        n: the most points kept (every k-th saved point).

    Returns:
        {"t_s", "L_m", "T_alpha", "T_gamma", "T_c"}: lists of floats [s, m, N].
    """
    h = result.history
    ok = np.isfinite(np.asarray(h["L"], float))
    step = max(1, int(np.ceil(ok.sum() / n)))
    names = {"t_s": "t", "L_m": "L", **{n: n for n in THRUST_ROWS}}
    return {k: np.asarray(h[v], float)[ok][::step].tolist() for k, v in names.items()}


def _settings_dict(s: StudySettings) -> dict:
    d = dataclasses.asdict(s)
    d["optimal"] = dataclasses.asdict(s.optimal)
    d["compare"] = {k: dict(v) for k, v in s.compare.items()}
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
