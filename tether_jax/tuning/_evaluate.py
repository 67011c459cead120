"""Held-out evaluation: forward Monte Carlo through the sweep machinery with the paper's hard
clip and switch-on, and its statistics."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

from ..solve import Status
from ..sweep import SolverSpec, run_samples
from ._batch import HOLDOUT_OFFSET
from ._loop import _load_spec


def holdout_indices(n: int) -> np.ndarray:
    """Held-out sample indices, disjoint from any training batch.

    Args:
        n: how many.

    Returns:
        (n,) int64 indices from `HOLDOUT_OFFSET` on.

    Raises:
        ValueError: n < 1.
    """
    if n < 1:
        raise ValueError(f"the held-out set needs at least 1 case, got {n}")
    return HOLDOUT_OFFSET + np.arange(n, dtype=np.int64)


def evaluate(
    spec,
    values: Mapping[str, float] | None,
    indices,
    *,
    chunk: int | None = None,
    progress: bool = False,
) -> dict:
    """Forward Monte Carlo of a spec's cases with the tuned values set.

    Through `sweep.run_samples`: the paper's hard clip and switch-on, and the default
    solver and tolerances of `sweep.SolverSpec()` (its field defaults).

    Args:
        spec: a `SweepSpec` or the path of a TOML spec.
        values: {field: value} set on top of the spec's `set` (None: the paper's preset).
        indices: the sample indices to run.
        chunk: samples per compiled batch (None: the sweep's default).
        progress: report progress.

    Returns:
        The sweep's result columns.

    Raises:
        TypeError: `spec` is neither a `SweepSpec` nor a path.
    """

    spec = _load_spec(spec)
    new_set = {**spec.set, **(values or {})}
    ev = dataclasses.replace(
        spec, set=new_set, solver=SolverSpec(), samples=max(spec.samples, int(np.max(indices)) + 1)
    )
    return run_samples(ev, np.asarray(indices), chunk=chunk, progress=progress)


def summarize(cols: Mapping[str, np.ndarray], tension_floor: float) -> dict:
    """Held-out statistics (SI).

    Counts, P(slack), mean/median/p95 total impulse, minimum tension (worst case, 1st
    percentile, median), cases below the floor, retrieval time, final rotations (p95,
    degrees).  Probabilities and the floor count are over the simulated cases
    (INVALID_INPUT rows, never integrated, are counted apart as `invalid`); the impulse,
    tension, time and rotation statistics are over the cases that reached the final
    length (None where there are none).

    Args:
        cols: the sweep's result columns (`evaluate`).
        tension_floor: the floor [N].

    Returns:
        A flat dict of counts, floats and None.
    """
    status = np.asarray(cols["status"])
    ok = status == Status.REACHED_FINAL_LENGTH
    simulated = status != Status.INVALID_INPUT
    n = len(status)
    imp = np.asarray(cols["impulse_total_Ns"], dtype=float)
    ten = np.asarray(cols["min_tension_N"], dtype=float)
    t = np.asarray(cols["retrieval_time_s"], dtype=float)
    fa = np.degrees(np.asarray(cols["final_abs_alpha_minus_pi_rad"], dtype=float))
    fg = np.degrees(np.asarray(cols["final_abs_gamma_rad"], dtype=float))

    def q(a, p):
        a = a[ok & np.isfinite(a)]
        return float(np.quantile(a, p)) if a.size else None

    return {
        "cases": n,
        "reached": int(np.sum(ok)),
        "slack": int(np.sum(status == Status.SLACK)),
        "p_slack": float(np.sum(status == Status.SLACK) / max(int(np.sum(simulated)), 1)),
        "failed": int(np.sum(status == Status.SOLVER_FAILURE)),
        "incomplete": int(np.sum(status == Status.INCOMPLETE)),
        "invalid": int(np.sum(~simulated)),
        "impulse_total_Ns_mean": float(np.mean(imp[ok])) if ok.any() else None,
        "impulse_total_Ns_median": q(imp, 0.5),
        "impulse_total_Ns_p95": q(imp, 0.95),
        "min_tension_N_min": float(np.min(ten[ok])) if ok.any() else None,
        "min_tension_N_p01": q(ten, 0.01),
        "min_tension_N_median": q(ten, 0.5),
        "below_floor": int(np.sum(simulated & ~(ten >= tension_floor))),
        "tension_floor_N": float(tension_floor),
        "retrieval_time_s_mean": float(np.mean(t[ok])) if ok.any() else None,
        "final_abs_alpha_minus_pi_deg_p95": q(fa, 0.95),
        "final_abs_gamma_deg_p95": q(fg, 0.95),
    }
